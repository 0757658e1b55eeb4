"""ZED Mini as a plain UVC camera: side-by-side frames, the factory calibration, OpenCV rectification.

Without the ZED SDK (CUDA) the camera is a UVC device streaming left|right side by side (e.g.
1344x376 for 672x376 per eye). Its factory calibration is the Stereolabs ``SN<serial>.conf`` INI
file (downloadable per serial number), with per-resolution sections ``[LEFT_CAM_<RES>]`` and
``[RIGHT_CAM_<RES>]`` (``fx fy cx cy k1 k2`` and optionally ``p1 p2 k3``; RES = 2K, FHD, HD, VGA)
and ``[STEREO]`` with ``Baseline`` (mm), ``TY``/``TZ`` (mm) and the right camera's rotation as a
Rodrigues vector ``(RX_<RES>, CV_<RES>, RZ_<RES>)`` (rad), read as Stereolabs' zed-opencv-native
sample does. :func:`rectification` runs ``cv2.stereoRectify`` + ``initUndistortRectifyMap``; depth
is the simulator's own SGBM (:func:`minequad.sensors.stereo.stereo_depth`) on the rectified pair.
"""

from __future__ import annotations

import configparser
import logging
import os
import re
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from minequad.backends.hardware.device import DeviceThread
from minequad.errors import UserError
from minequad.messages import CameraIntrinsics, StereoFrame
from minequad.sensors.stereo import StereoConfig, stereo_depth

log = logging.getLogger(__name__)

RESOLUTIONS = {"2208x1242": "2K", "1920x1080": "FHD", "1280x720": "HD", "672x376": "VGA"}


@dataclass(frozen=True)
class CameraCal:
    k: np.ndarray  # (3, 3)
    dist: np.ndarray  # (5,) k1 k2 p1 p2 k3, OpenCV order


@dataclass(frozen=True)
class ZedCalibration:
    size: tuple[int, int]  # (width, height) of one eye
    left: CameraCal
    right: CameraCal
    rotation: np.ndarray  # (3, 3) right camera from left camera (OpenCV stereoRectify R)
    translation_m: np.ndarray  # (3,) right camera from left camera (T: x = -baseline)

    @property
    def baseline_m(self) -> float:
        return float(np.linalg.norm(self.translation_m))


def _line_of(text: str, section: str) -> str:
    for i, line in enumerate(text.splitlines(), 1):
        if re.fullmatch(rf"\s*\[{re.escape(section)}\]\s*", line, flags=re.IGNORECASE):
            return f":{i}"
    return ""


