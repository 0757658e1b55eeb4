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
import functools
from dataclasses import dataclass, field

import numpy as np

from minequad.geometry import matrix_to_quat, pose_to_matrix, quat_to_matrix, quat_yaw, yaw_quat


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
        return quat_yaw(self.quaternion)

    def rotation_matrix(self) -> np.ndarray:
        return quat_to_matrix(self.quaternion)

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous transform."""
        return pose_to_matrix(self.position, self.quaternion)

    @staticmethod
    def from_matrix(m: np.ndarray) -> Pose:
        """A Pose from a 4x4 rigid transform."""
        m = np.asarray(m, dtype=float)
        return Pose(m[:3, 3].copy(), matrix_to_quat(m[:3, :3]))

    @staticmethod
    def from_xy_yaw(x: float, y: float, yaw: float, z: float = 0.0) -> Pose:
        return Pose(np.array([x, y, z]), yaw_quat(yaw))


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

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """Intrinsics of the same camera resampled to ``width`` x ``height`` (pixel centres kept)."""
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(width, height, self.fx * sx, self.fy * sy,
                                (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)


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
    """ZED Mini: rectified left/right RGB (H, W, 3) uint8 and depth of the left camera, at the image
    size or smaller (matched on the downscaled pair: ``intrinsics.scaled`` to its shape)."""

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
        _check_array("StereoFrame.depth", self.depth, 2, "f")
        if not (0 < self.depth.shape[0] <= hw[0] and 0 < self.depth.shape[1] <= hw[1]):
            raise ValueError(f"StereoFrame.depth: shape {self.depth.shape} is not within the image's {hw}")
        if not self.baseline_m > 0:
            raise ValueError(f"StereoFrame.baseline_m must be positive, got {self.baseline_m}")


@dataclass(frozen=True)
class ThermalCalibration:
    """Boson counts to the detector's scale (degrees C, that of the training data), linear:
    ``temperature_c = offset_c + gain_c_per_count * counts``.

    The default is FLIR's radiometric Y16 convention (TLinear: counts are centikelvin). The plain
    Boson is not radiometric, so on the robot this is a per-camera fit (hardware config
    ``boson.calibration``); the simulator encodes its temperatures with the default and the detector
    decodes them with it, giving back the very floats it was trained on.
    """

    gain_c_per_count: float = 0.01
    offset_c: float = -273.15

    def __post_init__(self) -> None:
        if not (np.isfinite(self.gain_c_per_count) and self.gain_c_per_count > 0):
            raise ValueError(f"ThermalCalibration.gain_c_per_count must be positive, "
                             f"got {self.gain_c_per_count}")
        if not np.isfinite(self.offset_c):
            raise ValueError(f"ThermalCalibration.offset_c must be finite, got {self.offset_c}")

    def to_celsius(self, counts: np.ndarray) -> np.ndarray:
        """float32 degrees C; in float64 on the way, so float counts from :meth:`to_counts` of a float32
        temperature come back as exactly that float32 (the rounding error is far below its last bit)."""
        return (self.offset_c + self.gain_c_per_count * np.asarray(counts, np.float64)).astype(np.float32)

    def to_counts(self, temperature_c: np.ndarray) -> np.ndarray:
        """float64 counts of a temperature (the simulator's camera: unquantized, see :meth:`to_celsius`)."""
        return (np.asarray(temperature_c, np.float64) - self.offset_c) / self.gain_c_per_count


@dataclass(frozen=True)
class ThermalImage:
    """FLIR Boson: raw counts (Y16 ``uint16`` from the camera, float from the simulator) and the
    calibration that turns them into the detector's degrees C (``temperature_c``)."""

    stamp: float
    frame: str
    counts: np.ndarray
    intrinsics: CameraIntrinsics
    calibration: ThermalCalibration = field(default_factory=ThermalCalibration)

    def __post_init__(self) -> None:
        _check_array("ThermalImage.counts", self.counts, 2, "uf",
                     (self.intrinsics.height, self.intrinsics.width))

    @functools.cached_property
    def temperature_c(self) -> np.ndarray:
        """(H, W) float32 degrees C on the detector's scale, computed once."""
        t = self.calibration.to_celsius(self.counts)
        t.setflags(write=False)  # shared by every reader of this message
        return t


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
    battery_v: float | None = None  # the mainboard's battery voltage on hardware; None: not measured


# ---------------------------------------------------------------- what robots report and share
# Bus messages above the sensors that the distributed database also carries (its translators,
# minequad.db.translators, encode them as rows).
@dataclass(frozen=True)
class ArtifactReport:
    """An artifact detection as reported to the operator (position in the robot's map frame)."""

    id: str
    type: str
    position: np.ndarray
    stamp: float
    confidence: float = 1.0  # calibrated: the probability that this report scores (the paper's ratio
    # where no calibration is installed; see minequad.artifacts.confidence)
    keyframe: int = -1  # the keyframe the position is relative to; -1 = map frame
    # what the confidence rests on (minequad.artifacts.confidence.FEATURES: detections, frames, ...)
    evidence: dict[str, float] = field(default_factory=dict)
    thumbnail: bytes = b""  # JPEG crop of the best view, for the operator ("" if none)


@dataclass(frozen=True)
class Keyframe:
    """A keyframe: its id, pose and an encoded image (PNG) of its point cloud / camera view."""

    id: int
    stamp: float
    pose: Pose
    png: bytes
    row_step: int = 0  # the LiDAR image's downsampling into the PNG (depth[::row_step, ::col_step]);
    col_step: int = 0  # 0: not recorded (rows written before steps were), infer them from the PNG shape
    # The beam angles of the LiDAR image the PNG was cut from (rows, top first; columns), in radians, as
    # the robot measured them: the basestation turns the depths back into points with these. None in
    # rows written before they were kept.
    elevations: np.ndarray | None = None
    azimuths: np.ndarray | None = None


EDGE_KINDS: tuple[str, ...] = ("icp", "odom", "loop", "motion")
"""The mapper's pose-graph edge kinds; stored by index, so append only."""


@dataclass(frozen=True)
class PoseGraph:
    """A robot's optimised keyframe pose graph: keyframe ids (N,), poses (N, 7: xyz + quaternion wxyz),
    edges (M, 2) between keyframe ids and each edge's kind (:data:`EDGE_KINDS`; empty for database
    rows written before kinds were kept). ``robot`` names whose keyframes they are (ids restart at 0
    on every robot); "" where the database table names the robot."""

    stamp: float
    node_ids: np.ndarray
    poses: np.ndarray
    edges: np.ndarray
    kinds: tuple[str, ...] = ()
    robot: str = ""

    def __post_init__(self) -> None:
        _check_array("PoseGraph.node_ids", self.node_ids, 1, "iu")
        _check_array("PoseGraph.poses", self.poses, 2, "f", (len(self.node_ids), 7))
        _check_array("PoseGraph.edges", self.edges, 2, "iu", (None, 2))

    def matrices(self) -> dict[int, np.ndarray]:
        """Keyframe id -> 4x4 pose."""
        return {int(i): pose_to_matrix(p[:3], p[3:]) for i, p in zip(self.node_ids, self.poses, strict=True)}


@dataclass(frozen=True)
class MissionStatus:
    """What the operator's status monitor shows besides the RobotState (paper Fig. 4)."""

    stamp: float
    state: str  # the state machine's state
    label: str  # the state with its qualifiers, e.g. "MOVEBASE (fallback: breadcrumbs)"
    elapsed_s: float
    time_limit_s: float
    turns_left: list[str] = field(default_factory=list)
    turns_taken: list[str] = field(default_factory=list)
    keyframes: int = 0


@dataclass(frozen=True)
class BluetoothReport:
    """The strongest signal heard so far from one phone, tagged with the robot pose (paper Sec. VII)."""

    stamp: float
    mac: str
    rssi_dbm: float
    pose: Pose
    name: str = ""


ARTIFACT_CLASSES: tuple[str, ...] = (
    "background", "fire_extinguisher", "backpack", "drill", "cell_phone", "survivor",
)
"""Class ids of the five SubT Tunnel Circuit artifact types; index = class id."""

SensorMessage = (LidarScan | Imu | TofDepth | OdomPose | StereoFrame | ThermalImage
                 | SegmentationImage | BluetoothScan | LinkQuality)


@dataclass(frozen=True)
class FrontierSet:
    """A robot's global frontier memory (map frame, :mod:`minequad.exploration.frontiers`): every
    frontier it has seen and not taken, with its status ("open", "covered", "untraversable",
    "unreachable"), and its claim: the frontier it is walking to (-1: none). Teammates read it from the
    database so that they do not go where it is going."""

    stamp: float
    ids: np.ndarray  # (K,) int
    xy: np.ndarray  # (K, 2)
    bearing: np.ndarray  # (K,) into the tunnel [rad]
    status: tuple[str, ...] = ()
    claim: int = -1

    def __post_init__(self) -> None:
        _check_array("FrontierSet.ids", self.ids, 1, "iu")
        _check_array("FrontierSet.xy", self.xy, 2, "f", (len(self.ids), 2))
        _check_array("FrontierSet.bearing", self.bearing, 1, "f", (len(self.ids),))
        if len(self.status) != len(self.ids):
            raise ValueError(f"FrontierSet.status: {len(self.status)} statuses for {len(self.ids)} frontiers")

    def open_xy(self) -> np.ndarray:
        return self.xy[[s == "open" for s in self.status]].reshape(-1, 2)

    def claim_xy(self) -> np.ndarray | None:
        k = np.nonzero(self.ids == self.claim)[0]
        return self.xy[k[0]] if self.claim >= 0 and len(k) else None


@dataclass(frozen=True)
class Trail:
    """The ``index``-th stretch of a robot's walked trail (map frame, points ``trail_m`` apart): the
    drifts it has covered. A stretch is rewritten (a new version) until it is full."""

    stamp: float
    index: int
    points: np.ndarray  # (N, 2)

    def __post_init__(self) -> None:
        _check_array("Trail.points", self.points, 2, "f", (None, 2))
