"""A team mission: N robots and a basestation on simulated time (paper Sec. III), in lockstep.

The world (MuJoCo physics of every robot, so they block each other, and the radio between every pair)
runs in this process; each robot's sensors and whole stack run in its :class:`~minequad.team.worker.
RobotWorker`, in this process (``workers=0``) or in a process of its own, or as a Ray actor. Each step
of ``team.step_s`` the world moves on the robots' last commands and records the frames their sensors
need; the robots run their stacks over the step at once; then the database nodes due sync, one after
the other, with every robot at the same instant (:mod:`minequad.team.lockstep`). So a seeded run gives
the same report and the same databases however many processes run it (tested).

Each robot is built by the composition root (:func:`minequad.stack.robot.build_robot`), with its
database node and its writers putting its keyframes, pose graph, status and reports into its own table.
The basestation runs a database node and :class:`minequad.basestation.node.BasestationNode` (operator
view, acks, scoring). Data moves only through the databases, over CurveZMQ on loopback (between
processes too), and only while the simulated radio link is up.

Robots leave the staging area one by one (``start_delay_s``), with decreasing time limits and their own
turn specifications, as in the paper, so they do not queue at the entrance: kinematic robots block
each other (trunk and payload), and each one's LiDAR sees the others, so its planner steers round them.
"""

from __future__ import annotations

import logging
import threading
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
from minequad.messages import LinkQuality
from minequad.runconfig import RobotDeployment, RunConfig
from minequad.runtime import Executor, Node
from minequad.stack.robot import RobotNodes, sim_backend
from minequad.team.lockstep import WorldStepper
from minequad.team.network import BASESTATION, node_config, peers_of
from minequad.team.worker import (
    InProcess,
    RayActor,
    RobotGroup,
    StepReply,
    Subprocess,
    WorkerSpec,
    WorldSpec,
    ray_init,
)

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
    """One robot of the team: its deployment and the host whose group runs its :class:`RobotWorker`."""

    name: str
    deployment: RobotDeployment
    host: Any  # minequad.team.worker.InProcess | Subprocess | RayActor, holding a RobotGroup
    reply: StepReply | None = None  # its last step's

    def call(self, method: str, *args: Any) -> Any:
        return self.host.call("each", method, {self.name: args})[self.name]

    @property
    def nodes(self) -> RobotNodes:
        """The robot's nodes, where it runs in this process (``--workers 0``)."""
        if not isinstance(self.host, InProcess):
            raise AttributeError(f"{self.name} runs in a worker process: its nodes are not here")
        return self.host.obj.robots[self.name].nodes

    @property
    def state(self) -> str | None:
        return None if self.reply is None else self.reply.state


@dataclass
class Team:
    world: WorldStepper
    executor: Executor  # the basestation's nodes, on the world's clock
    robots: list[Member]
    hosts: list[Any]
    base_db: DatabaseNode
    base: BasestationNode
    mine: Any  # minequad.worlds.Mine: ground truth for the report only
    cfg: RunConfig
    out: Path
    workers: int
    step_s: float
    wall_s: float = 0.0
    cpu_s: float = 0.0  # this process's
    sim_s: float = 0.0
    closed: bool = False
    syncs: Executor | None = None  # the database nodes, ticked between steps (see step)
    darpa: CommandPostLink | None = None  # the command post the basestation reports to
    cameras: dict[str, list[np.ndarray]] = field(default_factory=dict)  # true ZED poses: evaluation only
    t0: float = 0.0  # the clock when the mission began (the command post's run clock counts from it)
    _arrived: dict[str, float] = field(default_factory=dict)

    @property
    def backend(self) -> SimBackend:
        return self.world.backend

    def robot(self, name: str) -> Member:
        return next(r for r in self.robots if r.name == name)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            for h in self.hosts:
                try:
                    h.close()
                except Exception as e:  # one worker's failure to close must not keep the others open
                    log.warning("closing a robot worker: %s", e)
            self.base_db.close()
            if self.darpa is not None:
                self.darpa.close()
            self.backend.close()
            if self.base.recorder is not None:
                self.base.recorder.close()


