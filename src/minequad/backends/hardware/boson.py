"""FLIR Boson: Y16 frames over V4L2 and the serial control channel (FLIR's serial link protocol).

Video: a UVC camera ("Boson: FLIR Video"); with OpenCV, ``CAP_PROP_FOURCC = "Y16 "`` and then
``CAP_PROP_CONVERT_RGB = 0`` (in that order) give the raw 16-bit counts before AGC, 320x256 or
640x512. ``boson.device`` may instead name a raw Y16 stream (:class:`Y16Stream`): an existing FIFO or
regular file of frames, W x H little-endian uint16 each, back to back (the device emulator's FIFO, or
a recording). The plain Boson is not radiometric: counts rise with scene temperature; the hardware
config's ``boson.calibration`` turns them into the detector's degrees C (:class:`ThermalCalibration`).

Control: a CDC-ACM serial port at 921600 baud. A frame, as FLIR's Boson SDK writes it
(``FLR_SLP.create_frame``)::

    0x8E | channel (0) | sequence u32 | function id u32 | status u32 | data | CRC16 | 0xAE

big-endian; a command's status field is ``0xFFFFFFFF``, a reply's is the result code (0 = success).
The CRC is CRC-16/CCITT (poly 0x1021, not reflected) with init ``0x1D0F`` over the channel byte and
everything up to the data, before escaping (``binascii.crc_hqx(..., 0x1D0F)``). Between the two
markers every ``0x8E``, ``0x9E`` or ``0xAE`` (CRC bytes included) is sent as ``0x9E`` followed by
``0x81``, ``0x91`` or ``0xA1`` respectively.
"""

from __future__ import annotations

import binascii
import logging
import os
import select
import stat
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pydantic

from minequad.backends.hardware.device import DeviceThread
from minequad.config import BaseConfig
from minequad.errors import UserError
from minequad.messages import CameraIntrinsics, ThermalCalibration, ThermalImage

log = logging.getLogger(__name__)

START, END, ESCAPE = 0x8E, 0xAE, 0x9E
_ESCAPED = {START: 0x81, ESCAPE: 0x91, END: 0xA1}
_UNESCAPED = {v: k for k, v in _ESCAPED.items()}
CRC_INIT = 0x1D0F
COMMAND_STATUS = 0xFFFFFFFF
FFC = 0x00050007  # run a flat-field correction now
FPA_TEMPERATURE = 0x00050030  # focal plane temperature, int16 in 0.1 degrees C
BAUDRATE = 921600


class BosonCalibrationConfig(BaseConfig):
    """``temperature_c = offset_c + gain_c_per_count * counts``. The defaults are FLIR's radiometric
    Y16 convention (centikelvin) and the simulator's encoding; fit both to the camera (two targets of
    known temperature) for a plain Boson, whose counts are not kelvin."""

    gain_c_per_count: float = pydantic.Field(0.01, gt=0)
    offset_c: float = -273.15

    def calibration(self) -> ThermalCalibration:
        return ThermalCalibration(self.gain_c_per_count, self.offset_c)


class BosonConfig(BaseConfig):
    # Off by default: a config written before this driver, which switches off only the devices it
    # knew, would otherwise need a thermal camera to start.
    enabled: bool = False
    device: str = "/dev/minequad-boson"  # V4L2 device (udev symlink), camera index, or a raw Y16 FIFO/file
    serial: str | None = "/dev/minequad-boson-serial"  # the control port; None: video only
    resolution: Literal["320x256", "640x512"] = "320x256"
    rate_hz: float = pydantic.Field(5.0, gt=0, le=60)  # ThermalImages published (the camera runs at 60)
    vfov_deg: float = pydantic.Field(40.0, gt=0, lt=180)  # lens vertical field of view: the simulated one
    ffc_at_start: bool = True  # one flat-field correction once the camera answers
    calibration: BosonCalibrationConfig = BosonCalibrationConfig()
    timeout_s: float = pydantic.Field(5.0, gt=0)

    @property
    def size(self) -> tuple[int, int]:
        w, h = self.resolution.split("x")
        return int(w), int(h)


# ---------------------------------------------------------------------------------------------- framing
def crc16(data: bytes) -> int:
    """CRC-16/CCITT with FLIR's init 0x1D0F (CRC-16/AUG-CCITT: ``b"123456789"`` gives 0xE5CC)."""
    return binascii.crc_hqx(data, CRC_INIT)


def escape(data: bytes) -> bytes:
    out = bytearray()
    for b in data:
        if b in _ESCAPED:
            out += bytes((ESCAPE, _ESCAPED[b]))
        else:
            out.append(b)
    return bytes(out)


