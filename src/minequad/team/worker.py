"""One robot of a team mission as a worker: its sensors, its whole stack and its database node.

A :class:`RobotWorker` builds robot ``index`` of the team on a :class:`~minequad.team.lockstep.MirrorBackend`
(its own copy of the mine and of the world model) with the composition root
(:func:`minequad.stack.robot.build_robot`), plus its :class:`~minequad.db.node.DatabaseNode` (store and
CurveZMQ server) and the harness's ground-truth :class:`~minequad.exploration.mission.Trace`. The
mission drives it a step at a time (:meth:`RobotWorker.step`) and ticks its database node between steps
(:meth:`RobotWorker.db_tick`), when every robot is at the same instant, so what a sync pulls from a peer
does not depend on how fast that peer runs.

Robots sharing a process form a :class:`RobotGroup`; where a group runs is a host's business, one
interface for all three: :class:`InProcess` (this process: ``--workers 0``), :class:`Subprocess` (a
spawned process, method calls over a pipe) and :class:`RayActor` (a Ray actor, on a Ray cluster).
``host.submit(method, *args)`` starts a call, ``host.result()`` waits for it; a mission submits a step
to every host, then waits for all of them, so the hosts' steps run at once.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from minequad.errors import UserError
from minequad.stack import loop

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorldSpec:
    """Where the team is: a mine directory or a test terrain, and the robots' names."""

    names: tuple[str, ...]
    mine_dir: str | None = None
    terrain: str | None = None

    def load_mine(self) -> Any:
        if self.mine_dir is None:
            return None
        from minequad.worlds import load_mine

        return load_mine(Path(self.mine_dir))


@dataclass(frozen=True)
class WorkerSpec:
    world: WorldSpec
    cfg: Any  # minequad.runconfig.RunConfig
    index: int
    out: str  # the run directory: keys/ and db/
    step_s: float
    bind: str | None = None  # the database server's bind address (None: the config's, loopback; "ray")


@dataclass(frozen=True)
class StepReply:
    commands: list  # lockstep.Command
    times: list[float]  # instants the next step must have frames for
    state: str | None  # the state machine's state (None: no mission)
    at_base: bool


