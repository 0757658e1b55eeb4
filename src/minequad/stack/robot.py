"""The composition root: one robot's nodes on any Backend, on a given Bus and Executor.

:func:`build_robot` is the one place a robot is wired. What it builds follows the backend's
:class:`~minequad.backend.Capabilities` and the run config (:class:`minequad.runconfig.RunConfig`):

- mobility when the backend can actuate: the terrain planner (10 Hz) and controller (50 Hz), the
  exploration node (every sweep) and its state machine; otherwise the robot runs perception only;
- the atlas mapper (``mission.mapping``), started from the backend's initial pose where it has one;
- artifact detection (``artifacts.enabled``, with its checkpoint);
- the writers into the robot's own database table, when a store is given;
- the operator link (``operator.enabled``), gated by the simulated radio when asked.

Every node declares the backend streams it reads (``Node.streams``) and when it first runs
(``Node.start_offset_s``); :func:`needed_streams` is what a simulator must switch on for them. The
callers are thin: ``minequad explore`` is one robot without a database, ``minequad team`` N robots plus
their database nodes and the basestation, ``minequad stack run`` one robot plus its store and the
forwarder to the robot's database server. :func:`minequad.stack.loop.run` is the one run loop.
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from minequad.backend import Backend, Capabilities
from minequad.db.store import Database
from minequad.db.translators import MissionStatus, Translators
from minequad.db.writers import ExplorationWriter, MapWriter, ReportWriter, StatusWriter
from minequad.errors import UserError
from minequad.exploration.state_machine import State, StateMachine
from minequad.messages import Mode, Pose, RobotState
from minequad.operator.node import LinkGate, OperatorNode
from minequad.runconfig import RunConfig
from minequad.runtime import Bus, Executor, Node

if TYPE_CHECKING:  # the node classes pull in numba, GTSAM and torch: imported where they are built
    from minequad.artifacts.node import ArtifactNode
    from minequad.exploration.node import ExplorationNode, MapperLink
    from minequad.mapping.node import MappingNode
    from minequad.planning.node import ControllerNode, PlannerNode

log = logging.getLogger(__name__)

PERCEPTION_ONLY = "PERCEPTION_ONLY"
OPTIONAL_STREAMS = frozenset({"thermal"})  # a node that reads them runs without them


def artifact_node_class(cfg: RunConfig) -> tuple[Any | None, str]:
    """(ArtifactNode, note): the node only when enabled, importable and its checkpoint exists."""
    if not cfg.artifacts.enabled:
        return None, "artifacts: off (artifacts.enabled: false)"
    try:
        cls = importlib.import_module("minequad.artifacts.node").ArtifactNode
    except (ImportError, AttributeError) as e:
        return None, f"artifacts: off (minequad.artifacts cannot be imported: {e})"
    ckpt = Path(cfg.artifacts.segmenter.checkpoint)
    if not ckpt.exists():
        return None, f"artifacts: off (no segmentation checkpoint at {ckpt})"
    return cls, f"artifacts: on ({ckpt.name})"


def needed_streams(cfg: RunConfig, actuation: bool = True, radio: bool = False) -> list[str]:
    """The backend streams the nodes :func:`build_robot` makes for ``cfg`` read (``radio``: the
    database and operator link are gated by the simulated radio, so ``link`` too)."""
    from minequad.exploration.node import ExplorationNode
    from minequad.mapping.node import MappingNode
    from minequad.planning.node import PlannerNode

    out: set[str] = set()
    if actuation:
        out |= {*PlannerNode.streams, *ExplorationNode.streams}
    if cfg.mission.mapping:
        out |= {s for s in MappingNode.streams if s != "odom" or cfg.mission.mapper.odometry != "none"}
    if cfg.artifacts.enabled:
        cls, _ = artifact_node_class(cfg)
        if cls is not None:
            out |= set(cls.streams)
    if radio:
        out.add("link")
    return sorted(out)


def sim_sensors(cfg: RunConfig, radio: bool = False) -> Any:
    """The simulated sensors of a run: ``cfg.sim`` with what :func:`build_robot`'s nodes read switched on.
    With artifacts on, stereo depth is matched at the network's input size (its only reader; a quarter
    of the full-size SGBM time) unless ``sim.stereo.depth_size`` is set."""
    # the Boson is optional to the artifact node (it runs the RGB-only model without it): switched off
    # in the config, it stays off
    streams = [s for s in needed_streams(cfg, radio=radio)
               if s not in OPTIONAL_STREAMS or cfg.sim.stream_config(s).enabled]
    sensors = cfg.sim.only(streams)
    if cfg.artifacts.enabled and sensors.stereo.depth_size is None:
        sensors.stereo.depth_size = cfg.artifacts.segmenter.size
    return sensors


def sim_backend(cfg: RunConfig, names: list[str], mine: Any = None, terrain: str | None = None,
                radio: bool = False, streams: list[str] | None = None, cls: Any = None, **kw: Any) -> Any:
    """The SimBackend of a run: robots ``names`` (seeded ``sim.seed`` + their index) in a loaded
    ``mine`` (or on a test terrain), streaming :func:`sim_sensors` (or only ``streams``). ``cls`` (a
    SimBackend subclass) and ``kw`` go to its constructor."""
    from minequad.backends.sim import SimBackend
    from minequad.robot.arena import make_terrain
    from minequad.robot.world import RobotSpec, World

    cls = cls or SimBackend
    sensors = sim_sensors(cfg, radio) if streams is None else cfg.sim.only(streams)
    specs = [RobotSpec(n, cfg.sim.fidelity, seed=cfg.sim.seed + i) for i, n in enumerate(names)]
    if mine is not None:
        return cls.in_mine(mine, specs, sensors, cfg.robot, **kw)
    return cls(World(make_terrain(terrain or "flat", cfg.sim.seed), specs, cfg.robot), sensors, **kw)


@dataclass
class RobotNodes:
    """One robot's nodes (what a run measures of it, against ground truth, is the harness's)."""

    name: str
    backend: Backend
    bus: Bus
    executor: Executor
    cfg: RunConfig
    capabilities: Capabilities
    extrinsics: dict[str, Pose]
    t0: float
    sm: StateMachine | None = None
    planner: PlannerNode | None = None
    controller: ControllerNode | None = None
    exploration: ExplorationNode | None = None
    mapper: MappingNode | None = None
    mapper_link: MapperLink | None = None
    artifacts: ArtifactNode | None = None
    operator: OperatorNode | None = None
    db: Database | None = None
    translators: Translators | None = None
    map_writer: MapWriter | None = None
    status_writer: StatusWriter | None = None
    report_writer: ReportWriter | None = None
    exploration_writer: ExplorationWriter | None = None
    go_at: float | None = None  # the run loop gives the operator's go then (None: wait for one)
    go_given: bool = False  # the run loop gave it
    notes: list[str] = field(default_factory=list)
    # what the caller adds around the nodes reports itself here too (the stack's forwarder)
    reporters: list[Callable[[], dict]] = field(default_factory=list)
    closed: bool = False

    @property
    def actuation(self) -> bool:
        return self.capabilities.actuation

    def go(self, now: float, source: str = "operator") -> bool:
        """The mission's go; False on a robot without a mission or not in START."""
        if self.sm is None or not self.sm.go(now):
            return False
        self.exploration.event(now, f"{source}: go")
        return True

    def pose_estimate(self) -> Pose:
        """The robot's own estimate of where it is: the mapper's, or odometry's while it has none."""
        link, ex = self.mapper_link, self.exploration
        if link is not None and link.pose is not None:
            return link.pose
        if ex is not None and ex.body is not None:
            return ex.body
        return Pose(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))

    def status(self, now: float) -> list[tuple[Any, str]]:
        """The status rows: RobotState + MissionStatus, or on a perception-only robot (no state machine,
        the mainboard's mode unknown) a MissionStatus saying so."""
        if not self.actuation:
            kf = len(self.mapper.mapper.keyframes) if self.mapper is not None else 0
            reason = self.capabilities.actuation_reason
            ms = MissionStatus(float(now), PERCEPTION_ONLY, f"perception only: {reason}",
                               float(now - self.t0), 0.0, [], [], kf)
            return [(ms, "mission")]
        st = self.backend.state(self.name)
        rs = RobotState(float(now), self.pose_estimate(), st.mode, bool(st.fallen), st.twist, st.battery_v)
        sm, ex = self.sm, self.exploration
        kf = self.mapper_link.graph.number_of_nodes() if self.mapper_link is not None else 0
        ms = MissionStatus(float(now), sm.state.value, ex.state_label, float(sm.elapsed(now)),
                           float(sm.time_limit), list(ex.explorer.queue), list(ex.explorer.taken), kf)
        return [(rs, "status"), (ms, "mission")]

    def at_base(self) -> bool:
        return self.sm is not None and self.sm.state is State.ATBASE

    def summary(self) -> dict:
        """What runs and what it has written (operator telemetry, the stack CLI's last line)."""
        out: dict[str, Any] = {
            "actuation": {"available": self.actuation, "reason": self.capabilities.actuation_reason or None},
            "mapping": self.mapper is not None,
            "artifacts": self.artifacts is not None,
            "notes": list(self.notes),
        }
        if self.mapper is not None:
            out["keyframes"] = len(self.mapper.mapper.keyframes)
        if self.db is not None and not self.closed:
            out["rows"] = len(self.db)
            out["written"] = self.written()
        if self.sm is not None:
            out["state"] = self.sm.state.value
        for report in self.reporters:
            out.update(report())
        return out

    def written(self) -> dict[str, int]:
        """Rows each writer has put into the store, by feature."""
        mw, rw, ew = self.map_writer, self.report_writer, self.exploration_writer
        return {"keyframe": mw.keyframes, "pose_graph": mw.pose_graphs, "status": self.status_writer.rows,
                "artifact": rw.artifacts, "bluetooth": rw.bluetooth, "exploration": ew.rows if ew else 0}

    def flush(self, now: float) -> None:
        """What the writers hold goes into the store."""
        if self.map_writer is not None and not self.closed:
            self.map_writer.flush(now)
            if self.exploration_writer is not None:
                self.exploration_writer.flush(now)

    def close(self) -> None:
        """Stop the nodes that hold threads or sockets (the store and backend belong to the caller)."""
        if self.closed:
            return
        self.closed = True
        for n in (self.operator, self.artifacts):
            if n is not None and hasattr(n, "close"):
                n.close()


