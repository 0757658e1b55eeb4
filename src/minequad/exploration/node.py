"""Thin nodes: the exploration node (detection, tracks, behaviours, state machine) and a mapper node.

ExplorationNode runs once per LiDAR sweep. It reads the latest sweep, the body pose from the T265
odometry (its own drifting frame: exploration is local and keeps working when the mapper fails), the
planner's status (``<robot>/planner/status``) and, for the way back, the mapper's topological graph;
it publishes d_des on ``<robot>/planner/d_des`` and sets the robot's mode for the mission state.
The mapper (:class:`minequad.mapping.node.MappingNode`) is read over the bus (:class:`MapperLink`);
when its poses stop coming, the exploration node falls back to its breadcrumb trail to come home.
"""

from __future__ import annotations

import logging
from collections import deque
from typing import Any

import networkx as nx
import numpy as np

from minequad import topics
from minequad.backend import Backend
from minequad.exploration import tunnels as tu
from minequad.exploration.behaviour import Explorer
from minequad.exploration.config import ExplorationConfig
from minequad.exploration.ekf import BearingTracker
from minequad.exploration.return_to_base import Breadcrumbs, GoToNode, nearest_vertex
from minequad.exploration.state_machine import State, StateMachine
from minequad.geometry import wrap_angle
from minequad.messages import LidarScan, Mode, OdomPose, Pose, PoseGraph
from minequad.planning import cloud
from minequad.planning.planner import PlanStatus
from minequad.runtime import Bus, Node

log = logging.getLogger(__name__)

MODES = {
    State.START: Mode.STAND,
    State.EXPLORE: Mode.WALK,
    State.MOVEBASE: Mode.WALK,
    State.ATBASE: Mode.STAND,
    State.STOP: Mode.STAND,
    State.ESTOP: Mode.ESTOP,
}


class MapperLink:
    """What exploration reads from the mapping node over the bus: its pose (world from LiDAR, every
    sweep) and its optimised pose graph (after every new keyframe), as the topological graph. The
    mapper is healthy while poses keep coming."""

    def __init__(self, bus: Bus, robot: str, clock: Any) -> None:
        self.clock = clock
        self.pose: Pose | None = None
        self.pose_at: float | None = None
        self.graph = nx.Graph()
        self.poses = 0
        bus.subscribe(topics.MAP_POSE.of(robot), self._on_pose)
        bus.subscribe(topics.MAP_POSE_GRAPH.of(robot), self._on_graph)

    def _on_pose(self, pose: Pose) -> None:
        self.pose, self.pose_at = pose, self.clock.now()
        self.poses += 1

    def _on_graph(self, msg: PoseGraph) -> None:
        g = nx.Graph()
        for i, p in zip(msg.node_ids.tolist(), msg.poses, strict=True):
            g.add_node(i, position=p[:3].copy())
        for (i, j), kind in zip(msg.edges.tolist(), msg.kinds, strict=True):
            if i in g and j in g:
                g.add_edge(i, j, kind=kind)
        self.graph = g

    def healthy(self, now: float, timeout_s: float) -> bool:
        return self.pose_at is not None and now - self.pose_at <= timeout_s


