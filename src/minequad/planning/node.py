"""Thin nodes around the Sec. V pipeline: sensors in, twist and planner status out.

PlannerNode (``rate_hz``) takes the latest LiDAR scan and ToF images, the body pose from the
T265 odometry (its own drifting frame: the planner needs only the motion between frames, never
the global mapper) and the desired direction d_des, runs one cycle and keeps tau. ControllerNode
(``control_hz``) commands the P-controller's twist toward tau(t). Statuses go on the bus under
``<robot>/planner/status``; d_des comes from ``<robot>/planner/d_des`` (a 2-vector, odometry frame)
or ``set_direction``.
"""

from __future__ import annotations

import bisect
import logging
from collections import deque
from dataclasses import dataclass

import numpy as np

from minequad import topics
from minequad.backend import Backend
from minequad.messages import LidarScan, OdomPose, Pose, TofDepth, Twist
from minequad.planning import cloud
from minequad.planning.config import PlannerConfig
from minequad.planning.control import track
from minequad.planning.costmap import se2
from minequad.planning.pipeline import Cycle, Pipeline
from minequad.planning.planner import PlanStatus
from minequad.runtime import Bus, Executor, Node

log = logging.getLogger(__name__)

SENSORS = ("lidar", "tof_left", "tof_right")
MAX_AGE_S = 1.0  # sensor frames older than this are left out of the cloud (a sensor that stopped)


@dataclass(frozen=True)
class PlannerStatus:
    """What the exploration layer reads: ``status`` not OK means mark that direction untraversable."""

    stamp: float
    status: PlanStatus
    cost: float
    direction_cost: float
    d_des: tuple[float, float]  # odometry frame
    waypoints: np.ndarray  # (M, 3) x, y, yaw in the odometry frame


class PoseHistory:
    """Recent body poses in odometry, looked up by stamp (nearest)."""

    def __init__(self, horizon_s: float = 2.0) -> None:
        self.horizon = horizon_s
        self.t: deque[float] = deque()
        self.p: deque[Pose] = deque()

    def add(self, t: float, pose: Pose) -> None:
        self.t.append(t)
        self.p.append(pose)
        while self.t and self.t[0] < t - self.horizon:
            self.t.popleft()
            self.p.popleft()

    def latest(self) -> Pose | None:
        return self.p[-1] if self.p else None

    def at(self, t: float) -> Pose | None:
        if not self.t:
            return None
        ts = list(self.t)
        i = bisect.bisect_left(ts, t)
        if i >= len(ts):
            return self.p[-1]
        if i > 0 and t - ts[i - 1] < ts[i] - t:
            i -= 1
        return self.p[i]


