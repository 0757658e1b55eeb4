"""RobotStack: one robot's whole stack on any Backend, as one process (paper Sec. II-B).

On a backend that can actuate (SimBackend) it is the single-robot mission of
:func:`minequad.exploration.mission.assemble`: mapping, terrain planner + controller, exploration. On
one that cannot (HardwareBackend: the Vision 60 mainboard protocol is not public) it runs
perception-only: the mapper, artifact detection and the database writers, and says so in its status
rows and operator telemetry. Either way:

- artifact detection (``minequad.artifacts.ArtifactNode``) when enabled, importable and its checkpoint
  exists; otherwise a log line says which of these is missing;
- the database writers of :mod:`minequad.team.writers` into the stack's own SQLite store (the robot's
  table), forwarded by :class:`~minequad.stack.forward.Forwarder` to the robot's database server;
- the operator link (:class:`StackOperatorNode`) on its TCP port, for the basestation's commands.

Everything runs on one Executor on the backend's clock (a WallClock on hardware).
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
from pathlib import Path
from typing import Any

from minequad.db.store import Database
from minequad.db.translators import MissionStatus, Translators
from minequad.exploration import mission as mi
from minequad.messages import Pose
from minequad.operator.node import OperatorNode
from minequad.runtime import Bus, Executor, Node
from minequad.stack.config import StackConfig
from minequad.team.writers import MapWriter, ReportWriter, StatusWriter

log = logging.getLogger(__name__)

ARTIFACT_STREAMS = ["stereo", "thermal", "bluetooth"]
PERCEPTION_ONLY = "PERCEPTION_ONLY"


def actuation_of(backend: Any, robot: str) -> tuple[bool, str]:
    """Whether ``backend`` can move ``robot`` and, if not, why (the driver's own message)."""
    from minequad.errors import UserError

    try:
        backend.state(robot)
    except UserError as e:  # HardwareBackend: DriverMissing ("state: Vision 60 mainboard: no driver; ...")
        msg = str(e)
        return False, msg[len("state: "):] if msg.startswith("state: ") else msg
    return True, ""


def sensor_extrinsics(backend: Any, robot: str) -> dict[str, Pose]:
    """Body-from-sensor poses: the hardware config's, or the simulated robot's sites."""
    return backend.extrinsics(robot)


def artifact_module(cfg: StackConfig) -> tuple[Any | None, Any | None, str]:
    """(ArtifactNode class, its config, note): the node only when enabled, importable, checkpointed."""
    if not cfg.artifacts:
        return None, None, "artifacts: off (artifacts: false)"
    try:
        found = importlib.util.find_spec("minequad.artifacts.node") is not None
    except ModuleNotFoundError:
        found = False
    if not found:
        return None, None, "artifacts: off (minequad.artifacts.node is not installed)"
    try:
        node_mod = importlib.import_module("minequad.artifacts.node")
        conf_mod = importlib.import_module("minequad.artifacts.config")
        node_cls, conf_cls = node_mod.ArtifactNode, conf_mod.ArtifactsConfig
    except (ImportError, AttributeError) as e:
        return None, None, f"artifacts: off (minequad.artifacts cannot be imported: {e})"
    import pydantic

    try:
        acfg = conf_cls.model_validate(cfg.artifacts_config)
    except pydantic.ValidationError as e:
        from minequad.errors import UserError

        err = e.errors()[0]
        field = ".".join(str(x) for x in err["loc"])
        raise UserError(f"artifacts_config.{field}: {err['msg']}") from None
    ckpt = Path(acfg.segmenter.checkpoint)
    if not ckpt.exists():
        return None, None, f"artifacts: off (no segmentation checkpoint at {ckpt})"
    return node_cls, acfg, f"artifacts: on ({ckpt.name})"


class PerceptionStatusWriter(Node):
    """The status monitor's row on a robot the stack cannot move: no mission state machine runs and the
    mainboard's mode is unknown, so only a ``mission`` row says so (with the keyframes mapped)."""

    name = "status_writer"

    def __init__(self, stack: RobotStack, rate_hz: float, reason: str) -> None:
        self.s, self.rate_hz, self.reason = stack, rate_hz, reason
        self.rows = 0
        self.bytes = 0

    def tick(self, now: float) -> None:
        s = self.s
        kf = len(s.mapper.mapper.keyframes) if s.mapper is not None else 0
        ms = MissionStatus(float(now), PERCEPTION_ONLY, f"perception only: {self.reason}",
                           float(now - s.t0), 0.0, [], [], kf)
        row = s.translators.write(s.db, ms, "mission", stamp=now)
        self.rows += 1
        self.bytes += len(row.data)


class StackOperatorNode(OperatorNode):
    """The operator link with the stack's own report in telemetry: whether the robot can be moved (and
    why not), and which subsystems run in this process."""

    def __init__(self, *args: Any, stack: RobotStack, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.stack = stack

    def no_mission_reason(self) -> str:
        if not self.stack.actuation:
            return f"this robot runs perception only: {self.stack.actuation_reason}"
        return super().no_mission_reason()

    def telemetry(self, now: float) -> dict:
        out = super().telemetry(now)
        s = self.stack
        if not s.actuation:
            out.update(state=PERCEPTION_ONLY, label=f"perception only: {s.actuation_reason}")
        out["stack"] = s.summary()
        return out


class RobotStack:
    """One robot's nodes on ``backend`` (see the module docstring); :meth:`close` flushes and closes."""

    def __init__(self, backend: Any, cfg: StackConfig | None = None, mine: Any = None,
                 db_path: Path | None = None, keys_dir: Path | None = None) -> None:
        self.cfg = cfg = cfg or StackConfig()
        self.backend = be = backend
        if cfg.robot not in be.robots():
            from minequad.errors import UserError

            raise UserError(f"robot: {cfg.robot!r} is not on the backend (robots: {', '.join(be.robots())})")
        self.robot = name = cfg.robot
        self.bus = Bus()
        self.executor = Executor(be)
        self.t0 = be.clock.now()
        self.actuation, self.actuation_reason = actuation_of(be, name)
        self.extrinsics = sensor_extrinsics(be, name)
        self.mission: mi.Mission | None = None
        self.mapper: Any = None
        self.notes: list[str] = []
        self.artifacts: Any = None
        self.forwarder: Any = None
        self.operator: StackOperatorNode | None = None
        self.db: Database | None = None
        self.closed = False
        try:
            self._assemble(mine, db_path, keys_dir)
        except BaseException:
            self.close(close_backend=False)
            raise

    def _assemble(self, mine: Any, db_path: Path | None, keys_dir: Path | None) -> None:
        cfg, be, name, ex, t0 = self.cfg, self.backend, self.robot, self.executor, self.t0
        if self.actuation:
            self.mission = m = mi.assemble(be, cfg.time_limit_s, list(cfg.turns), cfg.mission, mine,
                                           robot_name=name, bus=self.bus, executor=ex)
            self.mapper = m.mapper
            self.notes.append("mobility: planner, controller, exploration")
        else:
            self.notes.append(f"mobility: off, perception only ({self.actuation_reason})")
            log.warning("%s: perception only: %s", name, self.actuation_reason)
            if cfg.mission.mapping:
                from minequad.mapping.node import MappingNode

                lidar = self.extrinsics["lidar"].matrix()
                self.mapper = MappingNode(be, name, self.bus, cfg.mission.mapper, lidar)
        on = self.mapper is not None
        self.notes.append("mapping: on" if on else "mapping: off (mission.mapping: false)")
        node_cls, acfg, note = artifact_module(cfg)
        self.notes.append(note)
        log.info("%s: %s", name, note)
        if node_cls is not None:
            self.artifacts = node_cls(be, name, self.bus, acfg)
            ex.add(self.artifacts, start=t0 + 0.13)
        # The robot's own table in the stack's store, and the writers that fill it.
        st = cfg.store
        path = Path(db_path) if db_path is not None else Path(st.path.format(robot=name))
        self.db = db = Database(path, name, st.basestation, st.synchronous)
        self.translators = tr = Translators(st.features)
        self.map_writer = MapWriter(self.bus, name, db, tr, cfg.writers.pose_graph_period_s)
        self.report_writer = ReportWriter(self.bus, name, db, tr)
        if self.mission is not None:
            self.status_writer: Node = StatusWriter(self.mission, name, db, tr, cfg.writers.status_rate_hz)
        else:
            rate = cfg.writers.status_rate_hz
            self.status_writer = PerceptionStatusWriter(self, rate, self.actuation_reason)
        ex.add(self.status_writer, start=t0 + 0.5)
        ex.add(self.map_writer, start=t0 + 0.51)
        if st.server is not None:
            from minequad.stack.forward import Forwarder

            keys = Path(keys_dir) if keys_dir is not None else Path(st.keys_dir.format(robot=name))
            self.forwarder = Forwarder(db, st, keys)
            ex.add(self.forwarder, start=t0 + 0.52)
            self.notes.append(f"database: {path} -> {st.server}")
        else:
            self.notes.append(f"database: {path} (local only: store.server not set)")
        m = self.mission
        self.operator = StackOperatorNode(
            name, m.sm if m else None, self.bus, cfg.operator,
            backend=be if self.actuation else None, exploration=m.node if m else None, stack=self,
        )
        ex.add(self.operator, start=t0 + 0.14)

    # ------------------------------------------------------------------ running
    def go(self, now: float | None = None) -> bool:
        """The mission's go (what the operator's ``go`` does), e.g. for ``auto_go_s``."""
        if self.mission is None:
            return False
        now = self.backend.clock.now() if now is None else now
        ok = self.mission.sm.go(now)
        if ok:
            self.mission.node.event(now, "stack: go")
        return ok

    def summary(self) -> dict:
        """What runs and what it has written (telemetry, the CLI's last line)."""
        out: dict[str, Any] = {
            "actuation": {"available": self.actuation, "reason": self.actuation_reason or None},
            "mapping": self.mapper is not None,
            "artifacts": self.artifacts is not None,
            "notes": list(self.notes),
        }
        if self.mapper is not None:
            out["keyframes"] = len(self.mapper.mapper.keyframes)
        if self.db is not None and not self.closed:
            out["rows"] = len(self.db)
            mw, rw = self.map_writer, self.report_writer
            out["written"] = {"keyframe": mw.keyframes, "pose_graph": mw.pose_graphs,
                              "status": self.status_writer.rows, "artifact": rw.artifacts,
                              "bluetooth": rw.bluetooth}
        if self.forwarder is not None:
            f = self.forwarder
            out["forwarded"] = {"server": self.cfg.store.server, "up": f.up, "rows_sent": f.rows_sent,
                                "acked_seq": f.acked_seq}
        if self.mission is not None:
            out["state"] = self.mission.sm.state.value
        return out

    def flush(self) -> None:
        """What the writers hold goes into the store, and the store to the server."""
        now = self.backend.clock.now()
        if self.db is not None and not self.closed:
            self.map_writer.flush(now)
            if self.forwarder is not None:
                self.forwarder.push()

    def close(self, close_backend: bool = True) -> None:
        if self.closed:
            return
        try:
            if self.db is not None:
                self.flush()
        finally:
            for n in (self.operator, self.artifacts, self.forwarder):
                if n is not None and hasattr(n, "close"):
                    n.close()
            if self.db is not None:
                self.db.close()
            self.closed = True
            if close_backend:
                self.backend.close()


def sim_backend(cfg: StackConfig, mine_dir: Path | None = None, terrain: str | None = None,
                artifacts: bool = False) -> tuple[Any, Any]:
    """A SimBackend with one robot named ``cfg.robot`` in a mine (or on a test terrain), streaming what the
    stack reads. Returns (backend, mine or None)."""
    from minequad.backends.sim import SimBackend, SimBackendConfig
    from minequad.robot.world import RobotSpec, World

    streams = [*mi.STREAMS, *(ARTIFACT_STREAMS if artifacts else [])]
    bcfg = SimBackendConfig(seed=cfg.sim.seed).only(sorted(set(streams)))
    spec = [RobotSpec(cfg.robot, cfg.sim.fidelity, seed=cfg.sim.seed)]
    if mine_dir is not None:
        from minequad.backends.tiles import tile_render_meshes
        from minequad.robot.arena import load_mine_arena
        from minequad.worlds import load_mine

        mine = load_mine(Path(mine_dir))
        arena = load_mine_arena(Path(mine_dir))
        if bcfg.render_tile_m > 0:
            tile_render_meshes(arena.mjcf_root, bcfg.render_tile_m)
        return SimBackend(World(arena, spec), bcfg, mine), mine
    from minequad.robot.arena import make_terrain

    return SimBackend(World(make_terrain(terrain or "flat", cfg.sim.seed), spec), bcfg), None


def artifacts_will_run(cfg: StackConfig) -> bool:
    return artifact_module(cfg)[0] is not None