class ExplorationNode(Node):
    name = "exploration"
    streams = ("lidar", "odom")
    start_offset_s = 0.102

    def __init__(
        self,
        backend: Backend,
        robot: str,
        extrinsics: dict[str, Pose],
        sm: StateMachine,
        cfg: ExplorationConfig | None = None,
        bus: Bus | None = None,
        mapper: MapperLink | None = None,
    ) -> None:
        self.cfg = cfg = cfg or ExplorationConfig()
        self.rate_hz = cfg.rate_hz
        self.backend, self.robot, self.bus, self.mapper, self.sm = backend, robot, bus, mapper, sm
        self._t265_inv = cloud.inverse(extrinsics["t265"])
        self.lidar_yaw = extrinsics["lidar"].yaw
        self.tracker = BearingTracker(cfg.tracking)
        self.explorer = Explorer(list(sm.turns), cfg.behaviour)
        self._started = False
        self.crumbs = Breadcrumbs(cfg.return_to_base.breadcrumb_m)
        self.history: deque[tuple[float, float, float]] = deque()  # (t, x, y) odometry
        self.body: Pose | None = None
        self.scan: LidarScan | None = None
        self._scan_done: float | None = None
        self._new: list = []
        self.panorama: np.ndarray | None = None
        self.candidates: list[tu.Candidate] = []
        self.d_des: float | None = None
        self._direction_since = 0.0
        self._last_xy: np.ndarray | None = None  # where the tracks were last predicted to
        self.nav: GoToNode | None = None
        self.nav_frame = ""  # "map" (mapper's keyframe graph) or "odom" (breadcrumbs)
        self.events: list[tuple[float, str]] = []
        self.raw_now: list[float] = []  # this sweep's candidates (odometry frame), before tracking
        self.frontiers_now: list[float] = []  # bearings (odometry frame) of the frontiers, after suppression
        self._mode_for: State | None = None
        backend.subscribe(robot, "odom", self._on_odom)
        backend.subscribe(robot, "lidar", lambda m: setattr(self, "scan", m))
        if bus is not None:
            bus.subscribe(topics.PLANNER_STATUS.of(robot), self._on_status)

    # ------------------------------------------------------------------ inputs
    def _on_odom(self, msg: OdomPose) -> None:
        self.body = cloud.compose(msg.pose, self._t265_inv)

    def _on_status(self, st: Any) -> None:
        if self.sm.state is not State.EXPLORE or self.d_des is None:
            return
        want = np.array([np.cos(self.d_des), np.sin(self.d_des)])
        if float(np.dot(want, np.asarray(st.d_des, float))) <= np.cos(np.radians(5.0)):
            return
        # A fresh direction (or a robot just set walking) gets a moment before failures count: the
        # planner's costmap fills in over its first cycles.
        if st.stamp - self._direction_since < self.cfg.behaviour.settle_s:
            return
        self.explorer.planner_status(st.status is PlanStatus.OK)

    def event(self, now: float, what: str) -> None:
        self.events.append((now, what))
        log.info("%s t=%.1f: %s", self.robot, now, what)

    # ------------------------------------------------------------------ one cycle
    def tick(self, now: float) -> None:
        sm = self.sm
        sm.tick(now)
        if not self._started and sm.state is not State.START:
            # the turn specification as the operator left it at go (it can change only in START)
            self._started = True
            self.explorer.set_turns(sm.turns)
        self._apply_mode()
        if self.body is None:
            return
        x, y, yaw = float(self.body.position[0]), float(self.body.position[1]), self.body.yaw
        xy = np.array([x, y])
        self.history.append((now, x, y))
        while self.history and self.history[0][0] < now - self.cfg.backtrack.horizon_s:
            self.history.popleft()
        if sm.state is State.EXPLORE:
            self.crumbs.add(xy)
        back = self._backtrack(xy) if sm.state is State.EXPLORE else np.zeros(0)
        if self.scan is not None and self.scan.stamp != self._scan_done:
            self._detect(now, yaw, back)
        frontiers = [
            t
            for t in self.tracker.frontiers()
            if tu.suppress_backtrack(np.array([t.bearing]), back, np.radians(self.cfg.backtrack.gate_deg))[0]
        ]
        if sm.state is State.EXPLORE:
            ids = {t.id for t in frontiers}
            dec = self.explorer.step(
                now, frontiers, [t for t in self._new if t.id in ids], yaw, xy, self._approach(xy)
            )
            if dec.reason:
                self.event(now, dec.reason)
            if dec.return_to_base:
                sm.return_to_base(now, dec.reason)
            else:
                self._direct(
                    dec.bearing
                    if dec.bearing is not None
                    else (self.d_des if self.d_des is not None else yaw)
                )
        self._new = []
        if sm.state is State.MOVEBASE:
            self._return(now, xy, yaw)
        self._apply_mode()
        self.frontiers_now = [t.bearing for t in frontiers]

    def _approach(self, xy: np.ndarray, back_m: float = 4.0) -> float | None:
        """Direction the robot came in by: from its position ``back_m`` ago to here."""
        for _, x, y in reversed(self.history):
            if np.hypot(xy[0] - x, xy[1] - y) >= back_m:
                return float(np.arctan2(xy[1] - y, xy[0] - x))
        return None

    def _backtrack(self, xy: np.ndarray) -> np.ndarray:
        b = self.cfg.backtrack
        if not self.history:
            return np.zeros(0)
        h = np.array([(p[1], p[2]) for p in self.history])
        return tu.backtrack_bearings(h, xy, b.min_dist_m, b.max_dist_m)

    def _detect(self, now: float, yaw: float, back: np.ndarray) -> None:
        d = self.cfg.detection
        scan = self.scan
        self._scan_done = scan.stamp
        lo, hi = np.radians(d.elevation_deg)
        self.panorama, cands = tu.detect_scan(
            scan, d.threshold_m, d.min_area_px, np.radians(d.min_width_deg), (lo, hi)
        )
        self.candidates = cands
        b = wrap_angle(np.array([c.azimuth for c in cands]) + yaw + self.lidar_yaw)
        self.raw_now = [float(v) for v in b]
        keep = tu.suppress_backtrack(b, back, np.radians(self.cfg.backtrack.gate_deg))
        here = self.body.position[:2].copy()
        motion = None if self._last_xy is None else here - self._last_xy
        self._last_xy = here
        up = self.tracker.update(
            now,
            b[keep],
            np.array([c.width for c in cands])[keep],
            np.array([c.depth for c in cands])[keep],
            motion,
        )
        self._new.extend(up.new_frontiers)

    def _direct(self, bearing: float) -> None:
        b = float(wrap_angle(bearing))
        if self.d_des is None or abs(wrap_angle(b - self.d_des)) > np.radians(20.0):
            self._direction_since = self.backend.clock.now()
        self.d_des = b
        if self.bus is not None:
            self.bus.publish(
                topics.PLANNER_D_DES.of(self.robot), np.array([np.cos(self.d_des), np.sin(self.d_des)])
            )

    def _apply_mode(self) -> None:
        if self._mode_for is not self.sm.state:
            self._mode_for = self.sm.state
            self.backend.set_mode(self.robot, MODES[self.sm.state])

    # ------------------------------------------------------------------ return to base
    def _mapper_ok(self, now: float) -> bool:
        return self.mapper is not None and self.mapper.healthy(now, self.cfg.return_to_base.mapper_timeout_s)

    def _start_nav(self, now: float, xy: np.ndarray) -> None:
        rc = self.cfg.return_to_base
        if self._mapper_ok(now) and self.mapper.graph.number_of_nodes():
            g = self.mapper.graph
            src = nearest_vertex(g, self.mapper.pose.position[:2])
            try:
                self.nav = GoToNode(g, src, 0, rc.reach_m, rc.base_radius_m)
                self.nav_frame = "map"
                self.event(
                    now,
                    f"return to base: BFS over {g.number_of_nodes()} keyframes, "
                    f"{len(self.nav.path)} vertices to the start keyframe",
                )
                return
            except ValueError as e:
                self.event(now, f"return to base: keyframe graph unusable ({e}); breadcrumbs")
        g = self.crumbs.graph()
        src = nearest_vertex(g, xy)
        if src is None:
            g.add_node(0, position=xy.copy())
            src = 0
        self.nav = GoToNode(g, src, 0, rc.reach_m, rc.base_radius_m)
        self.nav_frame = "odom"
        if self.mapper is None:
            why = "no mapper"
        elif self._mapper_ok(now):
            why = "no keyframe graph yet"
        else:
            why = "mapper failed"
        self.event(now, f"return to base: fallback ({why}): retracing {len(self.nav.path)} breadcrumbs")

    def _return(self, now: float, xy: np.ndarray, yaw: float) -> None:
        rc = self.cfg.return_to_base
        if self.nav is None or (self.nav_frame == "map" and not self._mapper_ok(now)):
            if self.nav is not None:
                self.event(now, "mapper lost during the return")
            self._start_nav(now, xy)
        tunnels = np.array([t.bearing for t in self.tracker.tracks.values() if t.frontier])
        if self.nav_frame == "map":
            pose = self.mapper.pose
            offset = float(wrap_angle(yaw + self.lidar_yaw - pose.yaw))  # odometry minus map heading
            here = pose.position[:2]
        else:
            offset, here = 0.0, xy
        s = self.nav.step(here, wrap_angle(tunnels - offset), np.radians(rc.follow_tunnel_deg))
        self._direct(s.bearing + offset)
        if s.arrived:
            dist = float(np.hypot(*(self.nav.pos[-1] - here)))
            self.sm.arrived(now, dist)

    @property
    def state_label(self) -> str:
        s = self.sm.state.value
        if self.sm.state is State.MOVEBASE and self.nav_frame == "odom":
            s += " (fallback: breadcrumbs)"
        if (
            self.mapper is not None
            and self.mapper.pose_at is not None
            and not self.mapper.healthy(self.backend.clock.now(), self.cfg.return_to_base.mapper_timeout_s)
        ):
            s += " [mapper failed]"
        return s