class PlannerNode(Node):
    name = "planner"
    streams = ("lidar", "tof_left", "tof_right", "odom")
    start_offset_s = 0.105

    def __init__(self, backend: Backend, robot: str, extrinsics: dict[str, Pose] | None = None,
                 cfg: PlannerConfig | None = None, bus: Bus | None = None, d_des: np.ndarray | None = None
                 ) -> None:
        """``extrinsics``: body-from-sensor poses; None asks the backend (``backend.extrinsics(robot)``)."""
        self.cfg = cfg or PlannerConfig()
        self.rate_hz = self.cfg.rate_hz
        self.backend, self.robot, self.bus = backend, robot, bus
        if extrinsics is None:
            extrinsics = backend.extrinsics(robot)
        missing = [s for s in (*SENSORS, "t265") if s not in extrinsics]
        if missing:
            raise ValueError(f"planner: extrinsics missing for {', '.join(missing)}")
        self.ext = extrinsics
        self._t265_inv = cloud.inverse(extrinsics["t265"])
        self.pipeline = Pipeline(self.cfg)
        self.poses = PoseHistory()
        self.latest: dict[str, LidarScan | TofDepth] = {}
        self.d_des = None if d_des is None else np.asarray(d_des, float)[:2]
        self.cycle: Cycle | None = None
        self.plan_time = 0.0
        self.plan_pose = (0.0, 0.0, 0.0)
        for s in SENSORS:
            backend.subscribe(robot, s, lambda m, s=s: self.latest.__setitem__(s, m))
        backend.subscribe(robot, "odom", self._on_odom)
        if bus is not None:
            bus.subscribe(topics.PLANNER_D_DES.of(robot), self.set_direction)

    def set_direction(self, d_des: np.ndarray) -> None:
        self.d_des = np.asarray(d_des, dtype=float)[:2]

    def _on_odom(self, msg: OdomPose) -> None:
        self.on_body(msg.stamp, cloud.compose(msg.pose, self._t265_inv))

    def on_body(self, stamp: float, body: Pose) -> None:
        """The body's pose in the odometry frame at ``stamp`` (from the T265, or the mapper without one)."""
        self.poses.add(stamp, body)

    def tick(self, now: float) -> None:
        body = self.poses.latest()
        if body is None or "lidar" not in self.latest or self.d_des is None:
            return
        sensors, at = [], []
        for s, msg in self.latest.items():
            if now - msg.stamp > MAX_AGE_S:
                continue
            if isinstance(msg, LidarScan):
                pts = cloud.lidar_points(msg, self.cfg.max_range)
            else:
                pts = cloud.tof_points(msg, self.cfg.max_range, self.cfg.tof_stride)
            sensors.append((pts, self.ext[s]))
            at.append(self.poses.at(msg.stamp) or body)
        cyc = self.pipeline.cycle(body, sensors, self.d_des, at)
        if self.cycle is None or cyc.plan.status is not self.cycle.plan.status:
            log.info("%s: planner %s towards %s", self.robot, cyc.plan.status.value, self.d_des)
        self.cycle, self.plan_time, self.plan_pose = cyc, now, cyc.pose
        if self.bus is not None:
            T = se2(*cyc.pose)
            wp = cyc.waypoints
            xy = (T[:2, :2] @ wp[:, :2].T).T + T[:2, 2] if len(wp) else np.empty((0, 2))
            self.bus.publish(topics.PLANNER_STATUS.of(self.robot), PlannerStatus(
                now, cyc.plan.status, cyc.plan.cost, cyc.plan.direction_cost, tuple(self.d_des),
                np.column_stack([xy, wp[:, 2] + cyc.pose[2]]) if len(wp) else np.empty((0, 3))))

    def body_in_plan_frame(self) -> np.ndarray | None:
        """The current body (x, y, yaw) in the frame of the last plan, from odometry."""
        body = self.poses.latest()
        if body is None:
            return None
        rel = np.linalg.inv(se2(*self.plan_pose)) @ se2(body.position[0], body.position[1], body.yaw)
        return np.array([rel[0, 2], rel[1, 2], np.arctan2(rel[1, 0], rel[0, 0])])


class ControllerNode(Node):
    """P-controller toward tau(t) of the planner's latest trajectory; stops when there is none."""

    name = "controller"
    start_offset_s = 0.11

    def __init__(self, planner: PlannerNode) -> None:
        self.planner = planner
        self.rate_hz = planner.cfg.control_hz
        self.last = Twist()

    def tick(self, now: float) -> None:
        p = self.planner
        cyc = p.cycle
        x = p.body_in_plan_frame()
        if cyc is None or x is None or cyc.trajectory is None or cyc.plan.status is not PlanStatus.OK:
            tw = Twist()
        else:
            tw = track(cyc.trajectory, now - p.plan_time, x, p.cfg)
        self.last = tw
        p.backend.send_twist(p.robot, tw)


PLANNER_STREAMS = (*SENSORS, "odom")
"""Sensor streams the planner needs from a backend."""


def add_planner(executor: Executor, backend: Backend, robot: str, bus: Bus | None,
                d_des: np.ndarray | None, cfg: PlannerConfig | None = None) -> PlannerNode:
    """The Sec. V stack alone for one robot, toward a fixed ``d_des`` (``minequad walk --planner``,
    ``minequad map --planner``): a PlannerNode and its ControllerNode; a mission's robots get theirs
    from :func:`minequad.stack.robot.build_robot`. The planner starts just after the first LiDAR and
    ToF frames, the controller right after it."""
    node = PlannerNode(backend, robot, None, cfg, bus, d_des=d_des)
    t0 = backend.clock.now()
    executor.add(node, start=t0 + 0.05)
    executor.add(ControllerNode(node), start=t0 + 0.06)
    return node