class RobotOperatorNode(OperatorNode):
    """The operator link, with what this robot runs in its telemetry, and on a robot that cannot move,
    mission commands refused saying why."""

    def __init__(self, robot: RobotNodes, **kw: Any) -> None:
        super().__init__(robot.name, robot.sm, robot.bus, robot.cfg.operator, **kw)
        self.robot_nodes = robot

    def no_mission_reason(self) -> str:
        r = self.robot_nodes
        if not r.actuation:
            return f"this robot runs perception only: {r.capabilities.actuation_reason}"
        return super().no_mission_reason()

    def telemetry(self, now: float) -> dict:
        out = super().telemetry(now)
        r = self.robot_nodes
        if not r.actuation:
            out.update(state=PERCEPTION_ONLY, label=f"perception only: {r.capabilities.actuation_reason}")
        out["stack"] = r.summary()
        return out


def no_tof_planner(backend: Backend, name: str, r: RobotNodes, cfg: RunConfig) -> Any:
    """The planner config, with ``blind_radius`` widened to the LiDAR's ground blind zone on a backend
    without the ToF cameras (the robot while the pico flexx has no driver): only ToF sees the ground
    near the feet, and unknown ground all round would leave no first step to take."""
    from minequad.planning.cspace import lidar_blind_radius

    pc = cfg.mission.planner
    if {"tof_left", "tof_right"} & r.capabilities.streams or "lidar" not in r.capabilities.streams:
        return pc
    mount = r.extrinsics["lidar"]
    lowest = float(np.min(backend.beam_geometry(name).elevations))
    need = lidar_blind_radius(cfg.robot.gait.stand_height + float(mount.position[2]), lowest) + pc.cell
    if need <= pc.blind_radius or not np.isfinite(need):
        return pc
    r.notes.append(f"planner: no ToF cameras: blind_radius {need:.2f} m (the LiDAR's ground blind zone)")
    return pc.model_copy(update={"blind_radius": round(need, 2)})