def _call_all(team: Team, method: str, calls: dict[str, tuple],
              meanwhile: Callable[[], None] | None = None) -> dict[str, Any]:
    """``method`` of the robots in ``calls``, every host at once (and ``meanwhile`` here)."""
    by_host: dict[int, dict[str, tuple]] = {}
    for r in team.robots:
        if r.name in calls:
            by_host.setdefault(id(r.host), {})[r.name] = calls[r.name]
    hosts = [h for h in team.hosts if id(h) in by_host]
    for h in hosts:
        h.submit("each", method, by_host[id(h)])
    if meanwhile is not None:
        meanwhile()
    out: dict[str, Any] = {}
    for h in hosts:
        out.update(h.result())
    return out


@dataclass
class CommandPostLink:
    """The basestation's command post: DARPA's surrogate on loopback (``post`` and ``server``: scored
    against the mine, on simulated time), or a real one at a URL (``post`` None)."""

    client: Any  # minequad.darpa.client.CommandPostClient
    post: Any = None  # minequad.darpa.post.CommandPost
    server: Any = None

    def close(self) -> None:
        self.client.close()
        if self.server is not None:
            self.server.close()


def command_post(cfg: RunConfig, mine: Any, out: Path, clock: Callable[[], float], run_s: float
                 ) -> CommandPostLink | None:
    """The command post of ``cfg.basestation.command_post`` (None without a mine or a URL: no reports)."""
    import secrets

    from minequad.darpa.client import CommandPostClient, CommandPostError, read_token

    pc = cfg.basestation.command_post
    if pc.url is not None:
        if pc.token_file is None:
            raise UserError("--darpa: a command post URL needs its token (--darpa-token-file)")
        client = CommandPostClient(pc.url, read_token(pc.token_file))
        try:
            client.status()
        except CommandPostError as e:
            client.close()
            raise UserError(f"--darpa: {e}") from None
        return CommandPostLink(client)
    if mine is None:
        return None
    from minequad.basestation.scoring import truth_from_mine
    from minequad.darpa.post import CommandPost
    from minequad.darpa.server import serve

    token = secrets.token_urlsafe(24)
    (out / "darpa_token").write_text(token + "\n")
    post = CommandPost(truth_from_mine(mine.meta), pc.budget, run_s, clock=clock,
                       log_path=out / "command_post.jsonl")
    server = serve(post, token)
    log.info("command post surrogate at %s (budget %d, %.0f s)", server.url, post.budget, run_s)
    return CommandPostLink(CommandPostClient(server.url, token), post, server)


