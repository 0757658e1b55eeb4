"""Thin nodes: the exploration node (detection, tracks, behaviours, state machine) and a mapper node.

ExplorationNode runs once per LiDAR sweep. It reads the latest sweep, the body pose from the T265
odometry (its own drifting frame: exploration is local and keeps working when the mapper fails), the
planner's status (``<robot>/planner/status``) and, for the way back, the mapper's topological graph;
it publishes d_des on ``<robot>/planner/d_des`` and sets the robot's mode for the mission state.
The mapper (:class:`minequad.mapping.node.MappingNode`) is read over the bus (:class:`MapperLink`);
when its poses stop coming, the exploration node falls back to its breadcrumb trail to come home.

Beyond the paper (each switchable in :class:`ExplorationConfig`): the frontiers the robot sees and does
not take are remembered on the keyframe graph (:mod:`minequad.exploration.frontiers`); when the local
choice runs out the robot walks the graph to the nearest one it can still come back from in time,
instead of returning; it returns when the way home would outlast its time limit; and it reads its
teammates' trails, frontiers and claims from the database (:class:`~minequad.exploration.team.TeamLink`)
to keep out of their ground, publishing its own (``exploration/frontiers``, ``exploration/trail``).
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np

from minequad import topics
from minequad.backend import Backend
from minequad.exploration import frontiers as fr
from minequad.exploration import tunnels as tu
from minequad.exploration.behaviour import Explorer
from minequad.exploration.config import ExplorationConfig
from minequad.exploration.ekf import BearingTracker, Track
from minequad.exploration.recovery import FallRecovery
from minequad.exploration.return_to_base import Breadcrumbs, GoToNode, nearest_vertex
from minequad.exploration.state_machine import State, StateMachine
from minequad.geometry import wrap_angle
from minequad.messages import FrontierSet, LidarScan, Mode, OdomPose, Pose, PoseGraph, Trail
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
        self.ids = np.zeros(0, np.int64)  # the graph's vertices and their positions, as arrays
        self.pos = np.zeros((0, 2))
        self._home: dict[int, float] | None = None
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
        fr.edge_lengths(g)
        self.graph = g
        self.ids = msg.node_ids.astype(np.int64)
        self.pos = np.asarray(msg.poses, float)[:, :2].reshape(-1, 2)
        self._home = None

    def home_lengths(self) -> dict[int, float]:
        """Graph distance from every keyframe to the start keyframe (0)."""
        if self._home is None:
            self._home = fr.graph_lengths(self.graph, 0)
        return self._home

    def healthy(self, now: float, timeout_s: float) -> bool:
        return self.pose_at is not None and now - self.pose_at <= timeout_s


@dataclass
class Goal:
    """The remembered frontier the robot is walking to, and how the walk goes."""

    frontier: int
    nav: GoToNode
    best_m: float  # the least distance left so far
    progress_at: float  # when it last shrank by 2 m
    arrived: float | None = None  # when it got to the keyframe nearest the frontier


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
        team: Any = None,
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
        self.recovery = FallRecovery(cfg.recovery)
        # global frontiers, the way home in time, the team (map frame)
        self.team = team if cfg.team_frontiers else None  # TeamLink
        self.memory = fr.FrontierMemory(cfg.frontiers)
        self.coverage = fr.Coverage()
        self.trail: list[np.ndarray] = []
        self.goal: Goal | None = None
        self.claim = -1
        self.walked_m = 0.0
        self.home_s: float | None = None  # the last estimate of the time to get home
        self._team_at = float("-inf")
        self._published = (-1, -1)  # (memory version, claim) last published
        self._goto_bad = 0
        backend.subscribe(robot, "odom", self._on_odom)
        backend.subscribe(robot, "lidar", lambda m: setattr(self, "scan", m))
        if bus is not None:
            bus.subscribe(topics.PLANNER_STATUS.of(robot), self._on_status)

    # ------------------------------------------------------------------ inputs
    def _on_odom(self, msg: OdomPose) -> None:
        self.on_body(msg.stamp, cloud.compose(msg.pose, self._t265_inv))

    def on_body(self, stamp: float, body: Pose) -> None:
        """The body's pose in the odometry frame (from the T265, or the mapper without one)."""
        self.body = body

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
        if self.goal is not None:
            self._goto_bad = 0 if st.status is PlanStatus.OK else self._goto_bad + 1
        else:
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
        if self._recover(now):
            return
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
            if len(self.history) > 1:
                self.walked_m += float(np.hypot(x - self.history[-2][1], y - self.history[-2][2]))
            self._remember(now, frontiers, xy, yaw)
            if self.goal is not None:
                self._goto(now, yaw)
            else:
                ids = {t.id for t in frontiers}
                dec = self.explorer.step(
                    now, frontiers, [t for t in self._new if t.id in ids], yaw, xy, self._approach(xy),
                    self._avoid(frontiers, yaw),
                )
                if dec.reason:
                    self.event(now, dec.reason)
                if dec.exhausted:
                    if not self._next_frontier(now, dec.reason):
                        sm.return_to_base(now, dec.reason)
                else:
                    self._direct(
                        dec.bearing
                        if dec.bearing is not None
                        else (self.d_des if self.d_des is not None else yaw)
                    )
            self._check_time(now, xy)
        if sm.state is not State.EXPLORE and (self.goal is not None or self.claim >= 0):
            self.goal, self.claim = None, -1
        self._publish(now)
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

    def _recover(self, now: float) -> bool:
        """After a fall: True while the robot is down or getting up (nothing else is commanded). Not
        while the operator holds it (STOP, ESTOP): standing it up is then the operator's call."""
        if self.sm.state in (State.STOP, State.ESTOP) and not self.recovery.active:
            return False
        step = self.recovery.step(now, self.backend.state(self.robot).fallen)
        if step.event:
            self.event(now, step.event)
        if step.stand:
            self.backend.set_mode(self.robot, Mode.STAND)
        if step.resume:
            self._mode_for = None  # the mission's mode again, at this cycle
        return step.hold

    def _apply_mode(self) -> None:
        if self._mode_for is not self.sm.state:
            self._mode_for = self.sm.state
            self.backend.set_mode(self.robot, MODES[self.sm.state])

    # ------------------------------------------------------------------ global frontiers
    def _map_frame(self, now: float, yaw: float) -> tuple[np.ndarray, float] | None:
        """(robot position in the map frame, odometry minus map heading), while the mapper is healthy."""
        if not self._mapper_ok(now):
            return None
        pose = self.mapper.pose
        return pose.position[:2].astype(float), float(wrap_angle(yaw + self.lidar_yaw - pose.yaw))

    def _remember(self, now: float, frontiers: list[Track], xy: np.ndarray, yaw: float) -> None:
        """Trail, teammates' news, the frontiers not taken, and which of them are covered by now."""
        p = self.cfg.frontiers
        mf = self._map_frame(now, yaw)
        if mf is None:
            return
        here, offset = mf
        if not self.trail or np.hypot(*(here - self.trail[-1])) >= p.trail_m:
            self.trail.append(here.copy())
            k = (len(self.trail) - 1) // p.trail_chunk
            pts = np.array(self.trail[k * p.trail_chunk:], float)
            self.coverage.set(self.robot, k, pts)
            if self.bus is not None:
                self.bus.publish(topics.EXPLORATION_TRAIL.of(self.robot), Trail(float(now), k, pts))
        if self.team is not None and now - self._team_at >= 1.0 / p.team_rate_hz:
            self._team_at = now
            self.team.poll(self.coverage)
        ex = self.explorer
        near_start = ex.origin is None or np.hypot(*(xy - ex.origin)) < self.cfg.behaviour.start_radius_m
        if self.goal is None and not near_start:
            seen = [(t.id, float(wrap_angle(t.bearing - offset)), t.depth, t.width) for t in frontiers
                    if t.id != ex.current and now - t.born >= p.persist_s and not ex.is_blocked(t, xy)]
            for f in self.memory.observe(now, here, seen, self.coverage):
                self.event(now, f"frontier {f.id} remembered at {np.degrees(f.bearing):+.0f} deg (map), "
                                f"{f.depth_m:.0f} m deep")
        self.memory.forget_tracks({t.id for t in frontiers})
        for f in self.memory.close_covered(self.coverage):
            if f.closed_by != self.robot:
                self.event(now, f"frontier {f.id} covered by {f.closed_by}")

    def _team_claims(self) -> list[tuple[str, np.ndarray]]:
        return self.team.claims() if self.team is not None else []

    def _avoid(self, frontiers: list[Track], yaw: float) -> frozenset[int]:
        """Tracks that lead into walked ground (own or a teammate's trail) or to a teammate's claim."""
        mf = self._map_frame(self.backend.clock.now(), yaw)
        if mf is None or not frontiers or not (self.cfg.global_frontiers or self.team is not None):
            return frozenset()  # the paper's behaviour: no memory of where anyone walked
        here, offset = mf
        p = self.cfg.frontiers
        b = wrap_angle(np.array([t.bearing for t in frontiers]) - offset)
        pts = here + p.lookahead_m * np.column_stack([np.cos(b), np.sin(b)])
        bad = self.coverage.near(pts, p.cover_m)
        for _, c in self._team_claims():
            bad |= np.hypot(*(pts - c).T) < p.merge_m
        return frozenset(t.id for t, x in zip(frontiers, bad, strict=True) if x)

    def _time_left(self, now: float) -> float | None:
        return self.sm.time_limit - self.sm.elapsed(now) if self.cfg.time_aware_return else None

    def speed(self, now: float) -> float:
        """Mean walking speed since the go (odometry), at least ``min_speed_mps``."""
        t = self.sm.elapsed(now)
        return max(self.walked_m / t if t > 30.0 else 0.0, self.cfg.frontiers.min_speed_mps)

    def _next_frontier(self, now: float, why: str) -> bool:
        """Walk to the best remembered frontier; False when there is none to go to (or no map)."""
        if not self.cfg.global_frontiers or not self._mapper_ok(now) or not len(self.mapper.ids):
            return False
        link, p = self.mapper, self.cfg.frontiers
        here = link.pose.position[:2]
        gp = fr.locate(link.ids, link.pos, here)
        claimed = [c for _, c in self._team_claims()]
        cands = [f for f in self.memory.open()
                 if not any(np.hypot(*(f.xy - c)) < p.merge_m for c in claimed)]
        passed: dict[int, str] = {}
        ch = fr.choose(cands, link.ids, link.pos, fr.graph_lengths(link.graph, gp.vertex),
                       link.home_lengths(), gp.off_m, self.speed(now), self._time_left(now), p, passed)
        if ch is None:
            left = self._time_left(now)
            detail = "; ".join(f"{i}: {w}" for i, w in sorted(passed.items()))
            self.event(now, f"{why}; no remembered frontier to go to ({len(self.memory.open())} open, "
                            f"{len(cands)} unclaimed{'' if left is None else f', {left:.0f} s left'}"
                            f"{': ' + detail if detail else ''})")
            return False
        try:
            # to the walked place nearest the opening; the tunnel is then followed on its track
            nav = GoToNode(link.graph, gp.vertex, ch.vertex, self.cfg.return_to_base.reach_m, p.goal_reach_m)
        except ValueError:
            self.memory.close(ch.frontier.id, fr.UNREACHABLE, "no path over the keyframe graph")
            return self._next_frontier(now, why)
        d = nav.remaining(here)
        self.goal = Goal(ch.frontier.id, nav, d, now)
        self.claim, self._goto_bad = ch.frontier.id, 0
        self.event(now, f"{why}; heading for frontier {ch.frontier.id}: {ch.distance_m:.0f} m over "
                        f"{len(nav.path)} vertices, {ch.home_m:.0f} m from home")
        return True

    def _goto(self, now: float, yaw: float) -> None:
        g, p = self.goal, self.cfg.frontiers
        f = self.memory.items[g.frontier]
        mf = self._map_frame(now, yaw)
        why = ""
        if mf is None:
            why = "mapper lost on the way"
        elif f.status != fr.OPEN:
            why = f"frontier {f.id} {f.status} by {f.closed_by or 'the robot'}"
        elif any(np.hypot(*(f.xy - c)) < p.merge_m and mate < self.robot for mate, c in self._team_claims()):
            why = f"frontier {f.id} claimed by a teammate"
        if why:
            self.goal, self.claim = None, -1
            if not self._next_frontier(now, why):
                self.sm.return_to_base(now, why)
            return
        here, offset = mf
        tunnels = np.array([t.bearing for t in self.tracker.tracks.values() if t.frontier])
        follow = np.radians(self.cfg.return_to_base.follow_tunnel_deg)
        s = g.nav.step(here, wrap_angle(tunnels - offset), follow)
        left = g.nav.remaining(here)
        if left < g.best_m - 2.0:
            g.best_m, g.progress_at = left, now
        if s.arrived or g.arrived is not None:
            to = f.xy - here
            self._at_frontier(now, g, f, float(wrap_angle(np.arctan2(to[1], to[0]) + offset)))
            return
        bad = ""
        if self._goto_bad >= p.refused_cycles:
            bad, status = f"planner refused the way to frontier {f.id}", fr.UNTRAVERSABLE
        elif now - g.progress_at > p.progress_s:
            bad, status = f"no progress toward frontier {f.id} in {p.progress_s:.0f} s", fr.UNREACHABLE
        if bad:
            self.memory.close(f.id, status, bad)
            self.goal, self.claim = None, -1
            if not self._next_frontier(now, bad):
                self.sm.return_to_base(now, bad)
            return
        self._direct(s.bearing + offset)

    def _at_frontier(self, now: float, g: Goal, f: fr.Frontier, want: float) -> None:
        """At the walked place nearest the frontier, walking on toward it: explore on down the tunnel that
        way once the LiDAR shows one (a track, or this sweep's far component: a track takes a few sweeps to
        confirm), else give the frontier up after ``arrive_wait_s``."""
        p = self.cfg.frontiers
        if g.arrived is None:
            g.arrived = now
        gate = np.radians(p.merge_deg)
        seen = [t.bearing for t in self.tracker.tracks.values()] + list(self.raw_now)
        if any(abs(float(wrap_angle(b - want))) < gate for b in seen):
            self.goal, self.claim = None, -1
            self.memory.close(f.id, fr.COVERED, self.robot)
            self.explorer.resume(want)
            self._direct(want)
            self.event(now, f"at frontier {f.id}: exploring on from there")
        elif now - g.arrived > p.arrive_wait_s:
            self.goal, self.claim = None, -1
            self.memory.close(f.id, fr.UNTRAVERSABLE, "no tunnel there when the robot came back")
            saw = ", ".join(f"{np.degrees(wrap_angle(b - want)):+.0f}" for b in seen)
            why = f"at frontier {f.id}: no tunnel that way (tunnels seen at [{saw}] deg from it)"
            if not self._next_frontier(now, why):
                self.sm.return_to_base(now, why)
        else:
            self._direct(want)

    def _check_time(self, now: float, xy: np.ndarray) -> None:
        """Return once the way home (graph distance at the measured speed, with the margin) would
        outlast what is left of the time limit. Without a mapper (none, or failed) the distance is
        that of retracing the breadcrumbs (odometry ``xy``), as the fallback return would."""
        if not self.cfg.time_aware_return or self.sm.state is not State.EXPLORE:
            return
        if self._mapper_ok(now):
            link = self.mapper
            gp = fr.locate(link.ids, link.pos, link.pose.position[:2])
            home = link.home_lengths() if gp is not None else {}
            if gp is None or gp.vertex not in home:
                return
            d = gp.off_m + home[gp.vertex]
        else:
            d = self.crumbs.length_home(xy)
            if d is None:
                return
        self.home_s = fr.time_home(d, self.speed(now), self.cfg.frontiers)
        left = self.sm.time_limit - self.sm.elapsed(now)
        if self.home_s >= left:
            self.goal, self.claim = None, -1
            self.sm.return_to_base(
                now, f"time to get home {self.home_s:.0f} s ({d:.0f} m at {self.speed(now):.2f} m/s) "
                     f">= {left:.0f} s left of the limit")

    def _publish(self, now: float) -> None:
        key = (self.memory.version, self.claim)
        if self.bus is None or key == self._published:
            return
        self._published = key
        fs = list(self.memory.items.values())
        msg = FrontierSet(float(now), np.array([f.id for f in fs], np.int64),
                          np.array([f.xy for f in fs], float).reshape(-1, 2),
                          np.array([f.bearing for f in fs], float), tuple(f.status for f in fs), self.claim)
        self.bus.publish(topics.EXPLORATION_FRONTIERS.of(self.robot), msg)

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
        if self.recovery.active:
            s += " [fallen: getting up]"
        if self.sm.state is State.MOVEBASE and self.nav_frame == "odom":
            s += " (fallback: breadcrumbs)"
        if self.sm.state is State.EXPLORE and self.goal is not None:
            s += f" (to frontier {self.goal.frontier})"
        if self.sm.state is State.EXPLORE and self.home_s is not None:
            s += f" [{self.home_s:.0f} s to get home]"
        if (
            self.mapper is not None
            and self.mapper.pose_at is not None
            and not self.mapper.healthy(self.backend.clock.now(), self.cfg.return_to_base.mapper_timeout_s)
        ):
            s += " [mapper failed]"
        return s