class RobotWorker:
    """Robot ``spec.index`` of the team, driven by the mission a step at a time."""

    def __init__(self, spec: WorkerSpec) -> None:
        from minequad.db.keys import load
        from minequad.db.node import DatabaseNode
        from minequad.exploration.mission import Trace
        from minequad.runtime import Bus, Executor
        from minequad.stack.robot import build_robot, sim_backend
        from minequad.team.lockstep import MirrorBackend
        from minequad.team.mission import deployments
        from minequad.team.network import node_config

        self.spec = spec
        cfg, names = spec.cfg, list(spec.world.names)
        self.name = name = names[spec.index]
        self.mine = spec.world.load_mine()
        self.backend = sim_backend(cfg, names, self.mine, spec.world.terrain, radio=True, cls=MirrorBackend,
                                   sensors_for=[name])
        self.deployment = deployments(cfg, len(names))[spec.index]
        dc = node_config(name, Path(spec.out), cfg.database.network)
        if spec.bind is not None:  # "ray": this node's IP, where the other nodes of the cluster reach it
            bind = spec.bind
            if bind == "ray":
                import ray

                bind = f"tcp://{ray.util.get_node_ip_address()}:0"
            dc = dc.model_copy(update={"server": dc.server.model_copy(update={"bind": bind})})
        keys, ring = load(Path(dc.resolved_keys_dir()), name)
        self.db = DatabaseNode(dc, keys, ring).start()
        try:
            self.backend.subscribe(name, "link", self.db.on_link)  # before the stack's: the same order
            bus, self.executor = Bus(), Executor(self.backend)
            dep = self.deployment
            self.nodes = build_robot(self.backend, name, cfg, bus, self.executor,
                                     time_limit_s=dep.time_limit_s, turns=list(dep.turns), db=self.db.db,
                                     go_at=cfg.mission.go_at_s + dep.start_delay_s, radio=True,
                                     stagger_s=0.01 * spec.index)
        except BaseException:
            self.db.close()
            self.backend.close()
            raise
        self.trace = Trace()
        self.t = self.backend.clock.now()
        self._sample_at = self.t + cfg.mission.sample_s
        self.cpu_s = 0.0
        self.closed = False

    # ------------------------------------------------------------------ the mission's calls
    def endpoint(self) -> str:
        return self.db.server.endpoint

    def connect(self, endpoints: dict[str, str]) -> None:
        """Channels to the peers (their servers are bound by now)."""
        from minequad.team.network import peers_of

        for p in peers_of(self.name, list(self.spec.world.names), self.spec.cfg.database.network):
            self.db.add_peer(p, endpoints[p])

    def times(self) -> list[float]:
        return self.backend.requested(self.t + self.spec.step_s)

    def step(self, t_end: float, frames: list, links: list) -> StepReply:
        """Run the robot's stack over (now, ``t_end``] on the world's ``frames`` and radio ``links``."""
        c0 = time.process_time()
        self.backend.feed(frames, {self.name: links})
        r = self.nodes
        loop.advance(self.executor, [r], self.t, t_end)
        self.t = t_end
        if t_end >= self._sample_at - 1e-9:
            self.trace.sample(r, t_end)
            self._sample_at += self.spec.cfg.mission.sample_s
        out = StepReply(self.backend.take_commands(), self.backend.requested(t_end + self.spec.step_s),
                        None if r.sm is None else r.sm.state.value, r.at_base())
        self.cpu_s += time.process_time() - c0
        return out

    def cpu(self) -> dict[str, float]:
        """CPU seconds so far: ``total`` (this robot's steps and syncs), and by part: measuring each
        stream (``sensor:*``), each node's ticks (``node:*``) and the work of each stream's
        subscribers (``sensor:on:*``, e.g. the mapper on every sweep)."""
        out = {f"sensor:{k}": v for k, v in self.backend.stats.items()}
        out.update({f"node:{k}": v for k, v in self.executor.cpu_s.items()})
        return {"total": self.cpu_s, **out}

    def db_tick(self, now: float) -> None:
        c0 = time.process_time()
        self.db.tick(now)
        self.cpu_s += time.process_time() - c0

    def flush(self, now: float) -> None:
        """The end of a run: what the writers hold goes into the store, and the trace gets its last
        sample (a run that ends between two)."""
        self.nodes.flush(now)
        if not self.trace.t or self.trace.t[-1] < now - 1e-9:
            self.trace.sample(self.nodes, now)

    def report(self, sim_s: float, wall_s: float) -> dict:
        """This robot's part of the team report (see :func:`minequad.team.mission.report`)."""
        import numpy as np

        from minequad.exploration import mission as mi
        from minequad.team.mission import sync_bytes

        n = self.nodes
        rep = mi.report(n, self.trace, self.mine, self.spec.cfg, sim_s, wall_s, self.cpu_s)
        written = {**n.written(), "bytes": n.map_writer.bytes + n.status_writer.bytes + n.report_writer.bytes
                   + (n.exploration_writer.bytes if n.exploration_writer else 0)}
        cpu = self.cpu()
        return {"rep": rep, "written": written, "sync": sync_bytes(self.db), "go_at_s": n.go_at,
                "path": np.array(self.trace.true, float).reshape(-1, 4)[:, :3], "cpu_s": cpu.pop("total"),
                "cpu_by_part": cpu}

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.nodes.close()
            self.db.close()
            self.backend.close()


class RobotGroup:
    """The robot workers that share one process (``--workers`` fewer than robots), called by name."""

    def __init__(self, specs: list[WorkerSpec]) -> None:
        self.robots: dict[str, RobotWorker] = {}
        try:
            for spec in specs:
                w = RobotWorker(spec)
                self.robots[w.name] = w
        except BaseException:
            self.close()
            raise

    def each(self, method: str, calls: dict[str, tuple]) -> dict[str, Any]:
        """``method(*args)`` of each robot named in ``calls``, one after the other."""
        return {name: getattr(self.robots[name], method)(*args) for name, args in calls.items()}

    def close(self) -> None:
        for w in self.robots.values():
            w.close()


# ---------------------------------------------------------------------- hosts
class WorkerError(RuntimeError):
    """A worker's call raised: its traceback as the message."""