def build(mine_dir: Path | None, cfg: RunConfig, out: Path, n_robots: int | None = None,
          recorder: Any = None, workers: int | None = 0, ray: str | None = None,
          terrain: str | None = None, run_s: float = 3600.0) -> Team:
    """The whole team in the mine at ``mine_dir`` (or on a test ``terrain``); databases and keys under
    ``out``. ``workers``: robot worker processes (0: every robot in this process; None: one per robot,
    however many cores: a step waits for its slowest process, and with a process per robot the system
    shares the cores out evenly, where two robots in one process of two make that one the slowest:
    3 robots on 2 cores ran at rtf 0.38 in 3 processes, 0.30 in 2); ``ray``: a Ray cluster's address
    (``auto``, ``local``) to run them as actors on; ``run_s``: the run's length on the command post
    (its clock starts with the mission)."""
    from minequad.basestation.reports import ReportManager, command_post_submitter
    from minequad.db.keys import generate, load

    n = n_robots or len(cfg.team.robots)
    if n < 1:
        raise UserError(f"--robots: need at least one robot, got {n}")
    if workers is not None and workers < 0:
        raise UserError(f"--workers: 0 (one process) or more, got {workers}")
    if workers and ray is not None:
        raise UserError("--workers and --ray: choose one (Ray places one actor per robot)")
    names = [f"robot{i + 1}" for i in range(n)]
    spec = WorldSpec(tuple(names), None if mine_dir is None else str(mine_dir), terrain)
    mine = spec.load_mine()
    out = Path(out)
    for sub in ("keys", "db"):
        if (out / sub).exists():
            raise UserError(f"--out: {out / sub} exists (an earlier run); choose a new run directory")
    generate([*names, BASESTATION], out / "keys", seed=cfg.sim.seed)  # a seeded run: the same row bytes
    step_s = cfg.team.step_s
    bind = None
    if ray is not None:
        bind = f"tcp://{ray_init(ray)}:0"
        host, k = RayActor, n
    else:
        k = n if workers is None else min(workers, n)
        host = InProcess if k == 0 else Subprocess
    be = sim_backend(cfg, names, mine, terrain, streams=["link"], sensors_for=[])
    hosts: list[Any] = []
    base_db = darpa = None
    try:
        world = WorldStepper(be)
        dc = node_config(BASESTATION, out, cfg.database.network)
        if bind is not None:
            dc = dc.model_copy(update={"server": dc.server.model_copy(update={"bind": bind})})
        base_db = DatabaseNode(dc, *load(out / "keys" / BASESTATION, BASESTATION)).start()
        specs = [WorkerSpec(spec, cfg, i, str(out), step_s, bind="ray" if ray is not None else None)
                 for i in range(n)]
        groups = [specs] if k == 0 else [specs[j::k] for j in range(k)]  # round-robin onto the processes
        home: dict[str, Any] = {}
        for j, g in enumerate(groups):
            h = (InProcess(RobotGroup, g) if host is InProcess
                 else host(RobotGroup, g, name=f"worker{j + 1} ({', '.join(names[x.index] for x in g)})"))
            hosts.append(h)
            home.update({names[x.index]: h for x in g})
        deps = deployments(cfg, n)
        robots = [Member(name, deps[i], home[name]) for i, name in enumerate(names)]
        t0 = be.clock.now()
        darpa = command_post(cfg, mine, out, lambda: be.clock.now() - t0, run_s)
        manager = None
        if darpa is not None:
            budget = int(darpa.client.status()["remaining_reports"])
            manager = ReportManager(command_post_submitter(darpa.client), budget, run_s,
                                    cfg.basestation.reports)
        base = BasestationNode(base_db.db, mine, cfg.basestation, recorder, manager)
        ex = Executor(be)
        ex.add(base, start=t0 + cfg.basestation.refresh_s)
        team = Team(world, ex, robots, hosts, base_db, base, mine, cfg, out, 0 if host is InProcess else k,
                    step_s, darpa=darpa, t0=t0)
        endpoints = {BASESTATION: base_db.server.endpoint,
                     **_call_all(team, "endpoint", {r.name: () for r in robots})}
        _call_all(team, "connect", {r.name: (endpoints,) for r in robots})
        for p in peers_of(BASESTATION, names, cfg.database.network):
            base_db.add_peer(p, endpoints[p])
        # the radio reports of every robot-basestation pair reach the basestation's node too
        world.listeners.append(lambda robot, msg: msg.peer == BASESTATION and base_db.on_link(
            LinkQuality(msg.stamp, robot, msg.connected, msg.rssi_dbm, msg.bandwidth_bps)))
        # the database ticks: each robot's node (staggered a little, so that the syncs do not all
        # fall on one instant), then the basestation's
        team.syncs = Executor(be)
        for i, r in enumerate(robots):
            team.syncs.add(_WorkerDatabase(r, cfg.database.network.sync_rate_hz),
                           start=t0 + DatabaseNode.start_offset_s + 0.01 * i)
        team.syncs.add(base_db, start=t0 + 0.6)
        for name, times in _call_all(team, "times", {r.name: () for r in robots}).items():
            team.robot(name).reply = StepReply([], times, None, False)
        return team
    except BaseException:
        for h in hosts:
            h.close()
        if base_db is not None:
            base_db.close()
        if darpa is not None:
            darpa.close()
        be.close()
        raise


def cpu(team: Team) -> dict[str, dict[str, float]]:
    """Each robot's CPU seconds so far, in total and by part (:meth:`RobotWorker.cpu`)."""
    return _call_all(team, "cpu", {r.name: () for r in team.robots})


class _WorkerDatabase(Node):
    """A robot's database node, in its worker, as a node of the mission's sync Executor."""

    name = "database"

    def __init__(self, member: Member, rate_hz: float) -> None:
        self.member, self.rate_hz = member, rate_hz

    def tick(self, now: float) -> None:
        self.member.call("db_tick", now)