def unescape(data: bytes) -> bytes:
    """Inverse of :func:`escape`; an escape byte at the end or before anything but 81/91/A1 is an error."""
    out = bytearray()
    it = iter(data)
    for b in it:
        if b == ESCAPE:
            nxt = next(it, None)
            if nxt not in _UNESCAPED:
                what = "nothing" if nxt is None else f"0x{nxt:02X}"
                raise ValueError(f"escape byte 0x9E followed by {what}")
            out.append(_UNESCAPED[nxt])
        elif b in (START, END):
            raise ValueError(f"unescaped 0x{b:02X} inside a frame")
        else:
            out.append(b)
    return bytes(out)


def encode_frame(sequence: int, function_id: int, data: bytes = b"", status: int = COMMAND_STATUS,
                 channel: int = 0) -> bytes:
    """One frame on the wire: a command (status 0xFFFFFFFF) or, with ``status``, a reply."""
    body = struct.pack(">BIII", channel, sequence & 0xFFFFFFFF, function_id, status) + data
    return bytes((START,)) + escape(body + struct.pack(">H", crc16(body))) + bytes((END,))


@dataclass(frozen=True)
class Packet:
    channel: int
    sequence: int
    function_id: int
    status: int
    data: bytes


def decode_frame(frame: bytes) -> Packet:
    """A frame from 0x8E to 0xAE, both included; a damaged one is a ValueError saying what is wrong."""
    if len(frame) < 2 or frame[0] != START or frame[-1] != END:
        raise ValueError("not a frame (it must start with 0x8E and end with 0xAE)")
    body = unescape(frame[1:-1])
    if len(body) < 15:
        raise ValueError(f"frame too short: {len(body)} bytes between the markers, at least 15 needed")
    got, want = struct.unpack(">H", body[-2:])[0], crc16(body[:-2])
    if got != want:
        raise ValueError(f"CRC mismatch: frame says 0x{got:04X}, content gives 0x{want:04X}")
    channel, seq, fid, status = struct.unpack(">BIII", body[:13])
    return Packet(channel, seq, fid, status, body[13:-2])


class FrameReader:
    """Splits a byte stream into frames; bytes outside a frame (noise, another channel's debug text)
    are skipped and counted."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.skipped_bytes = 0

    def feed(self, chunk: bytes) -> list[bytes]:
        self._buf += chunk
        frames = []
        while True:
            start = self._buf.find(START)
            if start < 0:
                self.skipped_bytes += len(self._buf)
                self._buf.clear()
                return frames
            self.skipped_bytes += start
            del self._buf[:start]
            end = self._buf.find(END, 1)
            if end < 0:
                return frames
            restart = self._buf.find(START, 1, end)
            if restart > 0:  # a frame cut short: resynchronise on the newer start
                self.skipped_bytes += restart
                del self._buf[:restart]
                continue
            frames.append(bytes(self._buf[:end + 1]))
            del self._buf[:end + 1]


# ---------------------------------------------------------------------------------------------- control
class BosonError(Exception):
    """The camera answered with an error, a damaged frame, or not at all."""


@dataclass
class BosonCounters:
    commands: int = 0
    bad_frames: int = 0
    frames_grabbed: int = 0
    frames_published: int = 0


class BosonControl:
    """Command/reply on the control channel over an open pyserial port (``read``/``write``)."""

    def __init__(self, port: Any, abort: threading.Event | None = None) -> None:
        self.port = port
        self.abort = abort or threading.Event()
        self.sequence = 0
        self.reader = FrameReader()
        self.counters = BosonCounters()
        self._lock = threading.Lock()  # the driver thread and `hardware check` may both ask

    def command(self, function_id: int, data: bytes = b"", timeout_s: float = 1.0) -> bytes:
        """Send one command; the data of its successful reply."""
        with self._lock:
            self.sequence = (self.sequence + 1) & 0xFFFFFFFF
            seq = self.sequence
            self.port.write(encode_frame(seq, function_id, data))
            self.counters.commands += 1
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and not self.abort.is_set():
                chunk = self.port.read(max(1, getattr(self.port, "in_waiting", 0) or 0))
                for raw in self.reader.feed(chunk):
                    try:
                        p = decode_frame(raw)
                    except ValueError as e:
                        self.counters.bad_frames += 1
                        log.debug("boson: dropped a frame: %s", e)
                        continue
                    if p.channel != 0 or p.sequence != seq or p.function_id != function_id:
                        continue  # a stale reply to an earlier, timed-out command
                    if p.status != 0:
                        raise BosonError(f"function 0x{function_id:08X}: the camera returned error "
                                         f"0x{p.status:08X}")
                    return p.data
            raise BosonError(f"no reply to function 0x{function_id:08X} within {timeout_s:g} s")

    def ffc(self, timeout_s: float = 2.0) -> None:
        self.command(FFC, timeout_s=timeout_s)

    def fpa_temperature_c(self, timeout_s: float = 1.0) -> float:
        data = self.command(FPA_TEMPERATURE, timeout_s=timeout_s)
        if len(data) != 2:
            raise BosonError(f"FPA temperature: reply has {len(data)} data bytes, expected 2")
        return struct.unpack(">h", data)[0] / 10.0


def open_serial(device: str) -> Any:
    import serial

    try:
        return serial.Serial(device, baudrate=BAUDRATE, timeout=0.05, write_timeout=1.0)
    except (serial.SerialException, OSError) as e:
        why = os.strerror(e.errno) if isinstance(e.errno, int) else str(e)
        raise UserError(f"boson: cannot open control port {device}: {why}") from None


# ---------------------------------------------------------------------------------------------- video
def y16_counts(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) uint16 counts of a Y16 frame: OpenCV gives (H, W) uint16, or on some builds the raw
    little-endian bytes as one uint8 row."""
    w, h = size
    if frame.dtype == np.uint16 and frame.shape[:2] == (h, w):
        return frame.reshape(h, w)
    if frame.dtype == np.uint8 and frame.size == 2 * w * h:
        return np.ascontiguousarray(frame).reshape(-1).view("<u2").reshape(h, w)
    raise ValueError(f"frame {frame.shape} {frame.dtype} is not Y16 {w}x{h} (is boson.resolution right, "
                     f"and did the camera accept the Y16 format?)")