class InProcess:
    """The worker in this process: a call runs when submitted."""

    def __init__(self, cls: type, *args: Any) -> None:
        self.obj = cls(*args)
        self._result: Any = None

    def submit(self, method: str, *args: Any) -> None:
        self._result = getattr(self.obj, method)(*args)

    def result(self) -> Any:
        return self._result

    def call(self, method: str, *args: Any) -> Any:
        self.submit(method, *args)
        return self.result()

    def close(self) -> None:
        self.obj.close()


def _serve(conn: Any, cls: type, args: tuple) -> None:
    """A worker process: build ``cls(*args)``, then answer method calls until told to close."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the mission's: it stops, then closes us
    os.environ.setdefault("MUJOCO_GL", "egl")
    logging.basicConfig(level=logging.WARNING)
    try:
        obj = cls(*args)
    except BaseException as e:
        conn.send(("user" if isinstance(e, UserError) else "err", _describe(e)))
        return
    conn.send(("ok", None))
    while True:
        try:
            method, margs = conn.recv()
        except EOFError:  # the mission is gone: close what we hold
            obj.close()
            return
        try:
            out = getattr(obj, method)(*margs)
            conn.send(("ok", out))
        except BaseException as e:
            conn.send(("user" if isinstance(e, UserError) else "err", _describe(e)))
        if method == "close":
            return


def _describe(e: BaseException) -> str:
    return str(e) if isinstance(e, UserError) else "".join(traceback.format_exception(e))


class Subprocess:
    """The worker in a spawned process of its own (spawn, not fork: MuJoCo's GL context, torch and
    ZeroMQ threads do not survive a fork); calls go over a pipe."""

    def __init__(self, cls: type, *args: Any, name: str = "worker") -> None:
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_serve, args=(child, cls, args), name=name, daemon=True)
        self.proc.start()
        child.close()
        self.name = name
        self.result()  # built, or its error

    def submit(self, method: str, *args: Any) -> None:
        self.conn.send((method, args))

    def result(self) -> Any:
        try:
            tag, value = self.conn.recv()
        except EOFError:
            code = self.proc.exitcode
            raise WorkerError(f"{self.name}: the worker process died (exit code {code})") from None
        if tag == "user":
            raise UserError(value)
        if tag == "err":
            raise WorkerError(f"{self.name}:\n{value}")
        return value

    def call(self, method: str, *args: Any) -> Any:
        self.submit(method, *args)
        return self.result()

    def close(self) -> None:
        if self.proc.is_alive():
            try:
                self.call("close")
            except (WorkerError, OSError, EOFError):
                pass
        self.proc.join(timeout=30)
        if self.proc.is_alive():
            self.proc.terminate()
        self.conn.close()


class RayActor:
    """The worker as a Ray actor (one CPU) on the cluster ``ray.init`` joined."""

    def __init__(self, cls: type, *args: Any, name: str = "worker") -> None:
        import ray

        self._ray = ray
        self.actor = ray.remote(num_cpus=1)(cls).remote(*args)
        self.name = name
        self._ref: Any = None

    def submit(self, method: str, *args: Any) -> None:
        self._ref = getattr(self.actor, method).remote(*args)

    def result(self) -> Any:
        try:
            return self._ray.get(self._ref)
        except self._ray.exceptions.RayTaskError as e:
            cause = e.cause if hasattr(e, "cause") else None
            if isinstance(cause, UserError):
                raise UserError(str(cause)) from None
            raise WorkerError(f"{self.name}:\n{e}") from None

    def call(self, method: str, *args: Any) -> Any:
        self.submit(method, *args)
        return self.result()

    def close(self) -> None:
        try:
            self.call("close")
        finally:
            self._ray.kill(self.actor)


def ray_init(address: str) -> str:
    """Join the Ray cluster at ``address`` (``auto``: the one this machine belongs to; ``local``: start
    one here); the address databases bind on (this node's IP, so peers on other nodes reach it)."""
    try:
        import ray
    except ImportError:
        raise UserError("--ray: Ray is not installed (pip install 'minequad[cluster]')") from None
    if not ray.is_initialized():
        try:
            ray.init(address=None if address == "local" else address, include_dashboard=False,
                     log_to_driver=False, configure_logging=False)
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise UserError(f"--ray {address}: cannot join a Ray cluster there ({str(e)[:160]})") from None
    return ray.util.get_node_ip_address()
