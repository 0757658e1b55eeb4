"""Sensor data of an analytic drift, for tests and the benchmark before (or besides) the simulator.

The drift runs along odometry x: floor z = 0 (plus optional rubble boxes and rails), walls at
|y| = width / 2, roof z = height. Rays are cast analytically (slab intersection), so the data is
exact and cheap: a 64 x 1024 OS-1 scan and 224 x 171 pico flexx images of a known scene.
"""

from __future__ import annotations

import numpy as np

from minequad.messages import CameraIntrinsics, LidarScan, Pose, TofDepth
from minequad.planning.cloud import compose  # noqa: F401  (re-exported for scene building)


class BoxDrift:
    """A straight drift with axis-aligned boxes on the floor (rubble, rails), all analytic."""

    def __init__(self, width: float = 4.0, height: float = 3.0,
                 boxes: list[tuple[float, float, float, float, float]] | None = None) -> None:
        self.width = width
        self.height = height
        # (x0, x1, y0, y1, top): a solid from the floor up to z = top
        self.boxes = np.array(boxes if boxes else [], dtype=float).reshape(-1, 5)

    def cast(self, origins: np.ndarray, dirs: np.ndarray, max_range: float = 120.0) -> np.ndarray:
        """Range along each unit direction to the first surface, 0 where nothing within range."""
        o = np.broadcast_to(origins, dirs.shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.full(dirs.shape[:-1], np.inf)
            for z in (0.0, self.height):
                tz = (z - o[..., 2]) / dirs[..., 2]
                t = np.where((tz > 1e-6) & (tz < t), tz, t)
            for y in (-self.width / 2, self.width / 2):
                ty = (y - o[..., 1]) / dirs[..., 1]
                t = np.where((ty > 1e-6) & (ty < t), ty, t)
            for x0, x1, y0, y1, top in self.boxes:
                lo = np.array([x0, y0, -1.0])
                hi = np.array([x1, y1, top])
                t1 = (lo - o) / dirs
                t2 = (hi - o) / dirs
                tn = np.nanmax(np.minimum(t1, t2), axis=-1)
                tf = np.nanmin(np.maximum(t1, t2), axis=-1)
                hit = (tf >= tn) & (tn > 1e-6)
                t = np.where(hit & (tn < t), tn, t)
        return np.where(t <= max_range, t, 0.0)

    def ground(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height of the top surface at (x, y)."""
        z = np.zeros(np.broadcast(x, y).shape)
        for x0, x1, y0, y1, top in self.boxes:
            z = np.where((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1), np.maximum(z, top), z)
        return z


def os1_scan(world: BoxDrift, sensor_in_odom: Pose, stamp: float = 0.0, rows: int = 64, cols: int = 1024,
             rng: np.random.Generator | None = None, noise: float = 0.0) -> LidarScan:
    """Ouster OS-1 64 (+-16.6 deg) scan of the drift from a sensor pose."""
    el = np.deg2rad(np.linspace(16.6, -16.6, rows))
    az = np.linspace(0, 2 * np.pi, cols, endpoint=False)
    d = np.stack([np.cos(el)[:, None] * np.cos(az)[None, :], np.cos(el)[:, None] * np.sin(az)[None, :],
                  np.sin(el)[:, None] * np.ones(cols)[None, :]], axis=-1)
    R = sensor_in_odom.rotation_matrix()
    r = world.cast(sensor_in_odom.position, d @ R.T, max_range=120.0)
    if rng is not None and noise > 0:
        r = np.where(r > 0, r + rng.normal(0, noise, r.shape), 0.0)
    return LidarScan(stamp=stamp, frame="lidar", ranges=r.astype(np.float32),
                     intensity=np.zeros((rows, cols), np.float32), column_stamps=np.full(cols, stamp),
                     elevations=el, azimuths=az)


PICO_FLEXX = CameraIntrinsics(width=224, height=171, fx=210.0, fy=210.0, cx=111.5, cy=85.0)


def tof_depth(world: BoxDrift, sensor_in_odom: Pose, frame: str, stamp: float = 0.0,
              intrinsics: CameraIntrinsics = PICO_FLEXX, max_range: float = 4.0) -> TofDepth:
    """pico flexx depth (along the optical axis = sensor x) of the drift from a sensor pose."""
    k = intrinsics
    v, u = np.indices((k.height, k.width), dtype=float)
    ray = np.stack([np.ones_like(u), -(u - k.cx) / k.fx, -(v - k.cy) / k.fy], axis=-1)
    unit = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    r = world.cast(sensor_in_odom.position, unit @ sensor_in_odom.rotation_matrix().T, max_range=max_range)
    depth = r * unit[..., 0]  # range -> depth along the optical axis
    return TofDepth(stamp=stamp, frame=frame, depth=depth.astype(np.float32), intrinsics=k)
