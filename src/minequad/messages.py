"""Typed messages for every stream of the paper's robot (Fig. 2, Fig. 3).

Every message carries ``stamp`` (seconds on the backend's clock) and ``frame``
(the sensor or body frame its data is expressed in). Arrays are numpy; shapes
and dtypes are checked on construction so that a bad driver or simulator fails
at the boundary with a message naming the field, not deep inside an algorithm.

Conventions: SI units, radians, right-handed frames, x forward / y left / z up
for the body, quaternions (w, x, y, z) as in MuJoCo.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


def _check_array(name: str, value: np.ndarray, ndim: int, dtype_kind: str | None = None,
                 shape: tuple[int | None, ...] | None = None) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise TypeError(f"{name}: expected a numpy array, got {type(value).__name__}")
    if value.ndim != ndim:
        raise ValueError(f"{name}: expected {ndim}-D array, got shape {value.shape}")
    if shape is not None:
        for axis, (want, got) in enumerate(zip(shape, value.shape, strict=True)):
            if want is not None and want != got:
                raise ValueError(f"{name}: axis {axis} must have size {want}, got shape {value.shape}")
    if dtype_kind is not None and value.dtype.kind not in dtype_kind:
        raise ValueError(f"{name}: dtype {value.dtype} not allowed (kinds {dtype_kind!r})")
    return value


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(r, dtype=float)
    trace = r00 + r11 + r22
    if trace > 0:  # pick the largest of w, x, y, z to divide by: numerically safe everywhere
        s = 2.0 * np.sqrt(trace + 1.0)
        q = np.array([0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s])
    elif r00 > r11 and r00 > r22:
        s = 2.0 * np.sqrt(1.0 + r00 - r11 - r22)
        q = np.array([(r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s])
    elif r11 > r22:
        s = 2.0 * np.sqrt(1.0 + r11 - r00 - r22)
        q = np.array([(r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + r22 - r00 - r11)
        q = np.array([(r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


@dataclass(frozen=True)
class Pose:
    """A rigid transform: position (3,) and unit quaternion (w, x, y, z)."""

    position: np.ndarray
    quaternion: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", np.asarray(self.position, dtype=float))
        object.__setattr__(self, "quaternion", np.asarray(self.quaternion, dtype=float))
        _check_array("Pose.position", self.position, 1, "f", (3,))
        _check_array("Pose.quaternion", self.quaternion, 1, "f", (4,))
        n = float(np.linalg.norm(self.quaternion))
        if not np.isfinite(n) or abs(n - 1.0) > 1e-3:
            raise ValueError(f"Pose.quaternion must be unit length, has norm {n}")

    @property
    def yaw(self) -> float:
        w, x, y, z = self.quaternion
        return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))

    def rotation_matrix(self) -> np.ndarray:
        return quat_to_matrix(self.quaternion)

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous transform."""
        t = np.eye(4)
        t[:3, :3] = self.rotation_matrix()
        t[:3, 3] = self.position
        return t

    @staticmethod
    def from_matrix(m: np.ndarray) -> Pose:
        """A Pose from a 4x4 rigid transform."""
        m = np.asarray(m, dtype=float)
        return Pose(m[:3, 3].copy(), matrix_to_quat(m[:3, :3]))

    @staticmethod
    def from_xy_yaw(x: float, y: float, yaw: float, z: float = 0.0) -> Pose:
        return Pose(np.array([x, y, z]), np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]))


@dataclass(frozen=True)
class LidarScan:
    """One LiDAR sweep as a range image (Ouster OS-1 64).

    ``ranges[r, c]`` is the range in metres of beam ``r`` (row 0 = highest
    elevation) at column ``c``; 0 marks no return. ``column_stamps[c]`` is the
    time column ``c`` was measured: the sweep is motion-distorted and consumers
    de-rotate it. ``elevations`` (rows) and ``azimuths`` (columns) are the beam
    angles in the sensor frame, azimuth measured from +x towards +y.
    """

    stamp: float
    frame: str
    ranges: np.ndarray
    intensity: np.ndarray
    column_stamps: np.ndarray
    elevations: np.ndarray
    azimuths: np.ndarray

    def __post_init__(self) -> None:
        _check_array("LidarScan.ranges", self.ranges, 2, "f")
        rows, cols = self.ranges.shape
        _check_array("LidarScan.intensity", self.intensity, 2, "fui", (rows, cols))
        _check_array("LidarScan.column_stamps", self.column_stamps, 1, "f", (cols,))
        _check_array("LidarScan.elevations", self.elevations, 1, "f", (rows,))
        _check_array("LidarScan.azimuths", self.azimuths, 1, "f", (cols,))

    @property
    def shape(self) -> tuple[int, int]:
        return self.ranges.shape  # type: ignore[return-value]

    def points(self) -> np.ndarray:
        """(N, 3) points in the sensor frame, no-returns dropped, no de-skew."""
        el = self.elevations[:, None]
        az = self.azimuths[None, :]
        r = self.ranges
        xyz = np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az),
                        r * np.sin(el) * np.ones_like(az)], axis=-1)
        return xyz[r > 0]


