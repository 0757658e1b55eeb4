"""The fused point cloud P of Sec. V-A: Ouster and ToF points in the levelled robot frame.

The levelled robot frame has its origin at the body, x along the body heading projected on the
ground plane, z up along gravity: the height map's frame. Sensor extrinsics are site poses in the
body frame (sensor frame: x along the look direction, y left, z up).
"""

from __future__ import annotations

import numpy as np

from minequad.geometry import quat_conjugate, quat_multiply, se3_inverse, transform_points
from minequad.messages import LidarScan, Pose, TofDepth


def compose(a: Pose, b: Pose) -> Pose:
    """The pose a * b."""
    q = quat_multiply(a.quaternion, b.quaternion)
    return Pose(a.position + a.rotation_matrix() @ b.position, q / np.linalg.norm(q))


def inverse(a: Pose) -> Pose:
    return Pose(-(a.rotation_matrix().T @ a.position), quat_conjugate(a.quaternion))


def levelling(body_in_odom: Pose) -> np.ndarray:
    """4x4 taking body-frame points to the levelled robot frame (removes roll and pitch)."""
    yaw = body_in_odom.yaw
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.eye(4)
    t[:3, :3] = rz.T @ body_in_odom.rotation_matrix()
    return t


_DIRS: dict[bytes, np.ndarray] = {}


def _beam_directions(elevations: np.ndarray, azimuths: np.ndarray) -> np.ndarray:
    """(H, W, 3) float32 unit vectors of a scan's beams, cached per scan geometry."""
    key = elevations.tobytes() + azimuths.tobytes()
    d = _DIRS.get(key)
    if d is None:
        el = elevations.astype(np.float64)[:, None]
        az = azimuths.astype(np.float64)[None, :]
        d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)],
                     axis=-1).astype(np.float32)
        if len(_DIRS) > 4:
            _DIRS.clear()
        _DIRS[key] = d
    return d


def lidar_points(scan: LidarScan, max_range: float) -> np.ndarray:
    """(N, 3) float32 points of a scan in its sensor frame, no-returns and far returns dropped."""
    r = scan.ranges
    ok = (r > 0) & (r <= max_range)
    return _beam_directions(scan.elevations, scan.azimuths)[ok] * r[ok].astype(np.float32)[:, None]


def tof_points(tof: TofDepth, max_range: float, stride: int = 1) -> np.ndarray:
    """(N, 3) float32 points of a ToF depth image in its sensor frame (x = optical axis, y left, z up).

    Pixel (u, v) with depth z along the optical axis is at (z, -(u - cx) z / fx, -(v - cy) z / fy):
    image right is -y, image down is -z. ``stride`` keeps every stride-th pixel each way."""
    k = tof.intrinsics
    z = tof.depth[::stride, ::stride].astype(np.float32)
    v, u = np.indices(z.shape, dtype=np.float32) * np.float32(stride)
    ok = (z > 0) & (z <= max_range)
    zz = z[ok]
    return np.stack([zz, -(u[ok] - k.cx) * zz / k.fx, -(v[ok] - k.cy) * zz / k.fy], axis=-1)


def levelled_frame(body_in_odom: Pose) -> np.ndarray:
    """4x4 pose of the levelled robot frame in odometry: the body's position and yaw only."""
    yaw = body_in_odom.yaw
    t = np.eye(4)
    t[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    t[:3, 3] = body_in_odom.position
    return t


def fused_parts(body_in_odom: Pose, sensors: list[tuple[np.ndarray, Pose]],
                body_at_stamp: list[Pose] | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """Sensor-frame clouds with their sensor-in-body pose -> (points, 4x4 to the levelled frame now).

    ``body_at_stamp``: the body pose when each cloud was measured (default: now), so that a cloud
    measured a few centimetres ago lands where it belongs in the current frame."""
    inv_now = se3_inverse(levelled_frame(body_in_odom))
    poses = body_at_stamp if body_at_stamp is not None else [body_in_odom] * len(sensors)
    return [(p, inv_now @ b.matrix() @ ext.matrix()) for (p, ext), b in zip(sensors, poses, strict=True)
            if len(p)]


def fused_cloud(body_in_odom: Pose, sensors: list[tuple[np.ndarray, Pose]]) -> np.ndarray:
    """The fused cloud P as one (N, 3) array in the levelled robot frame."""
    out = [transform_points(T, p) for p, T in fused_parts(body_in_odom, sensors)]
    return np.concatenate(out) if out else np.empty((0, 3), np.float32)
