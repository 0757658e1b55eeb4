"""Recorded mapper input: LidarScan, Imu and OdomPose sequences in one ``.npz`` file.

Format ``minequad-scans-1`` (``numpy.savez_compressed``):

- ``format`` = "minequad-scans-1"
- ``elevations`` (H,), ``azimuths`` (W,): beam angles, radians
- ``lidar_stamp`` (N,), ``lidar_ranges`` (N, H, W) float32 (0 = no return),
  ``lidar_column_stamps`` (N, W)
- ``imu_stamp`` (M,), ``imu_gyro`` (M, 3) rad/s, ``imu_accel`` (M, 3) m/s^2
- ``odom_stamp`` (K,), ``odom_position`` (K, 3), ``odom_quaternion`` (K, 4) wxyz
- optional ``truth_pose`` (N, 4, 4): world from LiDAR at each sweep start (simulation)
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from minequad.errors import UserError
from minequad.messages import Imu, LidarScan, OdomPose, Pose

FORMAT = "minequad-scans-1"
_SHAPES = {
    "elevations": (None,),
    "azimuths": (None,),
    "lidar_stamp": (None,),
    "lidar_ranges": (None, None, None),
    "lidar_column_stamps": (None, None),
    "imu_stamp": (None,),
    "imu_gyro": (None, 3),
    "imu_accel": (None, 3),
    "odom_stamp": (None,),
    "odom_position": (None, 3),
    "odom_quaternion": (None, 4),
}


@dataclass
class ScanRecorder:
    """Collects messages as they arrive; :meth:`save` writes the file."""

    scans: list[LidarScan] = field(default_factory=list)
    imu: list[Imu] = field(default_factory=list)
    odom: list[OdomPose] = field(default_factory=list)
    truth: list[np.ndarray] = field(default_factory=list)

    def save(self, path: Path) -> None:
        if not self.scans:
            raise UserError(f"{path}: no LiDAR sweeps recorded, nothing to save")
        s0 = self.scans[0]
        data = {
            "format": np.array(FORMAT),
            "elevations": s0.elevations,
            "azimuths": s0.azimuths,
            "lidar_stamp": np.array([s.stamp for s in self.scans]),
            "lidar_ranges": np.stack([s.ranges for s in self.scans]).astype(np.float32),
            "lidar_column_stamps": np.stack([s.column_stamps for s in self.scans]),
            "imu_stamp": np.array([m.stamp for m in self.imu]).reshape(-1),
            "imu_gyro": np.array([m.angular_velocity for m in self.imu]).reshape(-1, 3),
            "imu_accel": np.array([m.linear_acceleration for m in self.imu]).reshape(-1, 3),
            "odom_stamp": np.array([m.stamp for m in self.odom]).reshape(-1),
            "odom_position": np.array([m.pose.position for m in self.odom]).reshape(-1, 3),
            "odom_quaternion": np.array([m.pose.quaternion for m in self.odom]).reshape(-1, 4),
        }
        if len(self.truth) == len(self.scans):
            data["truth_pose"] = np.stack(self.truth)
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **data)


@dataclass
class Recording:
    path: Path
    data: dict[str, np.ndarray]

    @property
    def n_sweeps(self) -> int:
        return len(self.data["lidar_stamp"])

    @property
    def truth(self) -> np.ndarray | None:
        return self.data.get("truth_pose")

    def events(self) -> Iterator[tuple[str, object]]:
        """("imu"|"odom"|"lidar", message) in time order (IMU/odom first at equal stamps)."""
        d = self.data
        ev = (
            [(float(t), 0, "imu", i) for i, t in enumerate(d["imu_stamp"])]
            + [(float(t), 0, "odom", i) for i, t in enumerate(d["odom_stamp"])]
            + [(float(t), 1, "lidar", i) for i, t in enumerate(d["lidar_stamp"])]
        )
        ev.sort(key=lambda e: (e[0], e[1]))
        el, az = d["elevations"], d["azimuths"]
        for t, _, kind, i in ev:
            if kind == "imu":
                yield kind, Imu(t, "imu", d["imu_gyro"][i].astype(float), d["imu_accel"][i].astype(float))
            elif kind == "odom":
                q = d["odom_quaternion"][i].astype(float)
                yield (
                    kind,
                    OdomPose(
                        t, "t265_odom", Pose(d["odom_position"][i].astype(float), q / np.linalg.norm(q))
                    ),
                )
            else:
                r = d["lidar_ranges"][i]
                yield (
                    kind,
                    LidarScan(
                        t, "lidar", r, np.zeros_like(r), d["lidar_column_stamps"][i].astype(float), el, az
                    ),
                )


def load_scans(path: Path) -> Recording:
    """Read and check a recording; any problem is a UserError naming the file and the field."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except (OSError, ValueError) as e:
        raise UserError(f"{path}: not a readable .npz file ({e})") from None
    fmt = str(data.get("format", ""))
    if fmt != FORMAT:
        raise UserError(f"{path}: format: expected {FORMAT!r}, got {fmt!r}")
    for key, shape in _SHAPES.items():
        if key not in data:
            raise UserError(f"{path}: {key}: missing")
        a = data[key]
        if a.ndim != len(shape) or any(w is not None and w != g for w, g in zip(shape, a.shape, strict=True)):
            raise UserError(f"{path}: {key}: wrong shape {a.shape}")
        if a.dtype.kind not in "fiu":
            raise UserError(f"{path}: {key}: not numeric (dtype {a.dtype})")
        if not np.all(np.isfinite(a)):
            raise UserError(f"{path}: {key}: contains NaN or inf")
    n, h, w = data["lidar_ranges"].shape
    if n == 0:
        raise UserError(f"{path}: lidar_ranges: no sweeps")
    if (h, w) != (len(data["elevations"]), len(data["azimuths"])):
        raise UserError(
            f"{path}: lidar_ranges: sweeps are {h}x{w} but elevations x azimuths is "
            f"{len(data['elevations'])}x{len(data['azimuths'])}"
        )
    if data["lidar_column_stamps"].shape != (n, w) or len(data["lidar_stamp"]) != n:
        raise UserError(
            f"{path}: lidar_column_stamps: expected shape {(n, w)} (one stamp per column per sweep)"
        )
    for key, ref in (
        ("imu_gyro", "imu_stamp"),
        ("imu_accel", "imu_stamp"),
        ("odom_position", "odom_stamp"),
        ("odom_quaternion", "odom_stamp"),
    ):
        if len(data[key]) != len(data[ref]):
            raise UserError(f"{path}: {key}: {len(data[key])} rows but {len(data[ref])} in {ref}")
    if np.any(data["lidar_ranges"] < 0):
        raise UserError(f"{path}: lidar_ranges: negative ranges")
    qn = np.linalg.norm(data["odom_quaternion"], axis=1)
    if np.any(np.abs(qn - 1.0) > 1e-3):
        raise UserError(f"{path}: odom_quaternion: not unit quaternions")
    if "truth_pose" in data and data["truth_pose"].shape != (n, 4, 4):
        raise UserError(f"{path}: truth_pose: expected shape {(n, 4, 4)}")
    return Recording(path, data)
