"""Time parametrisation and the proportional controller (Sec. V-C).

The pruned waypoints become tau(t), piecewise linear, each segment taking as long as the slower of
its translation at v_lin and its rotation at v_ang. The controller commands a body twist
proportional to tau(t) - x(t) (position error rotated into the body frame, heading error
wrapped), clamped to the robot's command limits. tau is read ``lookahead`` seconds ahead: the plan
is renewed from the robot's pose every cycle, so with tau(now) the error would start at zero each
cycle and the robot would barely move; with lookahead = 1/K_xy the P-loop settles at v_lin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from minequad.geometry import wrap_angle
from minequad.messages import Twist
from minequad.planning.config import PlannerConfig


@dataclass(frozen=True)
class Trajectory:
    """tau(t): ``times`` (M,) from 0, ``poses`` (M, 3) (x, y, theta) in the frame of the plan."""

    times: np.ndarray
    poses: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def at(self, t: float) -> np.ndarray:
        t = float(np.clip(t, 0.0, self.duration))
        m = int(np.searchsorted(self.times, t, side="right")) - 1
        if m >= len(self.times) - 1:
            return self.poses[-1].copy()
        s = (t - self.times[m]) / max(self.times[m + 1] - self.times[m], 1e-12)
        a, b = self.poses[m], self.poses[m + 1]
        return np.array([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]),
                         float(wrap_angle(a[2] + s * wrap_angle(b[2] - a[2])))])


def time_parametrise(waypoints: np.ndarray, cfg: PlannerConfig) -> Trajectory:
    w = np.asarray(waypoints, dtype=float).reshape(-1, 3)
    if len(w) == 0:
        raise ValueError("time_parametrise: no waypoints")
    d = np.diff(w, axis=0)
    dt = np.maximum(np.hypot(d[:, 0], d[:, 1]) / cfg.v_lin, np.abs(wrap_angle(d[:, 2])) / cfg.v_ang)
    return Trajectory(np.concatenate([[0.0], np.cumsum(dt)]), w.copy())


def p_control(ref: np.ndarray, x: np.ndarray, cfg: PlannerConfig) -> Twist:
    """Twist proportional to ref - x (both (x, y, theta) in one frame), in the body frame of x."""
    ex, ey = ref[0] - x[0], ref[1] - x[1]
    c, s = np.cos(x[2]), np.sin(x[2])
    bx, by = c * ex + s * ey, -s * ex + c * ey
    eth = float(wrap_angle(ref[2] - x[2]))
    return Twist(vx=float(np.clip(cfg.K_xy * bx, cfg.vx_min, cfg.vx_max)),
                 vy=float(np.clip(cfg.K_xy * by, -cfg.vy_max, cfg.vy_max)),
                 wz=float(np.clip(cfg.K_theta * eth, -cfg.wz_max, cfg.wz_max)))


def track(traj: Trajectory, t_since_plan: float, x: np.ndarray, cfg: PlannerConfig) -> Twist:
    """The command at ``t_since_plan`` seconds after the plan, robot at ``x`` in the plan's frame."""
    return p_control(traj.at(t_since_plan + cfg.lookahead), x, cfg)
