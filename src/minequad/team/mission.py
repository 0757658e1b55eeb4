"""A team mission: N robots and a basestation in one process, on simulated time (paper Sec. III).

One SimBackend holds every robot in the mine and one Executor runs every node of every robot at its
own rate. Each robot is built by the composition root (:func:`minequad.stack.robot.build_robot`) on the
shared Bus, with its database node and its writers putting its keyframes, pose graph, status and
reports into its own table. The basestation runs a database node and
:class:`minequad.basestation.node.BasestationNode` (operator view, acks, scoring). Data moves only
through the databases, over CurveZMQ on loopback, and only while the simulated radio link is up.

Robots leave the staging area one by one (``start_delay_s``), with decreasing time limits and their own
turn specifications, as in the paper, so they do not queue at the entrance: kinematic robots block
each other (trunk and payload), and each one's LiDAR sees the others, so its planner steers round them.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from minequad.basestation.node import BasestationNode
from minequad.db.node import DatabaseNode
from minequad.errors import UserError
from minequad.exploration import groundtruth as gt
from minequad.exploration import mission as mi
from minequad.runconfig import RobotDeployment, RunConfig
from minequad.runtime import Bus, Executor
from minequad.stack import loop
from minequad.stack.robot import RobotNodes, build_robot, sim_backend
from minequad.team.network import BASESTATION, close_network, make_network, route_links

if TYPE_CHECKING:
    from minequad.backends.sim import SimBackend

log = logging.getLogger(__name__)


def deployments(cfg: RunConfig, n: int) -> list[RobotDeployment]:
    """The first ``n`` deployments; past the configured ones, continue the pattern (same gap between
    starts, same decrease of the time limit, at least 30 s) with no turns."""
    out = list(cfg.team.robots[:n])
    while len(out) < n:
        last = out[-1]
        prev = out[-2] if len(out) > 1 else None
        gap = last.start_delay_s - prev.start_delay_s if prev else 30.0
        dec = prev.time_limit_s - last.time_limit_s if prev else 40.0
        out.append(
            RobotDeployment(
                start_delay_s=last.start_delay_s + max(gap, 10.0),
                time_limit_s=max(last.time_limit_s - dec, 30.0),
                turns=[],
            )
        )
    return out


@dataclass
class Member:
    """One robot of the team: its deployment, its nodes and its database node."""

    deployment: RobotDeployment
    nodes: RobotNodes
    db: DatabaseNode
    trace: mi.Trace = field(default_factory=mi.Trace)  # ground truth for the report only

    @property
    def name(self) -> str:
        return self.nodes.name


@dataclass
class Team:
    backend: SimBackend
    executor: Executor
    bus: Bus
    robots: list[Member]
    nodes: dict[str, DatabaseNode]
    base: BasestationNode
    mine: Any  # minequad.worlds.Mine: ground truth for the report only
    cfg: RunConfig
    out: Path
    wall_s: float = 0.0
    cpu_s: float = 0.0
    sim_s: float = 0.0
    closed: bool = False

    def robot(self, name: str) -> Member:
        return next(r for r in self.robots if r.name == name)

    def close(self) -> None:
        if not self.closed:
            for r in self.robots:
                r.nodes.close()
            close_network(self.nodes)
            self.backend.close()
            if self.base.recorder is not None:
                self.base.recorder.close()
            self.closed = True


def build(mine_dir: Path, cfg: RunConfig, out: Path, n_robots: int | None = None,
          recorder: Any = None) -> Team:
    """The whole team in the mine at ``mine_dir``; databases and keys under ``out``."""
    from minequad.worlds import load_mine

    n = n_robots or len(cfg.team.robots)
    if n < 1:
        raise UserError(f"--robots: need at least one robot, got {n}")
    mine = load_mine(Path(mine_dir))
    be = sim_backend(cfg, [f"robot{i + 1}" for i in range(n)], mine, radio=True)
    try:
        return assemble_team(be, cfg, out, mine, recorder)
    except BaseException:
        be.close()
        raise


def assemble_team(be: Any, cfg: RunConfig, out: Path, mine: Any = None, recorder: Any = None) -> Team:
    """Every robot's nodes, database node and writers plus the basestation on one SimBackend (streaming
    :func:`minequad.stack.robot.needed_streams` with ``radio``) and one Executor; deployments from
    ``cfg.team.robots`` (see :func:`deployments`)."""
    deps = deployments(cfg, len(be.robots()))
    bus, ex = Bus(), Executor(be)
    nodes = make_network(be.robots(), Path(out), cfg.database.network)
    robots: list[Member] = []
    try:
        route_links(be, nodes)
        t0 = be.clock.now()
        for i, (name, dep) in enumerate(zip(be.robots(), deps, strict=True)):
            db = nodes[name]
            r = build_robot(be, name, cfg, bus, ex, time_limit_s=dep.time_limit_s, turns=list(dep.turns),
                            db=db.db, go_at=cfg.mission.go_at_s + dep.start_delay_s, radio=True,
                            stagger_s=0.01 * i)
            robots.append(Member(dep, r, db))
            # staggered a little so that the robots' syncs do not all fall on one instant
            ex.add(db, start=t0 + db.start_offset_s + 0.01 * i)
        base = BasestationNode(nodes[BASESTATION].db, mine, cfg.basestation, recorder)
        ex.add(nodes[BASESTATION], start=t0 + 0.6)
        ex.add(base, start=t0 + cfg.basestation.refresh_s)
    except BaseException:
        for m in robots:
            m.nodes.close()
        close_network(nodes)
        raise
    return Team(be, ex, bus, robots, nodes, base, mine, cfg, Path(out))


def run(team: Team, duration_s: float, progress: Callable[[float, Team], None] | None = None) -> None:
    """Simulate until ``duration_s`` or until every robot has been back at base for ``linger_s``."""
    m = team.cfg.mission
    w0, c0 = time.perf_counter(), time.process_time()
    def sample(t: float) -> None:
        for r in team.robots:
            r.trace.sample(r.nodes, t)
        if progress is not None:
            progress(t, team)

    t = loop.run(team.executor, [r.nodes for r in team.robots], duration_s, m.sample_s, m.linger_s, sample)
    # what the robots hold at the end goes out on the next syncs: flush the writers, refresh the view
    for r in team.robots:
        r.nodes.flush(t)
    team.base.refresh(t)
    team.wall_s += time.perf_counter() - w0
    team.cpu_s += time.process_time() - c0
    team.sim_s = t


def union_explored(team: Team) -> float:
    """Metres of drift centreline seen by some robot (each robot's path, out and back along itself to
    the staging area, then the next robot's: no leap through rock between two robots' paths)."""
    parts = []
    for r in team.robots:
        p = np.array(r.trace.true, float).reshape(-1, 4)[:, :3]
        if len(p):
            parts += [p, p[::-1]]
    if not parts:
        return 0.0
    return gt.explored_length(team.mine.graph(), team.mine.rock_scene, np.concatenate(parts),
                              team.cfg.mission.explored_range_m)


def walked(
    graph: Any, paths: list[np.ndarray], radius_m: float = 3.0, step_m: float = 1.0
) -> tuple[float, list[float]]:
    """Metres of drift centreline each robot walked (came within ``radius_m`` of, in plan), and of the
    union: where "explored" counts what a robot saw, this counts where it went, so robots that follow
    one another down the same drift add nothing here."""
    from scipy.spatial import cKDTree

    pts = []
    for _, _, e in graph.edges(data=True):
        poly = np.asarray(e["polyline"], float)[:, :2]
        seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        q = np.arange(0.0, s[-1] + 1e-9, step_m)
        pts.append(np.column_stack([np.interp(q, s, poly[:, 0]), np.interp(q, s, poly[:, 1])]))
    pts = np.concatenate(pts) if pts else np.zeros((0, 2))
    union = np.zeros(len(pts), bool)
    each = []
    for p in paths:
        p = np.asarray(p, float).reshape(len(p), -1)[:, :2]
        if len(p) == 0 or len(pts) == 0:
            each.append(0.0)
            continue
        d, _ = cKDTree(p).query(pts, distance_upper_bound=radius_m)
        hit = np.isfinite(d)
        union |= hit
        each.append(float(hit.sum()) * step_m)
    return float(union.sum()) * step_m, each


def _sync_bytes(node: DatabaseNode) -> dict[str, int]:
    tot = {"sent": 0, "received": 0, "payload": 0, "rows": 0}
    for ch in node.channels.values():
        tot["sent"] += ch.totals.bytes_sent
        tot["received"] += ch.totals.bytes_recv
        tot["payload"] += ch.totals.payload_bytes
        tot["rows"] += ch.totals.rows_new
    return tot


def report(team: Team) -> dict:
    """Per robot: distance, explored length, falls, states, what it wrote; at the basestation: what
    arrived of every robot's table, and the scored artifacts."""
    base_db = team.nodes[BASESTATION].db
    snap = team.base.snapshot
    robots = {}
    explored_sum = 0.0
    for r in team.robots:
        rep = mi.report(r.nodes, r.trace, team.mine, team.cfg, team.sim_s, team.wall_s, team.cpu_s)
        n = r.nodes
        explored_sum += rep["explored_length_m"]
        written = {
            "keyframe": n.map_writer.keyframes,
            "pose_graph": n.map_writer.pose_graphs,
            "status": n.status_writer.rows,
            "artifact": n.report_writer.artifacts,
            "bluetooth": n.report_writer.bluetooth,
            "bytes": n.map_writer.bytes + n.status_writer.bytes + n.report_writer.bytes,
        }
        at_base = {}
        for feature in ("keyframe", "pose_graph", "status", "mission", "artifact", "bluetooth"):
            rows = base_db.list(table=r.name, feature=feature)
            at_base[feature] = {"rows": len(rows), "bytes": sum(len(x.data) for x in rows)}
        kf = n.map_writer.keyframes
        robots[r.name] = {
            "start_delay_s": r.deployment.start_delay_s,
            "go_at_s": n.go_at,
            **{
                k: rep[k]
                for k in (
                    "time_limit_s",
                    "distance_m",
                    "explored_length_m",
                    "falls",
                    "turns_requested",
                    "turns_taken",
                    "returned_to_base",
                    "final_distance_to_start_m",
                    "states",
                )
            },
            "mapper": rep["mapper"],
            "written": written,
            "at_basestation": at_base,
            "keyframes_delivered": round(at_base["keyframe"]["rows"] / kf, 3) if kf else None,
            "sync": _sync_bytes(r.db),
        }
    union = union_explored(team)
    paths = [np.array(r.trace.true, float).reshape(-1, 4)[:, :3] for r in team.robots]
    walked_union, walked_each = walked(team.mine.graph(), paths)
    for r, w in zip(team.robots, walked_each, strict=True):
        robots[r.name]["walked_m"] = round(w, 1)
    kf_total = sum(r.nodes.map_writer.keyframes for r in team.robots)
    kf_base = sum(robots[r.name]["at_basestation"]["keyframe"]["rows"] for r in team.robots)
    sync = [_sync_bytes(n) for n in team.nodes.values()]
    return {
        "mine": str(team.mine.path),
        "robots_n": len(team.robots),
        "fidelity": team.cfg.sim.fidelity,
        "sim_s": round(team.sim_s, 2),
        "wall_s": round(team.wall_s, 2),
        "rtf": round(team.sim_s / team.wall_s, 3) if team.wall_s > 0 else None,
        "robots": robots,
        "explored_union_m": round(union, 1),
        "explored_sum_m": round(explored_sum, 1),
        "redundancy": round(explored_sum / union, 3) if union > 0 else None,
        "walked_union_m": round(walked_union, 1),
        "walked_sum_m": round(sum(walked_each), 1),
        "walked_redundancy": round(sum(walked_each) / walked_union, 3) if walked_union > 0 else None,
        "keyframes_delivered": round(kf_base / kf_total, 3) if kf_total else None,
        "sync_bytes": {k: sum(s[k] for s in sync) for k in ("sent", "received", "payload")},
        "sync_rows": sum(s["rows"] for s in sync),
        "basestation": snap.summary() if snap is not None else None,
    }
