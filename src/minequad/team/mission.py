"""A team mission: N robots and a basestation in one process, on simulated time (paper Sec. III).

One SimBackend holds every robot in the mine and one Executor runs every node of every robot at its
own rate. Each robot runs the single-robot stack of :mod:`minequad.exploration.mission` (planner,
controller, mapper, exploration) on the shared Bus, plus its database node and the writers that put
its keyframes, pose graph, status and reports into its own table. The basestation runs a database node
and :class:`minequad.basestation.node.BasestationNode` (operator view, acks, scoring). Data moves only
through the databases, over CurveZMQ on loopback, and only while the simulated radio link is up.

Robots leave the staging area one by one (``start_delay_s``), with decreasing time limits and their own
turn specifications, as in the paper, so they do not queue at the entrance: kinematic robots block
each other (trunk and payload), and each one's LiDAR sees the others, so its planner steers round them.
"""

from __future__ import annotations

import importlib.util
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from minequad.db.node import DatabaseNode
from minequad.db.translators import Translators
from minequad.errors import UserError
from minequad.exploration import groundtruth as gt
from minequad.exploration import mission as mi
from minequad.exploration.state_machine import State
from minequad.team.config import RobotDeployment, TeamConfig
from minequad.team.network import BASESTATION, close_network, make_network, route_links
from minequad.team.writers import MapWriter, ReportWriter, StatusWriter

log = logging.getLogger(__name__)

ARTIFACT_STREAMS = ["stereo", "thermal", "bluetooth"]


def deployments(cfg: TeamConfig, n: int) -> list[RobotDeployment]:
    """The first ``n`` deployments; past the configured ones, continue the pattern (same gap between
    starts, same decrease of the time limit, at least 30 s) with no turns."""
    out = list(cfg.robots[:n])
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
    """One robot of the team: its deployment, its single-robot stack, its database node and writers."""

    name: str
    deployment: RobotDeployment
    mission: mi.Mission
    db: DatabaseNode
    map_writer: MapWriter
    status_writer: StatusWriter
    report_writer: ReportWriter
    go_at: float
    extras: dict[str, Any] = field(default_factory=dict)  # artifact / operator nodes when attached
    fallen: bool = False


@dataclass
class Team:
    backend: Any
    executor: Any
    bus: Any
    robots: list[Member]
    nodes: dict[str, DatabaseNode]
    base: Any  # minequad.basestation.node.BasestationNode
    mine: Any
    cfg: TeamConfig
    out: Path
    wall_s: float = 0.0
    sim_s: float = 0.0
    closed: bool = False

    def robot(self, name: str) -> Member:
        return next(r for r in self.robots if r.name == name)

    def close(self) -> None:
        if not self.closed:
            for r in self.robots:
                for node in r.extras.values():
                    if hasattr(node, "close"):
                        node.close()
            close_network(self.nodes)
            self.backend.close()
            if self.base.recorder is not None:
                self.base.recorder.close()
            self.closed = True


def _optional(module: str) -> Any | None:
    try:
        if importlib.util.find_spec(module) is None:
            return None
    except ModuleNotFoundError:
        return None
    return importlib.import_module(module)


def build(
    mine_dir: Path, cfg: TeamConfig, out: Path, n_robots: int | None = None, recorder: Any = None
) -> Team:
    """The whole team in the mine at ``mine_dir``; databases and keys under ``out``."""
    from minequad.backends.sim import SimBackend
    from minequad.worlds import load_mine

    n = n_robots or len(cfg.robots)
    if n < 1:
        raise UserError(f"--robots: need at least one robot, got {n}")
    mine = load_mine(Path(mine_dir))
    be = SimBackend.from_mine(Path(mine_dir), n_robots=n, fidelity=cfg.fidelity, config=backend_config(cfg))
    try:
        return assemble_team(be, cfg, out, mine, recorder)
    except BaseException:
        be.close()
        raise