def boson_intrinsics(size: tuple[int, int], vfov_deg: float) -> CameraIntrinsics:
    """Pinhole with square pixels and the principal point at the centre, as the simulated Boson
    (:func:`minequad.sensors.camera.camera_intrinsics`)."""
    w, h = size
    f = 0.5 * h / np.tan(np.deg2rad(vfov_deg) / 2)
    return CameraIntrinsics(w, h, float(f), float(f), (w - 1) / 2, (h - 1) / 2)


def thermal_from_frame(stamp: float, frame: np.ndarray, k: CameraIntrinsics, cal: ThermalCalibration,
                       name: str = "boson") -> ThermalImage:
    counts = y16_counts(frame, (k.width, k.height)).copy()  # the capture reuses its buffer
    return ThermalImage(stamp=float(stamp), frame=name, counts=counts, intrinsics=k, calibration=cal)


def open_v4l2(src: str, size: tuple[int, int]) -> Any:
    """The camera as a UVC device in Y16 mode (raw counts before AGC)."""
    import cv2

    cap = cv2.VideoCapture(int(src) if src.isdigit() else src, cv2.CAP_V4L2)
    if not cap.isOpened():
        raise UserError(f"boson: cannot open video device {src} (no such device, or in use)")
    w, h = size
    cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*"Y16 "))  # before CONVERT_RGB: order matters
    cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
    cap.set(cv2.CAP_PROP_FRAME_WIDTH, w)
    cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
    cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
    return cap


def raw_y16_kind(device: str) -> Literal["fifo", "file"] | None:
    """``"fifo"`` or ``"file"`` when ``boson.device`` is an existing FIFO or regular file (a raw Y16
    stream); None for V4L2: a camera index, a device node or a udev symlink to one, or a missing path
    (which V4L2 then reports as such)."""
    if device.isdigit():
        return None
    try:
        mode = os.stat(device).st_mode
    except OSError:
        return None
    if stat.S_ISFIFO(mode):
        return "fifo"
    if stat.S_ISREG(mode):
        return "file"
    return None