@dataclass(frozen=True)
class BeamGeometry:
    """A LiDAR's beam angles, in :class:`LidarScan`'s convention: ``elevations`` per row (top first)
    and ``azimuths`` per column, radians, sensor frame. What a consumer needs to turn a range image
    into points without a scan at hand (e.g. keyframe depth images at the basestation)."""

    elevations: np.ndarray
    azimuths: np.ndarray

    def __post_init__(self) -> None:
        for name in ("elevations", "azimuths"):
            value = getattr(self, name)
            _check_array(f"BeamGeometry.{name}", value, 1, "f")
            if value.dtype != np.float64:
                raise ValueError(f"BeamGeometry.{name}: dtype {value.dtype} must be float64")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"BeamGeometry.{name}: NaN or infinite angle")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of the range images this geometry describes."""
        return len(self.elevations), len(self.azimuths)

    def to_dict(self) -> dict[str, list[float]]:
        return {"elevations": self.elevations.tolist(), "azimuths": self.azimuths.tolist()}

    @staticmethod
    def from_dict(d: dict[str, list[float]]) -> BeamGeometry:
        return BeamGeometry(np.asarray(d["elevations"], np.float64), np.asarray(d["azimuths"], np.float64))


@dataclass(frozen=True)
class Imu:
    stamp: float
    frame: str
    angular_velocity: np.ndarray  # rad/s, (3,)
    linear_acceleration: np.ndarray  # m/s^2 specific force, (3,)

    def __post_init__(self) -> None:
        _check_array("Imu.angular_velocity", self.angular_velocity, 1, "f", (3,))
        _check_array("Imu.linear_acceleration", self.linear_acceleration, 1, "f", (3,))


@dataclass(frozen=True)
class CameraIntrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"CameraIntrinsics: size must be positive, got {self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"CameraIntrinsics: focal lengths must be positive, got {self.fx}, {self.fy}")

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class TofDepth:
    """pmd pico flexx depth image: metres along the optical axis (z), 0 = invalid."""

    stamp: float
    frame: str
    depth: np.ndarray
    intrinsics: CameraIntrinsics

    def __post_init__(self) -> None:
        _check_array("TofDepth.depth", self.depth, 2, "f",
                     (self.intrinsics.height, self.intrinsics.width))


@dataclass(frozen=True)
class OdomPose:
    """Visual-inertial odometry (RealSense T265) in its own drifting odom frame."""

    stamp: float
    frame: str
    pose: Pose
    linear_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    confidence: int = 3  # T265 tracker confidence: 0 failed .. 3 high

    def __post_init__(self) -> None:
        _check_array("OdomPose.linear_velocity", np.asarray(self.linear_velocity), 1, "f", (3,))
        _check_array("OdomPose.angular_velocity", np.asarray(self.angular_velocity), 1, "f", (3,))


@dataclass(frozen=True)
class StereoFrame:
    """ZED Mini: rectified left/right RGB (H, W, 3) uint8 and depth of the left camera."""

    stamp: float
    frame: str
    left: np.ndarray
    right: np.ndarray
    depth: np.ndarray
    intrinsics: CameraIntrinsics
    baseline_m: float

    def __post_init__(self) -> None:
        hw = (self.intrinsics.height, self.intrinsics.width)
        _check_array("StereoFrame.left", self.left, 3, "u", (*hw, 3))
        _check_array("StereoFrame.right", self.right, 3, "u", (*hw, 3))
        _check_array("StereoFrame.depth", self.depth, 2, "f", hw)
        if not self.baseline_m > 0:
            raise ValueError(f"StereoFrame.baseline_m must be positive, got {self.baseline_m}")


@dataclass(frozen=True)
class ThermalImage:
    """FLIR Boson: per-pixel temperature in degrees Celsius."""

    stamp: float
    frame: str
    temperature_c: np.ndarray
    intrinsics: CameraIntrinsics

    def __post_init__(self) -> None:
        _check_array("ThermalImage.temperature_c", self.temperature_c, 2, "f",
                     (self.intrinsics.height, self.intrinsics.width))


@dataclass(frozen=True)
class SegmentationImage:
    """Ground-truth labels per camera pixel (simulation only): class id and instance id."""

    stamp: float
    frame: str
    class_id: np.ndarray  # (H, W) uint8, see ARTIFACT_CLASSES; 0 = background
    instance_id: np.ndarray  # (H, W) int32, -1 = none

    def __post_init__(self) -> None:
        _check_array("SegmentationImage.class_id", self.class_id, 2, "u")
        _check_array("SegmentationImage.instance_id", self.instance_id, 2, "i", self.class_id.shape)


@dataclass(frozen=True)
class BluetoothDevice:
    mac: str
    rssi_dbm: float
    name: str = ""


@dataclass(frozen=True)
class BluetoothScan:
    """One HC-05 inquiry: the devices heard and their signal strength."""

    stamp: float
    frame: str
    devices: tuple[BluetoothDevice, ...]


@dataclass(frozen=True)
class LinkQuality:
    """Radio link from this node to ``peer`` (Rajant mesh)."""

    stamp: float
    peer: str
    connected: bool
    rssi_dbm: float
    bandwidth_bps: float


class Mode(enum.Enum):
    """Locomotion modes the Vision 60 mainboard accepts."""

    SIT = "sit"
    STAND = "stand"
    WALK = "walk"
    ESTOP = "estop"


@dataclass(frozen=True)
class Twist:
    """Body-frame velocity command, as sent to the mainboard over UDP."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0

    def __post_init__(self) -> None:
        for name in ("vx", "vy", "wz"):
            v = getattr(self, name)
            if not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v):
                raise ValueError(f"Twist.{name} must be a finite number, got {v!r}")


@dataclass(frozen=True)
class RobotState:
    stamp: float
    pose: Pose  # ground truth in simulation, mainboard estimate on hardware
    mode: Mode
    fallen: bool
    twist: Twist = Twist()  # measured body twist


ARTIFACT_CLASSES: tuple[str, ...] = (
    "background", "fire_extinguisher", "backpack", "drill", "cell_phone", "survivor",
)
"""Class ids of the five SubT Tunnel Circuit artifact types; index = class id."""

SensorMessage = (LidarScan | Imu | TofDepth | OdomPose | StereoFrame | ThermalImage
                 | SegmentationImage | BluetoothScan | LinkQuality)
