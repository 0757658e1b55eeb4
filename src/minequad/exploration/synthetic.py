"""Hand-made LiDAR sweeps of tunnel layouts, for tests and the detection benchmark.

A layout is a set of straight drifts (segments with a half width) with a flat floor and roof; a
sweep is cast in 2-D from a pose (ray marching through the union of the drifts) and lifted to the
64 beams of an OS-1 by the floor and roof distances.
"""

from __future__ import annotations

import numpy as np

from minequad.messages import LidarScan


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def free(p: np.ndarray, drifts: list[tuple[tuple[float, float], tuple[float, float], float]]) -> np.ndarray:
    """Mask of points (..., 2) inside any drift (segment a-b of half width w)."""
    inside = np.zeros(p.shape[:-1], bool)
    for a, b, w in drifts:
        inside |= _seg_dist(p, np.asarray(a, float), np.asarray(b, float)) < w
    return inside


def sweep(
    drifts,
    x: float,
    y: float,
    yaw: float,
    columns: int = 1024,
    beams: int = 64,
    vfov_deg: float = 33.2,
    sensor_z: float = 0.6,
    roof_z: float = 3.0,
    max_range: float = 60.0,
    step: float = 0.1,
    stamp: float = 0.0,
) -> LidarScan:
    """A sweep from the sensor at (x, y, yaw); azimuths from +pi down as the OS-1 driver orders them."""
    az = np.pi - 2 * np.pi * np.arange(columns) / columns
    el = np.radians(np.linspace(vfov_deg / 2, -vfov_deg / 2, beams))
    t = np.arange(step, max_range, step)
    world = az + yaw
    pts = np.stack([x + np.cos(world)[:, None] * t[None], y + np.sin(world)[:, None] * t[None]], -1)
    inside = free(pts, drifts)
    out = ~inside
    first = np.where(out.any(axis=1), out.argmax(axis=1), len(t) - 1)
    horiz = np.where(out.any(axis=1), t[first], np.inf)
    with np.errstate(divide="ignore"):
        lim = np.where(
            el > 0, (roof_z - sensor_z) / np.tan(el), np.where(el < 0, sensor_z / np.tan(-el), np.inf)
        )
    h = np.minimum(horiz[None, :], lim[:, None])
    r = h / np.cos(el)[:, None]
    r[~np.isfinite(r) | (r > max_range)] = 0.0
    return LidarScan(
        stamp, "lidar", r.astype(np.float32), np.ones_like(r, np.float32), np.full(columns, stamp), el, az
    )


def straight(length: float = 60.0, width: float = 4.0):
    return [((-10.0, 0.0), (length, 0.0), width / 2)]


def tee(width: float = 4.0, arm: float = 40.0):
    """Drift along +x to (20, 0) where it meets a cross drift along y: a T."""
    return [((-10.0, 0.0), (20.0, 0.0), width / 2), ((20.0, -arm), (20.0, arm), width / 2)]


def cross(width: float = 4.0, arm: float = 40.0):
    return [((-10.0, 0.0), (20.0 + arm, 0.0), width / 2), ((20.0, -arm), (20.0, arm), width / 2)]


def dead_end(length: float = 20.0, width: float = 4.0):
    return [((-10.0, 0.0), (length, 0.0), width / 2)]