class MapperOdometry:
    """The planner's and the explorer's odometry from the mapper, on a backend with no ``odom`` stream
    (the robot while it has no T265): the body pose is the mapper's pose of each sweep (world from
    LiDAR at the sweep start) times the LiDAR mount's inverse, stamped at that sweep's first column.
    It subscribes to the LiDAR before the mapper does, so it has seen a sweep's stamp when the pose
    of that sweep is published."""

    def __init__(self, backend: Backend, bus: Bus, robot: str, lidar_mount: Pose, sinks: list[Any]) -> None:
        from minequad import topics
        from minequad.planning import cloud

        self._compose, self._lidar_inv = cloud.compose, cloud.inverse(lidar_mount)
        self.sinks = sinks
        self.sweep_start: float | None = None
        backend.subscribe(robot, "lidar", self._on_scan)
        bus.subscribe(topics.MAP_POSE.of(robot), self._on_pose)

    def _on_scan(self, scan: Any) -> None:
        self.sweep_start = float(scan.column_stamps[0])

    def _on_pose(self, pose: Pose) -> None:
        if self.sweep_start is None:
            return
        body = self._compose(pose, self._lidar_inv)
        for s in self.sinks:
            s.on_body(self.sweep_start, body)


def build_robot(
    backend: Backend,
    name: str,
    cfg: RunConfig,
    bus: Bus,
    executor: Executor,
    *,
    time_limit_s: float,
    turns: list[str],
    db: Database | None = None,
    go_at: float | None = None,
    radio: bool = False,
    strict: bool = True,
    stagger_s: float = 0.0,
) -> RobotNodes:
    """Wire robot ``name`` of ``backend`` (see the module docstring) and add its nodes to ``executor``.

    ``db``: the robot's store, filled by its writers (None: no writers). ``go_at``: when the run loop
    gives the go (None: the operator's). ``radio``: the operator link is gated by the simulated radio.
    ``strict``: artifact detection switched on but unavailable is a UserError (else a note and off).
    ``stagger_s``: added to the writers' start offsets, so a team's writers do not all fall on one
    instant.
    """
    if name not in backend.robots():
        raise UserError(f"robot: {name!r} is not on the backend (robots: {', '.join(backend.robots())})")
    caps = backend.capabilities(name)
    tr = Translators(cfg.database.store.features) if db is not None else None
    r = RobotNodes(name, backend, bus, executor, cfg, caps, backend.extrinsics(name), backend.clock.now(),
                   go_at=go_at)
    t0, m = r.t0, cfg.mission
    nodes: list[tuple[Node, float]] = []
    # Made in this order so that each stream's callbacks run in the same order on every backend.
    if caps.actuation:
        from minequad.planning.node import ControllerNode, PlannerNode

        r.planner = PlannerNode(backend, name, r.extrinsics, no_tof_planner(backend, name, r, cfg), bus)
        r.controller = ControllerNode(r.planner)
    odometry = None
    if caps.actuation and "odom" not in caps.streams and m.mapping:
        odometry = MapperOdometry(backend, bus, name, r.extrinsics["lidar"], [r.planner])
        r.notes.append("odometry: the mapper's (no odom stream on this backend)")
    elif caps.actuation and "odom" not in caps.streams:
        r.notes.append("odometry: none (no odom stream and mission.mapping: false): the robot will not move")
        log.warning("%s: no odometry: no odom stream and mapping off; the planner cannot run", name)
    if m.mapping:
        from minequad.mapping.node import MappingNode

        r.mapper = MappingNode(backend, name, bus, m.mapper)  # it starts at the backend's initial pose
        r.notes.append("mapping: on")
    else:
        r.notes.append("mapping: off (mission.mapping: false)")
    if caps.actuation:
        from minequad.exploration.node import ExplorationNode, MapperLink

        if r.mapper is not None:
            r.mapper_link = MapperLink(bus, name, backend.clock)
        r.sm = StateMachine(time_limit_s, turns, t0)
        team = None
        if db is not None and m.exploration.team_frontiers:
            from minequad.exploration.team import TeamLink

            team = TeamLink(db, name, tr, cfg.database.store.basestation)
        r.exploration = ExplorationNode(backend, name, r.extrinsics, r.sm, m.exploration, bus, r.mapper_link,
                                        team)
        if odometry is not None:
            odometry.sinks.append(r.exploration)
        nodes += [(r.planner, 0.0), (r.controller, 0.0), (r.exploration, 0.0)]
        r.notes.insert(0, "mobility: planner, controller, exploration")
    else:
        r.notes.insert(0, f"mobility: off, perception only ({caps.actuation_reason})")
        log.warning("%s: perception only: %s", name, caps.actuation_reason)
    cls, note = artifact_node_class(cfg)
    if cls is not None and not {"stereo", "bluetooth"} & caps.streams:
        cls, note = None, "artifacts: off (no stereo camera and no Bluetooth on this backend: nothing to see)"
    if cfg.artifacts.enabled and cls is None and strict:
        raise UserError(f"artifacts.enabled: true, but {note}")
    if cls is not None:
        r.artifacts = cls(backend, name, bus, cfg.artifacts)
        nodes.append((r.artifacts, 0.0))
        note = r.artifacts.note  # which model (RGB + IR or RGB only) and confidence it really runs
    r.notes.append(note)
    log.info("%s: %s", name, note)
    if db is not None:
        w = cfg.database.writers
        r.db, r.translators = db, tr
        r.map_writer = MapWriter(bus, name, db, r.translators, w.pose_graph_period_s)
        r.status_writer = StatusWriter(r.status, db, r.translators, w.status_rate_hz)
        r.report_writer = ReportWriter(bus, name, db, r.translators)
        nodes += [(r.status_writer, stagger_s), (r.map_writer, stagger_s)]
        if r.exploration is not None and {"frontier", "trail"} <= set(r.translators.features):
            r.exploration_writer = ExplorationWriter(bus, name, db, r.translators)
            nodes.append((r.exploration_writer, stagger_s))
    if cfg.operator.enabled:
        gate = LinkGate.from_backend(backend, name, cfg.operator.link_peer) if radio else None
        r.operator = RobotOperatorNode(r, backend=backend if caps.actuation else None, gate=gate,
                                       exploration=r.exploration)
        nodes.append((r.operator, 0.0))
    for node, extra in sorted(nodes, key=lambda ne: ne[0].start_offset_s + ne[1]):
        executor.add(node, start=t0 + node.start_offset_s + extra)
    if caps.actuation:
        backend.set_mode(name, Mode.STAND)
    return r