class Y16Stream:
    """Raw Y16 frames (W x H little-endian uint16, back to back) from a FIFO or a regular file, read
    as :meth:`cv2.VideoCapture.read` is. A FIFO blocks until the next frame, and its writer closing
    ends the stream (the camera stopped). A regular file is a recording, played at ``rate_hz`` from
    the start again when it ends."""

    def __init__(self, path: str, kind: Literal["fifo", "file"], size: tuple[int, int], rate_hz: float,
                 now: Callable[[], float], stop: threading.Event) -> None:
        self.path, self.kind, self.size = path, kind, size
        self.frame_bytes = 2 * size[0] * size[1]
        self.period, self.now, self.stop = 1.0 / rate_hz, now, stop
        self._due: float | None = None
        # non-blocking: opening a FIFO for reading would otherwise wait for its writer, here
        flags = os.O_RDONLY | (os.O_NONBLOCK if kind == "fifo" else 0)
        try:
            self.fd = os.open(path, flags)
        except OSError as e:
            raise UserError(f"boson: cannot open raw Y16 stream {path} (boson.device): "
                            f"{os.strerror(e.errno)}") from None
        if kind == "file":
            n = os.fstat(self.fd).st_size
            if n == 0 or n % self.frame_bytes:
                os.close(self.fd)
                w, h = size
                raise UserError(f"boson: raw Y16 recording {path} (boson.device): {n} bytes is not a whole "
                                f"number of {w}x{h} frames of {self.frame_bytes} bytes (is boson.resolution "
                                f"right?)")

    def read(self) -> tuple[bool, np.ndarray | None]:
        raw = self._fifo_frame() if self.kind == "fifo" else self._file_frame()
        if raw is None:
            return False, None
        w, h = self.size
        return True, np.frombuffer(raw, "<u2").reshape(h, w)

    def _fifo_frame(self) -> bytes | None:
        buf = bytearray()
        while len(buf) < self.frame_bytes:
            if self.stop.is_set():
                return None
            # Linux reports no hang-up before the first writer opens the FIFO: this waits for it
            r, _, _ = select.select([self.fd], [], [], 0.1)
            if not r:
                continue
            try:
                chunk = os.read(self.fd, self.frame_bytes - len(buf))
            except BlockingIOError:
                continue
            if not chunk:  # the writer closed, perhaps mid-frame: the camera stopped
                return None
            buf += chunk
        return bytes(buf)

    def _file_frame(self) -> bytes | None:
        # the same clock as the driver, so that no frame falls just short of its publishing time
        t = self.now()
        self._due = t if self._due is None else self._due
        while t < self._due:
            if self.stop.wait(min(self._due - t, 0.1)):
                return None
            t = self.now()
        self._due = max(self._due + self.period, t)
        raw = os.read(self.fd, self.frame_bytes)
        if len(raw) < self.frame_bytes:  # the end of the recording (its size is whole frames)
            os.lseek(self.fd, 0, os.SEEK_SET)
            raw = os.read(self.fd, self.frame_bytes)
        return raw if len(raw) == self.frame_bytes else None  # None: the file shrank while played

    def release(self) -> None:
        try:
            os.close(self.fd)
        except OSError:
            pass


class BosonDriver(DeviceThread):
    """Thread grabbing Y16 frames; at ``rate_hz`` the newest becomes a ``("thermal", ThermalImage)``.
    With a control port, the FPA temperature is read at start (the camera answered) and, if asked, an
    FFC is run. ``boson.device`` naming an existing FIFO or regular file (:func:`raw_y16_kind`) is read
    as raw Y16 (:class:`Y16Stream`) instead of V4L2."""

    name = "boson"
    first = "frame"

    def __init__(self, cfg: BosonConfig, now: Callable[[], float], emit: Callable[[str, Any], None]) -> None:
        super().__init__()
        self.cfg, self.now, self.emit = cfg, now, emit
        self.address = cfg.device
        self.k = boson_intrinsics(cfg.size, cfg.vfov_deg)
        self.cal = cfg.calibration.calibration()
        self.port = open_serial(cfg.serial) if cfg.serial else None
        self.control = BosonControl(self.port, self._stop) if self.port is not None else None
        self.fpa_c: float | None = None
        self.last_median_count: float | None = None
        self.counters = self.control.counters if self.control is not None else BosonCounters()
        src = cfg.device
        kind = raw_y16_kind(src)
        try:
            self.cap = (Y16Stream(src, kind, cfg.size, cfg.rate_hz, now, self._stop) if kind is not None
                        else open_v4l2(src, cfg.size))
        except BaseException:
            if self.port is not None:
                self.port.close()
            raise

    def _loop(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        next_out = self.now()
        if self.control is not None:
            self.fpa_c = self.control.fpa_temperature_c(self.cfg.timeout_s)
            if self.cfg.ffc_at_start:
                self.control.ffc(self.cfg.timeout_s)
        while not self._stop.is_set():
            ok, frame = self.cap.read()
            if not ok:
                raise RuntimeError("the camera stopped delivering frames")
            t = self.now()
            self.counters.frames_grabbed += 1
            if t >= next_out:
                next_out = max(next_out + period, t)
                msg = thermal_from_frame(t, frame, self.k, self.cal)
                self.last_median_count = float(np.median(msg.counts))
                self._ready.set()
                self.emit("thermal", msg)
                self.counters.frames_published += 1

    def close(self) -> None:
        self._join(3.0)
        self.cap.release()
        if self.port is not None:
            self.port.close()

