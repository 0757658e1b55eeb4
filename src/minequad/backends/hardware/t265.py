"""Intel RealSense T265 visual-inertial odometry through pyrealsense2 (<= 2.53.1), as ``OdomPose``.

librealsense dropped the T265 in 2.54.1, so the optional extra pins ``pyrealsense2<=2.53.1``
(``pip install 'minequad[t265]'``; on the Jetson it is built from source with Python bindings).
The pose stream gives translation, velocity, angular velocity and rotation of the device in its
own start frame, both in the T265's axes (x right, y up, z backward: out of the back of the camera),
and ``tracker_confidence`` 0-3. :func:`odom_from_t265` re-expresses them in ours (x forward, y left,
z up), as the simulated T265 publishes them: pose and linear velocity in the odom frame, angular
velocity in the sensor frame. A ``.bag`` recording can stand in for the device (``bag``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pydantic

from minequad.backends.hardware.device import DeviceThread
from minequad.config import BaseConfig
from minequad.errors import UserError
from minequad.geometry import matrix_to_quat, quat_to_matrix
from minequad.messages import OdomPose, Pose

LAST_VERSION = (2, 53, 1)  # the last librealsense release with the T265
# Our axes (rows) in the T265's: forward = -z, left = -x, up = +y.
OURS_FROM_T265 = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


class T265DeviceConfig(BaseConfig):
    enabled: bool = False  # the optional pyrealsense2 <= 2.53.1 must be installed
    serial: str | None = None  # the device's serial number; None: the first T265 found
    bag: Path | None = None  # replay a .bag recording instead of the device
    rate_hz: float = pydantic.Field(200.0, gt=0, le=200.0)  # OdomPoses published (the pose stream is 200 Hz)
    timeout_s: float = pydantic.Field(5.0, gt=0)


def odom_from_t265(stamp: float, translation: Any, velocity: Any, angular_velocity: Any, rotation_xyzw: Any,
                   confidence: int, frame: str = "t265_odom") -> OdomPose:
    """An ``OdomPose`` in our axes from the T265's pose data (vectors as (x, y, z), the rotation as
    librealsense's quaternion (x, y, z, w))."""
    vec = [np.asarray(v, float).reshape(3) for v in (translation, velocity, angular_velocity)]
    x, y, z, w = (float(c) for c in np.asarray(rotation_xyzw, float).reshape(4))
    q = np.array([w, x, y, z])
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or abs(n - 1.0) > 1e-3:
        raise ValueError(f"T265 rotation {rotation_xyzw!r} is not a unit quaternion (norm {n:.4f})")
    if not all(np.isfinite(v).all() for v in vec):
        raise ValueError("T265 pose data is not finite")
    if int(confidence) not in (0, 1, 2, 3):
        raise ValueError(f"T265 tracker_confidence {confidence!r} is not 0..3")
    c = OURS_FROM_T265
    rot = c @ quat_to_matrix(q / n) @ c.T  # both the start frame and the device frame re-expressed
    ang_world = c @ vec[2]
    return OdomPose(stamp=float(stamp), frame=frame, pose=Pose(c @ vec[0], matrix_to_quat(rot)),
                    linear_velocity=c @ vec[1], angular_velocity=rot.T @ ang_world,
                    confidence=int(confidence))


def import_pyrealsense2() -> Any:
    """The module, or a one-line UserError saying why the T265 cannot be used."""
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise UserError("t265: pyrealsense2 is not installed (pip install 'minequad[t265]': "
                        "pyrealsense2<=2.53.1, the last librealsense with the T265)") from None
    version = getattr(rs, "__version__", "")
    parts = tuple(int(p) for p in version.split(".")[:3] if p.isdigit())
    if len(parts) == 3 and parts > LAST_VERSION:
        raise UserError(f"t265: pyrealsense2 {version} has no T265 support (removed in 2.54.1); install "
                        f"pyrealsense2<=2.53.1")
    return rs


@dataclass
class T265Counters:
    poses: int = 0
    low_confidence: int = 0  # published with tracker_confidence below 2


class T265Driver(DeviceThread):
    """Thread waiting on the pose stream; emits ``("odom", OdomPose)`` at ``rate_hz``."""

    name = "t265"
    first = "pose"

    def __init__(self, cfg: T265DeviceConfig, now: Callable[[], float],
                 emit: Callable[[str, Any], None]) -> None:
        super().__init__()
        rs = import_pyrealsense2()
        self.cfg, self.now, self.emit = cfg, now, emit
        self.address = str(cfg.bag) if cfg.bag is not None else (cfg.serial or "first T265")
        self.counters = T265Counters()
        conf = rs.config()
        if cfg.bag is not None:
            conf.enable_device_from_file(str(cfg.bag))
        elif cfg.serial:
            conf.enable_device(cfg.serial)
        conf.enable_stream(rs.stream.pose)
        self.pipe = rs.pipeline()
        try:
            self.pipe.start(conf)
        except RuntimeError as e:
            raise UserError(f"t265 {self.address}: cannot start the pose stream: {e}") from None

    def _loop(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        next_out = self.now()
        while not self._stop.is_set():
            frames = self.pipe.wait_for_frames(int(self.cfg.timeout_s * 1000))
            pose = frames.get_pose_frame()
            if not pose:
                continue
            t = self.now()
            if t < next_out:
                continue
            next_out = max(next_out + period, t)
            d = pose.get_pose_data()
            v3 = lambda v: (v.x, v.y, v.z)  # noqa: E731 - librealsense's vector
            msg = odom_from_t265(t, v3(d.translation), v3(d.velocity), v3(d.angular_velocity),
                                 (d.rotation.x, d.rotation.y, d.rotation.z, d.rotation.w),
                                 d.tracker_confidence)
            self.counters.poses += 1
            self.counters.low_confidence += msg.confidence < 2
            self._ready.set()
            self.emit("odom", msg)

    def close(self) -> None:
        self._join(self.cfg.timeout_s + 1.0)
        self.pipe.stop()