def backend_config(cfg: TeamConfig):
    """The simulated sensors the team reads: the single-robot stack's, the radio (database sync) and,
    with artifact detection, the cameras and Bluetooth."""
    from minequad.backends.sim import SimBackendConfig

    streams = [*mi.STREAMS, "link", *(ARTIFACT_STREAMS if cfg.artifacts else [])]
    return SimBackendConfig(seed=cfg.seed).only(sorted(set(streams)))


def assemble_team(be: Any, cfg: TeamConfig, out: Path, mine: Any = None, recorder: Any = None) -> Team:
    """Every robot's stack, database node and writers plus the basestation on one SimBackend (made with
    :func:`backend_config`) and one Executor; deployments from ``cfg.robots`` (see :func:`deployments`)."""
    from minequad.basestation.node import BasestationNode
    from minequad.runtime import Bus, Executor

    deps = deployments(cfg, len(be.robots()))
    art = _optional("minequad.artifacts.node") if cfg.artifacts else None
    if cfg.artifacts and (art is None or not hasattr(art, "ArtifactNode")):
        raise UserError("artifacts: true, but minequad.artifacts.node.ArtifactNode is not available")
    op = _optional("minequad.operator.node") if cfg.operator else None
    if cfg.operator and (op is None or not hasattr(op, "OperatorNode")):
        raise UserError("operator: true, but minequad.operator.node.OperatorNode is not available")
    bus, ex = Bus(), Executor(be)
    nodes = make_network(be.robots(), Path(out), cfg.network)
    robots: list[Member] = []
    try:
        route_links(be, nodes)
        t0 = be.clock.now()
        for i, (name, dep) in enumerate(zip(be.robots(), deps, strict=True)):
            m = mi.assemble(
                be,
                dep.time_limit_s,
                list(dep.turns),
                cfg.mission,
                mine,
                robot_name=name,
                bus=bus,
                executor=ex,
            )
            db = nodes[name]
            tr = Translators(db.cfg.features)
            mw = MapWriter(bus, name, db.db, tr, cfg.writers.pose_graph_period_s)
            sw = StatusWriter(m, name, db.db, tr, cfg.writers.status_rate_hz)
            rw = ReportWriter(bus, name, db.db, tr)
            stack = Member(name, dep, m, db, mw, sw, rw, cfg.mission.go_at_s + dep.start_delay_s)
            robots.append(stack)
            if art is not None:
                from minequad.artifacts.config import ArtifactsConfig

                node = stack.extras["artifacts"] = art.ArtifactNode(be, name, bus, ArtifactsConfig())
                ex.add(node, start=t0 + 0.13)
            if op is not None:
                from minequad.operator.config import OperatorConfig

                node = stack.extras["operator"] = op.OperatorNode(
                    name,
                    m.sm,
                    bus,
                    OperatorConfig(),
                    backend=be,
                    gate=op.LinkGate.from_backend(be, name),
                    exploration=m.node,
                )
                ex.add(node, start=t0 + 0.14)
            # staggered a little so that the robots' writers and syncs do not all fall on one instant
            ex.add(sw, start=t0 + 0.5 + 0.01 * i)
            ex.add(mw, start=t0 + 0.51 + 0.01 * i)
            ex.add(db, start=t0 + 0.52 + 0.01 * i)
        base = BasestationNode(nodes[BASESTATION].db, mine, cfg.basestation, recorder)
        ex.add(nodes[BASESTATION], start=t0 + 0.6)
        ex.add(base, start=t0 + cfg.basestation.refresh_s)
    except BaseException:
        for r in robots:
            for node in r.extras.values():
                if hasattr(node, "close"):
                    node.close()
        close_network(nodes)
        raise
    return Team(be, ex, bus, robots, nodes, base, mine, cfg, Path(out))


