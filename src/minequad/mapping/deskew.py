"""De-rotation of a motion-distorted sweep to the time the sweep began (paper Sec. VI).

The OS-1 measures column ``c`` at ``column_stamps[c]``; a robot turning at
1 rad/s rotates ~6 degrees during one 10 Hz sweep. The IMU gyro, integrated
from the sweep start, gives the sensor's rotation at every column; each
column's points are rotated back by it. Translation during the sweep is taken
from the odometry velocity when one is given (a constant-velocity model).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from minequad.mapping import kernels
from minequad.mapping.geometry import Projection
from minequad.messages import LidarScan


def check_scan(scan: LidarScan, projection: Projection | None = None) -> None:
    """Reject sweeps the mapper cannot use, with a message naming what is wrong."""
    if not isinstance(scan, LidarScan):
        raise ValueError(f"scan: expected a LidarScan, got {type(scan).__name__}")
    r = scan.ranges
    if r.size == 0:
        raise ValueError(f"scan.ranges: empty sweep (shape {r.shape})")
    if not np.all(np.isfinite(r)):
        raise ValueError(
            f"scan.ranges: {int((~np.isfinite(r)).sum())} NaN/inf ranges at stamp "
            f"{scan.stamp}; use 0 for no return"
        )
    if np.any(r < 0):
        raise ValueError(f"scan.ranges: negative ranges at stamp {scan.stamp}")
    if not np.all(np.isfinite(scan.column_stamps)):
        raise ValueError(f"scan.column_stamps: NaN/inf at stamp {scan.stamp}")
    if not np.any(r > 0):
        raise ValueError(f"scan.ranges: no returns at all at stamp {scan.stamp}")
    if projection is not None and r.shape != projection.shape:
        raise ValueError(
            f"scan.ranges: shape {r.shape} does not match the mapper's LiDAR "
            f"{projection.shape} (lidar.beams x lidar.columns)"
        )


@dataclass
class DeskewedScan:
    """A sweep as points (H, W, 3) in the sensor frame at ``stamp`` (the sweep start)."""

    stamp: float
    points: np.ndarray  # (H, W, 3) float32
    valid: np.ndarray  # (H, W) bool
    rotation: np.ndarray  # (3, 3) sensor rotation over the whole sweep (start -> end), from the gyro


def _rodrigues(phi: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of rotation vectors (N, 3)."""
    th = np.linalg.norm(phi, axis=1)
    small = th < 1e-9
    k = phi / np.where(small, 1.0, th)[:, None]
    kx = np.zeros((len(phi), 3, 3))
    kx[:, 0, 1], kx[:, 0, 2], kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    kx[:, 1, 0], kx[:, 2, 0], kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], (1 - np.cos(th))[:, None, None]
    return np.eye(3)[None] + s * kx + c * np.einsum("nij,njk->nik", kx, kx)


def gyro_rotations(times: np.ndarray, t0: float, imu_stamps: np.ndarray, gyro: np.ndarray) -> np.ndarray:
    """Rotations (N, 3, 3) from the sensor frame at ``times`` to the frame at ``t0``, integrating
    ``gyro`` (rad/s, sensor frame) sampled at ``imu_stamps`` (zero-order hold: each reading holds
    over the interval that ends at it; the last one holds past the samples)."""
    times = np.asarray(times, float)
    if len(imu_stamps) == 0:
        return np.repeat(np.eye(3)[None], len(times), 0)
    order = np.argsort(imu_stamps)
    ts, w = np.asarray(imu_stamps, float)[order], np.asarray(gyro, float)[order]
    inside = ts[(ts > t0) & (ts < times.max())]
    knots = np.concatenate([[t0], inside])  # interval k starts at knots[k]
    # Rate on the interval starting at knot k: the first reading at or after its start.
    idx = np.searchsorted(ts, knots, side="right").clip(0, len(ts) - 1)
    rates = w[idx]
    steps = _rodrigues(rates[:-1] * np.diff(knots)[:, None])
    cum = np.empty((len(knots), 3, 3))
    cum[0] = np.eye(3)
    for k in range(len(steps)):
        cum[k + 1] = cum[k] @ steps[k]
    seg = (np.searchsorted(knots, times, side="right") - 1).clip(0, len(knots) - 1)
    rest = _rodrigues(rates[seg] * np.maximum(times - knots[seg], 0.0)[:, None])
    return np.einsum("nij,njk->nik", cum[seg], rest)


def deskew(
    scan: LidarScan,
    projection: Projection,
    imu_stamps: np.ndarray,
    gyro: np.ndarray,
    sensor_from_imu: np.ndarray | None = None,
    velocity: np.ndarray | None = None,
    col_step: int = 1,
) -> DeskewedScan:
    """Points of ``scan`` expressed in the sensor frame at its first column's time.

    ``gyro`` (K, 3) is in the IMU frame; ``sensor_from_imu`` (3x3) rotates it into the LiDAR
    frame. ``velocity`` (3,), in the sensor frame, adds the translation during the sweep.
    ``col_step`` > 1 de-skews every so many columns only (what the mapper uses).
    """
    check_scan(scan, projection)
    t0 = float(scan.column_stamps[0])
    g = np.asarray(gyro, float).reshape(-1, 3)
    if sensor_from_imu is not None:
        g = g @ np.asarray(sensor_from_imu, float).T
    stamps = scan.column_stamps[::col_step]
    mats = gyro_rotations(stamps, t0, np.asarray(imu_stamps, float).ravel(), g)  # column -> start
    ranges = np.ascontiguousarray(scan.ranges[:, ::col_step])
    dirs = np.ascontiguousarray(projection.directions[:, ::col_step])
    v = np.zeros(3) if velocity is None else np.asarray(velocity, np.float64)
    pts = np.empty(ranges.shape + (3,), np.float32)
    dt = np.asarray(stamps - t0, np.float64)
    kernels.rotate_columns(dirs, ranges, np.ascontiguousarray(mats), v, dt, pts)
    return DeskewedScan(t0, pts, ranges > 0, mats[-1])