def parse_zed_calibration(text: str, resolution: str, source: str = "calibration") -> ZedCalibration:
    """The calibration of one resolution (``"672x376"`` ...) from an ``SN<serial>.conf`` text."""
    if resolution not in RESOLUTIONS:
        raise UserError(f"{source}: resolution {resolution!r} is not a ZED Mini mode "
                        f"({', '.join(RESOLUTIONS)})")
    res = RESOLUTIONS[resolution]
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    try:
        cp.read_string(text, source)
    except configparser.Error as e:
        raise UserError(f"{source}: not a Stereolabs calibration file: {e.message.splitlines()[0]}") from None
    sections = {s.upper(): s for s in cp.sections()}

    def sect(name: str) -> configparser.SectionProxy:
        if name not in sections:
            raise UserError(f"{source}: [{name}]: missing section (a ZED calibration file has "
                            f"[LEFT_CAM_{res}], [RIGHT_CAM_{res}] and [STEREO])")
        return cp[sections[name]]

    def num(name: str, key: str, default: float | None = None) -> float:
        s = sect(name)
        if key not in s:
            if default is None:
                raise UserError(f"{source}{_line_of(text, sections[name])}: [{name}] {key}: missing")
            return default
        try:
            v = float(s[key])
        except ValueError:
            raise UserError(f"{source}{_line_of(text, sections[name])}: [{name}] {key}: "
                            f"{s[key]!r} is not a number") from None
        if not np.isfinite(v):
            raise UserError(f"{source}{_line_of(text, sections[name])}: [{name}] {key}: not finite")
        return v

    def cam(side: str) -> CameraCal:
        name = f"{side}_CAM_{res}"
        fx, fy, cx, cy = (num(name, k) for k in ("fx", "fy", "cx", "cy"))
        if fx <= 0 or fy <= 0:
            raise UserError(f"{source}{_line_of(text, sections[name])}: [{name}] fx/fy must be positive")
        dist = np.array([num(name, "k1"), num(name, "k2"), num(name, "p1", 0.0), num(name, "p2", 0.0),
                         num(name, "k3", 0.0)])
        return CameraCal(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), dist)

    left, right = cam("LEFT"), cam("RIGHT")
    baseline = num("STEREO", "Baseline")
    if not baseline > 0:
        raise UserError(f"{source}{_line_of(text, sections['STEREO'])}: [STEREO] Baseline: "
                        f"must be positive (mm)")
    ty = num("STEREO", f"TY_{res}", num("STEREO", "TY", 0.0))
    tz = num("STEREO", f"TZ_{res}", num("STEREO", "TZ", 0.0))
    rvec = np.array([num("STEREO", f"RX_{res}", 0.0), num("STEREO", f"CV_{res}", 0.0),
                     num("STEREO", f"RZ_{res}", 0.0)])
    rot, _ = cv2.Rodrigues(rvec)
    w, h = (int(v) for v in resolution.split("x"))
    # The right camera lies +baseline along the left camera's x: in OpenCV's x_r = R x_l + T, T_x < 0.
    return ZedCalibration((w, h), left, right, rot, np.array([-baseline, ty, tz]) * 1e-3)


def load_zed_calibration(path: Path, resolution: str) -> ZedCalibration:
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise UserError(f"{path}: cannot read ZED calibration: {e.strerror}") from None
    return parse_zed_calibration(text, resolution, str(path))


@dataclass(frozen=True)
class Rectification:
    maps_left: tuple[np.ndarray, np.ndarray]
    maps_right: tuple[np.ndarray, np.ndarray]
    intrinsics: CameraIntrinsics  # of both rectified images
    baseline_m: float


def rectification(cal: ZedCalibration) -> Rectification:
    size = cal.size
    r1, r2, p1, p2, _q, _roi1, _roi2 = cv2.stereoRectify(
        cal.left.k, cal.left.dist, cal.right.k, cal.right.dist, size, cal.rotation,
        cal.translation_m.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0)
    ml = cv2.initUndistortRectifyMap(cal.left.k, cal.left.dist, r1, p1, size, cv2.CV_16SC2)
    mr = cv2.initUndistortRectifyMap(cal.right.k, cal.right.dist, r2, p2, size, cv2.CV_16SC2)
    k = CameraIntrinsics(size[0], size[1], float(p1[0, 0]), float(p1[1, 1]), float(p1[0, 2]), float(p1[1, 2]))
    return Rectification(ml, mr, k, float(-p2[0, 3] / p2[0, 0]))