def _sample(t: float, r: Member, be: Any) -> None:
    """One row of the robot's mission trace (what :func:`minequad.exploration.mission.report` reads)."""
    m = r.mission
    st = be.state(r.name)
    if st.fallen and not r.fallen:
        m.falls += 1
    r.fallen = st.fallen
    mi.trace_sample(m, t, st)


def run(team: Team, duration_s: float, progress: Callable[[float, Team], None] | None = None) -> None:
    """Simulate until ``duration_s`` or until every robot has been back at base for ``linger_s``."""
    be, cfg = team.backend, team.cfg.mission
    t = be.clock.now()
    end = t + duration_s
    arrived: dict[str, float] = {}
    w0, c0 = time.perf_counter(), time.process_time()
    while t < end - 1e-9:
        t_next = min(end, t + cfg.sample_s)
        for r in sorted(team.robots, key=lambda r: r.go_at):
            if r.mission.sm.state is State.START and t - 1e-9 < r.go_at <= t_next:
                team.executor.run_until(r.go_at)
                r.mission.sm.go(r.go_at)
                r.mission.node.event(r.go_at, "operator: go")
        team.executor.run_until(t_next)
        t = t_next
        for r in team.robots:
            _sample(t, r, be)
            if r.mission.sm.state is State.ATBASE:
                arrived.setdefault(r.name, t)
        if progress is not None:
            progress(t, team)
        if len(arrived) == len(team.robots) and all(t - a >= cfg.linger_s for a in arrived.values()):
            break
    # what the robots hold at the end goes out on the next syncs: flush the writers, refresh the view
    for r in team.robots:
        r.map_writer.flush(t)
    team.base.refresh(t)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    team.wall_s += wall
    team.sim_s = t
    for r in team.robots:
        r.mission.wall_s += wall
        r.mission.cpu_s += cpu
        r.mission.sim_s = t


def union_explored(team: Team) -> float:
    """Metres of drift centreline seen by some robot (each robot's path, out and back along itself to
    the staging area, then the next robot's: no leap through rock between two robots' paths)."""
    parts = []
    for r in team.robots:
        p = np.array(r.mission.trace.true, float).reshape(-1, 4)[:, :3]
        if len(p):
            parts += [p, p[::-1]]
    if not parts:
        return 0.0
    return gt.explored_length(
        team.mine.graph(), team.backend.caster.mesh, np.concatenate(parts), team.cfg.mission.explored_range_m
    )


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
        rep = mi.report(r.mission)
        explored_sum += rep["explored_length_m"]
        written = {
            "keyframe": r.map_writer.keyframes,
            "pose_graph": r.map_writer.pose_graphs,
            "status": r.status_writer.rows,
            "artifact": r.report_writer.artifacts,
            "bluetooth": r.report_writer.bluetooth,
            "bytes": r.map_writer.bytes + r.status_writer.bytes + r.report_writer.bytes,
        }
        at_base = {}
        for feature in ("keyframe", "pose_graph", "status", "mission", "artifact", "bluetooth"):
            rows = base_db.list(table=r.name, feature=feature)
            at_base[feature] = {"rows": len(rows), "bytes": sum(len(x.data) for x in rows)}
        kf = r.map_writer.keyframes
        robots[r.name] = {
            "start_delay_s": r.deployment.start_delay_s,
            "go_at_s": r.go_at,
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
    paths = [np.array(r.mission.trace.true, float).reshape(-1, 4)[:, :3] for r in team.robots]
    walked_union, walked_each = walked(team.mine.graph(), paths)
    for r, w in zip(team.robots, walked_each, strict=True):
        robots[r.name]["walked_m"] = round(w, 1)
    kf_total = sum(r.map_writer.keyframes for r in team.robots)
    kf_base = sum(robots[r.name]["at_basestation"]["keyframe"]["rows"] for r in team.robots)
    sync = [_sync_bytes(n) for n in team.nodes.values()]
    return {
        "mine": str(team.mine.path),
        "robots_n": len(team.robots),
        "fidelity": team.cfg.fidelity,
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