def step(team: Team, t_end: float) -> None:
    """One lockstep step to ``t_end``: the world moves on the robots' last commands and records the
    frames they asked for; every robot runs its stack over the step at once; the basestation's nodes
    run meanwhile; then the database nodes due sync, one after the other in time order, with every
    robot at ``t_end``: a sync sees its peers as they are at the end of the step, however fast each
    process runs."""
    world = team.world
    for r in team.robots:
        world.apply(r.reply.commands)
    frames = world.frames([t for r in team.robots for t in r.reply.times if t <= t_end + 1e-12] + [t_end])
    calls = {r.name: (t_end, frames, world.take_links(r.name)) for r in team.robots}
    # meanwhile the basestation: it reads only its own store, which is quiet until the syncs
    replies = _call_all(team, "step", calls, lambda: team.executor.run_until(t_end))
    for r in team.robots:
        r.reply = replies[r.name]
    team.syncs.run_until(t_end)


def run(team: Team, duration_s: float, progress: Callable[[float, Team], None] | None = None,
        stop: threading.Event | None = None) -> None:
    """Simulate until ``duration_s``, a ``stop``, or every robot has been back at base for
    ``linger_s``; then flush the writers (what the robots hold goes out on the next syncs)."""
    m = team.cfg.mission
    w0, c0 = time.perf_counter(), time.process_time()
    be = team.backend
    t = be.clock.now()
    end = t + duration_s
    next_sample = t + m.sample_s
    while t < end - 1e-9 and not (stop is not None and stop.is_set()):
        t_next = min(end, round(t + team.step_s, 9))  # on the step grid, without float drift
        step(team, t_next)
        t = t_next
        for r in team.robots:
            if r.reply.at_base:
                team._arrived.setdefault(r.name, t)
        if t >= next_sample - 1e-9:
            next_sample += m.sample_s
            for r in team.robots:
                team.cameras.setdefault(r.name, []).append(be.true_site_pose(r.name, "zed_left").matrix())
            if progress is not None:
                progress(t, team)
        if (len(team._arrived) == len(team.robots)
                and all(t - a >= m.linger_s for a in team._arrived.values())):
            break
    _call_all(team, "flush", {r.name: (t,) for r in team.robots})
    team.base.refresh(t, over=True)
    team.wall_s += time.perf_counter() - w0
    team.cpu_s += time.process_time() - c0
    team.sim_s = t


def union_explored(mine: Any, paths: list[np.ndarray], range_m: float) -> float:
    """Metres of drift centreline seen by some robot (each robot's true path, out and back along itself
    to the staging area, then the next robot's: no leap through rock between two robots' paths)."""
    parts = []
    for p in paths:
        if len(p):
            parts += [p, p[::-1]]
    if not parts:
        return 0.0
    return gt.explored_length(mine.graph(), mine.rock_scene, np.concatenate(parts), range_m)


def sync_bytes(node: DatabaseNode) -> dict[str, int]:
    tot = {"sent": 0, "received": 0, "payload": 0, "rows": 0}
    for ch in node.channels.values():
        tot["sent"] += ch.totals.bytes_sent
        tot["received"] += ch.totals.bytes_recv
        tot["payload"] += ch.totals.payload_bytes
        tot["rows"] += ch.totals.rows_new
    return tot


def seen(team: Team) -> set[int]:
    """The mine's artifacts a robot's ZED saw (50 px within 15 m, by ground truth)."""
    from minequad.sensors.camera import camera_intrinsics

    be = team.backend
    w, h = team.cfg.sim.stereo.size
    k = camera_intrinsics(be.world.model, be.world.robot(team.robots[0].name).camera_name("zed_left"), w, h)
    cams = [T for r in team.robots for T in team.cameras.get(r.name, [])]
    return gt.artifacts_seen(team.mine.meta, team.mine.rock_scene, cams, k)


def darpa_report(team: Team) -> dict:
    """The command post's figures: its score and reports used (its own status), the manager's
    submissions, and with the surrogate the error of each report to its nearest artifact."""
    if team.darpa is None:
        return {"score": None, "reports_submitted": 0, "budget": None}
    from minequad.darpa.client import CommandPostError

    m = team.base.reports
    try:
        st = team.darpa.client.status()
    except CommandPostError as e:  # a real command post gone: what the manager knows
        log.warning("command post status: %s", e)
        st = {"score": m.score, "remaining_reports": m.left}
    out = {"score": int(st["score"]), "reports_submitted": m.budget - int(st["remaining_reports"]),
           "budget": m.budget, "precision": None, "mean_error_m": None, "report_manager": m.summary()}
    if out["reports_submitted"]:
        out["precision"] = round(out["score"] / out["reports_submitted"], 3)
    if team.darpa.post is not None:
        errs = [e["error_m"] for e in team.darpa.post.log if e["scored"]]
        out["mean_error_m"] = round(float(np.mean(errs)), 2) if errs else None
        out["command_post_log"] = team.darpa.post.log
    return out


