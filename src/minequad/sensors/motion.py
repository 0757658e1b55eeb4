"""Sensor motion over time: a short history of a site's poses, interpolated and differentiated.

The LiDAR casts each column from the sensor pose at that column's time (the
motion distortion a real spinning sensor has); the IMU and the T265 take
velocities and accelerations from the same samples by finite differences,
which works for both robot fidelities (a kinematic robot has no accelerations
in MuJoCo's sense).
"""

from __future__ import annotations

from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from minequad.geometry import quat_to_matrix

GRAVITY = np.array([0.0, 0.0, -9.81])


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float)
    return q[..., [1, 2, 3, 0]]


class PoseHistory:
    """Time-stamped poses of one site (position, quaternion wxyz), oldest first."""

    def __init__(self, max_samples: int = 400) -> None:
        self._t: deque[float] = deque(maxlen=max_samples)
        self._p: deque[np.ndarray] = deque(maxlen=max_samples)
        self._q: deque[np.ndarray] = deque(maxlen=max_samples)

    def __len__(self) -> int:
        return len(self._t)

    def add(self, t: float, position: np.ndarray, quaternion_wxyz: np.ndarray) -> None:
        if self._t and t <= self._t[-1]:
            if t == self._t[-1]:  # same instant sampled twice: keep the latest
                self._p[-1], self._q[-1] = np.array(position, float), np.array(quaternion_wxyz, float)
                return
            raise ValueError(f"PoseHistory: time went backwards ({t} after {self._t[-1]})")
        self._t.append(float(t))
        self._p.append(np.array(position, float))
        self._q.append(np.array(quaternion_wxyz, float))

    @property
    def times(self) -> np.ndarray:
        return np.array(self._t)

    def last(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The newest ``n`` samples: times (n,), positions (n,3), quaternions wxyz (n,4)."""
        t = np.array(list(self._t)[-n:])
        p = np.array(list(self._p)[-n:])
        q = np.array(list(self._q)[-n:])
        return t, p, q

    def interpolate(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N,3) and rotation matrices (N,3,3) at ``times`` (linear / slerp, clamped)."""
        times = np.asarray(times, float)
        if not self._t:
            raise ValueError("PoseHistory: no samples")
        t = np.array(self._t)
        p = np.array(self._p)
        if len(t) == 1:
            r = Rotation.from_quat(wxyz_to_xyzw(self._q[0]))
            return np.repeat(p[:1], len(times), 0), np.repeat(r.as_matrix()[None], len(times), 0)
        tc = np.clip(times, t[0], t[-1])
        pos = np.stack([np.interp(tc, t, p[:, k]) for k in range(3)], axis=1)
        rots = Rotation.from_quat(wxyz_to_xyzw(np.array(self._q)))
        return pos, Slerp(t, rots)(tc).as_matrix()


def log_so3(r: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (angle below pi)."""
    c = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(c)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = np.sin(angle)
    return v * (0.5 if angle < 1e-6 else angle / (2.0 * s))


def body_rates(q_prev_wxyz: np.ndarray, q_wxyz: np.ndarray, dt: float) -> np.ndarray:
    """Angular velocity (3,) in the body frame that turns ``q_prev`` into ``q`` over ``dt``."""
    return log_so3(quat_to_matrix(q_prev_wxyz).T @ quat_to_matrix(q_wxyz)) / dt


def specific_force(times: np.ndarray, positions: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """Accelerometer reading (3,) in the body frame at the newest of three samples: R^T (a - g),
    a from the (possibly unevenly spaced) second difference of positions."""
    t0, t1, t2 = np.asarray(times, float)
    p0, p1, p2 = np.asarray(positions, float)
    acc = 2.0 * ((p2 - p1) / (t2 - t1) - (p1 - p0) / (t1 - t0)) / (t2 - t0)
    return quat_to_matrix(q_wxyz).T @ (acc - GRAVITY)