def split_side_by_side(frame_bgr: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Left and right RGB halves of a side-by-side BGR frame of ``2*width x height``."""
    w, h = size
    if frame_bgr.shape[:2] != (h, 2 * w):
        raise ValueError(f"frame {frame_bgr.shape[1]}x{frame_bgr.shape[0]}, "
                         f"expected side-by-side {2 * w}x{h}")
    rgb = cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB)
    return rgb[:, :w], rgb[:, w:]


def stereo_from_frame(stamp: float, frame_bgr: np.ndarray, rect: Rectification, cfg: StereoConfig,
                      frame: str = "zed_left") -> StereoFrame:
    """Split, rectify, match: a ``StereoFrame`` as the simulator publishes it."""
    k = rect.intrinsics
    left, right = split_side_by_side(frame_bgr, (k.width, k.height))
    left = cv2.remap(left, *rect.maps_left, cv2.INTER_LINEAR)
    right = cv2.remap(right, *rect.maps_right, cv2.INTER_LINEAR)
    return StereoFrame(stamp=float(stamp), frame=frame, left=left, right=right,
                       depth=stereo_depth(left, right, k, rect.baseline_m, cfg), intrinsics=k,
                       baseline_m=rect.baseline_m)


def is_pipe(source: str) -> bool:
    try:
        return stat.S_ISFIFO(os.stat(source).st_mode)
    except OSError:
        return False


def open_mjpeg_pipe(path: str) -> cv2.VideoCapture:
    """FFmpeg on a named pipe of JPEG frames: by default it reads seconds of stream (5 MB) to guess the
    format before the first frame, so the format is given and probing cut to the first bytes; each
    frame is then delivered once the next one starts (one frame of latency)."""
    key = "OPENCV_FFMPEG_CAPTURE_OPTIONS"
    old = os.environ.get(key)
    os.environ[key] = "f;mjpeg|probesize;32|analyzeduration;0|fflags;nobuffer"
    try:
        return cv2.VideoCapture(path, cv2.CAP_FFMPEG)
    finally:
        if old is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = old


@dataclass
class ZedCounters:
    frames_grabbed: int = 0
    frames_published: int = 0


class ZedDriver(DeviceThread):
    """Thread grabbing side-by-side frames; at ``cfg.rate_hz`` the newest is rectified, matched and emitted.

    ``source`` is a V4L2 device (``/dev/video0``) or camera index, a video file, which is played at
    its own frame rate (a recording), or a named pipe carrying a live side-by-side MJPEG stream (JPEG
    frames back to back, e.g. from ``gst-launch … ! jpegenc ! filesink`` or ``minequad hardware
    emulate``), read as it comes.
    """

    name = "zed"
    first = "frame"

    def __init__(self, source: str, cal: ZedCalibration, cfg: StereoConfig, now: Callable[[], float],
                 emit: Callable[[str, Any], None]) -> None:
        super().__init__()
        self.address, self.cal, self.cfg, self.now, self.emit = source, cal, cfg, now, emit
        self.rect = rectification(cal)
        self.counters = ZedCounters()
        w, h = cal.size
        self.is_file = Path(source).is_file()
        self.is_pipe = is_pipe(source)
        if source.isdigit():
            cap = cv2.VideoCapture(int(source), cv2.CAP_V4L2)
        elif self.is_file:
            cap = cv2.VideoCapture(source)
        elif self.is_pipe:
            cap = open_mjpeg_pipe(source)
        else:
            cap = cv2.VideoCapture(source, cv2.CAP_V4L2)
        if not cap.isOpened():
            raise UserError(f"zed: cannot open video source {source} (no such device, or in use)")
        if not (self.is_file or self.is_pipe):
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, 2 * w)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the newest frame, not one queued while SGBM ran
        self.file_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0) if self.is_file else 0.0
        self.cap = cap
        self.ended = False

    def wait_ready(self, timeout_s: float) -> None:
        super().wait_ready(timeout_s)
        if self.counters.frames_grabbed == 0:
            raise UserError(f"zed {self.address}: the recording has no frames")

    def _loop(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        next_out = self.now()
        t_start = time.monotonic()
        w, h = self.cal.size
        while not self._stop.is_set():
            ok, frame = self.cap.read()
            if not ok:
                if self.is_file:
                    self.ended = True
                    log.info("zed %s: end of recording after %d frames", self.address,
                             self.counters.frames_grabbed)
                    return
                raise RuntimeError("the camera stopped delivering frames")
            t = self.now()
            self.counters.frames_grabbed += 1
            if frame.shape[:2] != (h, 2 * w):
                raise ValueError(f"frames are {frame.shape[1]}x{frame.shape[0]}, expected side-by-side "
                                 f"{2 * w}x{h} for zed.stereo.resolution {w}x{h}")
            self._ready.set()
            if t >= next_out:
                next_out = max(next_out + period, t)
                self.emit("stereo", stereo_from_frame(t, frame, self.rect, self.cfg))
                self.counters.frames_published += 1
            if self.is_file and self.file_fps > 0:  # play a recording at its own pace
                due = t_start + self.counters.frames_grabbed / self.file_fps
                self._stop.wait(max(0.0, due - time.monotonic()))

    def close(self) -> None:
        self._join(3.0)
        self.cap.release()