def report(team: Team) -> dict:
    """Per robot: distance, explored length, falls, states, what it wrote and its CPU; at the
    basestation: what arrived of every robot's table, and the scored artifacts."""
    base_db = team.base_db.db
    snap = team.base.snapshot
    parts = _call_all(team, "report", {r.name: (team.sim_s, team.wall_s) for r in team.robots})
    robots = {}
    for r in team.robots:
        part = parts[r.name]
        rep = part["rep"]
        at_base = {}
        for feature in ("keyframe", "pose_graph", "status", "mission", "artifact", "bluetooth"):
            rows = base_db.list(table=r.name, feature=feature)
            at_base[feature] = {"rows": len(rows), "bytes": sum(len(x.data) for x in rows)}
        kf = part["written"]["keyframe"]
        robots[r.name] = {
            "start_delay_s": r.deployment.start_delay_s,
            "go_at_s": part["go_at_s"],
            **{k: rep[k] for k in ("time_limit_s", "distance_m", "explored_length_m", "falls",
                                   "turns_requested", "turns_taken", "returned_to_base",
                                   "final_distance_to_start_m", "states")},
            "mapper": rep["mapper"],
            "written": part["written"],
            "at_basestation": at_base,
            "keyframes_delivered": round(at_base["keyframe"]["rows"] / kf, 3) if kf else None,
            "sync": part["sync"],
            "cpu_s": round(part["cpu_s"], 2),
            "cpu_by_part": {k: round(v, 2) for k, v in sorted(part["cpu_by_part"].items(),
                                                               key=lambda kv: -kv[1])},
        }
    paths = [parts[r.name]["path"] for r in team.robots]
    explored_sum = sum(robots[r.name]["explored_length_m"] for r in team.robots)
    union = union_explored(team.mine, paths, team.cfg.mission.explored_range_m)
    walked_union, walked_each = gt.walked(team.mine.graph(), paths)
    for r, w in zip(team.robots, walked_each, strict=True):
        robots[r.name]["walked_m"] = round(w, 1)
    kf_total = sum(parts[r.name]["written"]["keyframe"] for r in team.robots)
    kf_base = sum(robots[r.name]["at_basestation"]["keyframe"]["rows"] for r in team.robots)
    sync = [parts[r.name]["sync"] for r in team.robots] + [sync_bytes(team.base_db)]
    cpu = sum(parts[r.name]["cpu_s"] for r in team.robots)
    return {
        **darpa_report(team),
        "artifacts_seen": None if team.mine is None else len(seen(team)),
        "artifacts_in_mine": None if team.mine is None else len(team.mine.meta.get("artifacts", [])),
        "mine": str(team.mine.path),
        "robots_n": len(team.robots),
        "workers": team.workers,
        "fidelity": team.cfg.sim.fidelity,
        "sim_s": round(team.sim_s, 2),
        "wall_s": round(team.wall_s, 2),
        "rtf": round(team.sim_s / team.wall_s, 3) if team.wall_s > 0 else None,
        "cpu_s": {"robots": round(cpu, 2), "mission": round(team.cpu_s, 2)},
        "robots": robots,
        "explored_union_m": round(union, 1),
        "explored_sum_m": round(explored_sum, 1),
        "redundancy": round(explored_sum / union, 3) if union > 0 else None,
        "walked_union_m": round(walked_union, 1),
        "walked_sum_m": round(sum(walked_each), 1),
        "walked_redundancy": round(sum(walked_each) / walked_union, 3) if walked_union > 0 else None,
        "keyframes_delivered": round(kf_base / kf_total, 3) if kf_total else None,
        "sync_bytes": {k: sum(x[k] for x in sync) for k in ("sent", "received", "payload")},
        "sync_rows": sum(x["rows"] for x in sync),
        "basestation": snap.summary() if snap is not None else None,
    }
