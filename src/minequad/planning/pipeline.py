"""One planning cycle of Sec. V: fused cloud -> height map -> costmap -> C-space -> plan -> prune -> tau.

The algorithms are the plain functions of the sibling modules; this class only holds what lives
between cycles (the propagated costmap G) and times each stage.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from minequad.messages import Pose
from minequad.planning import cloud
from minequad.planning.config import PlannerConfig
from minequad.planning.control import Trajectory, time_parametrise
from minequad.planning.costmap import Costmap
from minequad.planning.cspace import cost_volume, fill_blind
from minequad.planning.heightmap import height_map_fused
from minequad.planning.planner import Plan, plan
from minequad.planning.prune import prune


@dataclass
class Cycle:
    """Everything one cycle produced, in the robot frame at ``pose`` (odometry x, y, yaw)."""

    pose: tuple[float, float, float]
    d_des: np.ndarray  # unit direction in the robot frame
    h: np.ndarray
    G: np.ndarray
    C: np.ndarray
    plan: Plan
    waypoints: np.ndarray  # pruned, (M, 3) x, y, theta
    trajectory: Trajectory | None
    ms: dict[str, float] = field(default_factory=dict)  # wall time per stage
    cpu_ms: dict[str, float] = field(default_factory=dict)  # this thread's CPU time per stage


def robot_direction(d_des_odom: np.ndarray, yaw: float) -> np.ndarray:
    d = np.asarray(d_des_odom, dtype=float)[:2]
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    n = float(np.hypot(*r))
    if not n > 0:
        raise ValueError("d_des must be a non-zero direction")
    return r / n


class Pipeline:
    def __init__(self, cfg: PlannerConfig | None = None) -> None:
        self.cfg = cfg or PlannerConfig()
        self.costmap = Costmap(self.cfg)

    def cycle(self, body_in_odom: Pose, sensors: list[tuple[np.ndarray, Pose]], d_des_odom: np.ndarray,
              body_at_stamp: list[Pose] | None = None) -> Cycle:
        """``sensors``: (points in the sensor frame, sensor-in-body pose) of the latest LiDAR/ToF
        frames; ``body_at_stamp`` the body pose at each one's stamp (default: ``body_in_odom``)."""
        cfg = self.cfg
        marks = [(time.perf_counter(), time.thread_time())]

        def mark() -> None:
            marks.append((time.perf_counter(), time.thread_time()))

        h = height_map_fused(cloud.fused_parts(body_in_odom, sensors, body_at_stamp), cfg)
        mark()
        pose = (float(body_in_odom.position[0]), float(body_in_odom.position[1]), body_in_odom.yaw)
        G = self.costmap.update(h, pose)
        mark()
        C = cost_volume(fill_blind(G, cfg), cfg)
        mark()
        d = robot_direction(d_des_odom, pose[2])
        p = plan(C, d, cfg)
        mark()
        if len(p.path):
            wp = prune(p.path, C, cfg)
            traj = time_parametrise(wp, cfg)
        else:
            wp, traj = p.path, None
        mark()
        names = ("heightmap", "costmap", "cspace", "plan", "prune")
        ms = {k: 1e3 * (b[0] - a[0]) for k, a, b in zip(names, marks[:-1], marks[1:], strict=True)}
        cpu = {k: 1e3 * (b[1] - a[1]) for k, a, b in zip(names, marks[:-1], marks[1:], strict=True)}
        ms["total"] = 1e3 * (marks[-1][0] - marks[0][0])
        cpu["total"] = 1e3 * (marks[-1][1] - marks[0][1])
        return Cycle(pose, d, h, G, C, p, wp, traj, ms, cpu)
