"""One robot's whole stack on the simulator, end to end: explore a mine and come back.

SimBackend (LiDAR, IMU, both ToF, T265 at their default rates; cameras, thermal, segmentation,
Bluetooth and radio off: nothing in this single-robot stack reads them, and rendering them would take
the run below real time on this machine) -> MappingNode (minequad.mapping, every sweep) and
PlannerNode (10 Hz) +
ControllerNode (50 Hz) -> ExplorationNode (every sweep): detection, tracks, behaviours, state machine.
The operator's "go" comes at ``go_at_s``. Scoring against the mine's ground truth is in
:mod:`minequad.exploration.groundtruth`.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pydantic

from minequad.config import BaseConfig
from minequad.exploration import groundtruth as gt
from minequad.exploration.config import ExplorationConfig
from minequad.exploration.node import ExplorationNode, GatedBackend, MapperLink
from minequad.exploration.state_machine import State, StateMachine
from minequad.geometry import wrap_angle
from minequad.mapping.config import MapperConfig
from minequad.messages import Mode
from minequad.planning.config import PlannerConfig

log = logging.getLogger(__name__)

STREAMS = ["lidar", "imu", "tof_left", "tof_right", "odom"]


class MissionConfig(BaseConfig):
    exploration: ExplorationConfig = ExplorationConfig()
    planner: PlannerConfig = PlannerConfig()
    mapper: MapperConfig = MapperConfig()
    mapping: bool = pydantic.Field(True, description="run the atlas mapper every sweep")
    go_at_s: float = pydantic.Field(1.0, ge=0, description="the operator's go, after standing up")
    linger_s: float = pydantic.Field(1.0, ge=0, description="simulated on after arriving at base")
    sample_s: float = pydantic.Field(0.5, gt=0, description="trace and progress interval")
    record_scan_s: float = pydantic.Field(1.0, gt=0, description="scans, panorama, costmap into the .rrd")
    explored_range_m: float = pydantic.Field(
        30.0, gt=0, description="'explored': centreline this near, in sight"
    )
    success_radius_m: float = pydantic.Field(3.0, gt=0, description="returned to base: this near the start")


@dataclass
class MissionTrace:
    t: list[float] = field(default_factory=list)
    true: list[tuple[float, float, float, float]] = field(default_factory=list)  # x, y, z, yaw
    odom: list[tuple[float, float, float]] = field(default_factory=list)
    state: list[str] = field(default_factory=list)
    frontiers: list[list[float]] = field(default_factory=list)
    raw: list[list[float]] = field(default_factory=list)  # per-sweep candidates: the untracked baseline


@dataclass
class Mission:
    """The assembled stack (kept so tests can reach into it, e.g. to kill the mapper)."""

    backend: object
    executor: object
    planner: object
    controller: object
    mapper: object | None  # minequad.mapping.node.MappingNode
    mapper_link: MapperLink | None
    mapper_gate: GatedBackend | None
    node: ExplorationNode
    sm: StateMachine
    mine: object
    cfg: MissionConfig
    trace: MissionTrace = field(default_factory=MissionTrace)
    falls: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0  # process CPU time, every thread
    sim_s: float = 0.0


def build(
    mine_dir: Path,
    time_limit_s: float,
    turns: list[str],
    fidelity: str = "kinematic",
    seed: int = 0,
    cfg: MissionConfig | None = None,
) -> Mission:
    """The whole stack for one robot in a generated mine."""
    from minequad.backends.sim import SimBackend, SimBackendConfig
    from minequad.worlds import load_mine

    mine = load_mine(mine_dir)
    be = SimBackend.from_mine(mine_dir, fidelity=fidelity, config=SimBackendConfig(seed=seed).only(STREAMS))
    return assemble(be, time_limit_s, turns, cfg, mine)


def assemble(
    be, time_limit_s: float, turns: list[str], cfg: MissionConfig | None = None, mine=None,
    robot_name: str | None = None, bus=None, executor=None,
) -> Mission:
    """Planner, controller, mapper and exploration nodes on one robot of a SimBackend (the first unless
    ``robot_name``), on a new Bus and Executor unless given shared ones (a team in one process)."""
    from minequad.planning.node import ControllerNode, PlannerNode, extrinsics_from_robot
    from minequad.runtime import Bus, Executor

    cfg = cfg or MissionConfig()
    name = robot_name or be.robots()[0]
    robot = be.world.robot(name)
    ext = extrinsics_from_robot(robot, ("lidar", "tof_left", "tof_right", "t265"))
    bus = Bus() if bus is None else bus
    planner = PlannerNode(be, name, ext, cfg.planner, bus)
    controller = ControllerNode(planner)
    mapper = link = gate = None
    if cfg.mapping:
        from minequad.mapping.node import MappingNode

        gate = GatedBackend(be)
        mapper = MappingNode(gate, name, bus, cfg.mapper, robot.site_pose("lidar").matrix())
        link = MapperLink(bus, name, be.clock)
    sm = StateMachine(time_limit_s, turns, be.clock.now())
    node = ExplorationNode(be, name, ext, sm, cfg.exploration, bus, link)
    ex = Executor(be) if executor is None else executor
    t0 = be.clock.now()
    ex.add(planner, start=t0 + 0.105)
    ex.add(controller, start=t0 + 0.11)
    ex.add(node, start=t0 + 0.102)
    be.set_mode(name, Mode.STAND)
    return Mission(be, ex, planner, controller, mapper, link, gate, node, sm, mine, cfg)


def kill_mapper(m: Mission, reason: str = "killed") -> None:
    """Stop the mapping subsystem mid-run (as the launch manager would stop its process)."""
    if m.mapper_gate is not None and m.mapper_gate.alive:
        m.mapper_gate.alive = False
        m.node.event(m.backend.clock.now(), f"mapper {reason}")


def run(
    m: Mission,
    duration_s: float,
    progress: Callable[[float, Mission], None] | None = None,
    recorder: Recorder | None = None,
    on_sample: Callable[[float, Mission], None] | None = None,
    kill_mapper_at: float | None = None,
) -> None:
    """Simulate until ``duration_s`` or shortly after arriving at base (optionally killing the mapper)."""
    be, cfg = m.backend, m.cfg
    name = be.robots()[0]
    t = be.clock.now()
    end = t + duration_s
    arrived_at = None
    fallen = False
    w0, c0 = time.perf_counter(), time.process_time()
    if recorder is not None:
        recorder.start(m)
    while t < end - 1e-9:
        t = min(end, t + cfg.sample_s)
        if m.sm.state is State.START and t >= cfg.go_at_s > t - cfg.sample_s - 1e-9:
            m.executor.run_until(cfg.go_at_s)
            m.sm.go(cfg.go_at_s)
        if kill_mapper_at is not None and t - cfg.sample_s < kill_mapper_at <= t:
            m.executor.run_until(kill_mapper_at)
            kill_mapper(m)
        m.executor.run_until(t)
        st = be.state(name)
        if st.fallen and not fallen:
            m.falls += 1
        fallen = st.fallen
        trace_sample(m, t, st)
        if on_sample is not None:
            on_sample(t, m)
        if recorder is not None:
            recorder.sample(t, m)
        if progress is not None:
            progress(t, m)
        if m.sm.state is State.ATBASE:
            arrived_at = arrived_at if arrived_at is not None else t
            if t - arrived_at >= cfg.linger_s:
                break
    m.wall_s += time.perf_counter() - w0
    m.cpu_s += time.process_time() - c0
    m.sim_s = t


def trace_sample(m: Mission, t: float, st) -> None:
    """Append one sample of the robot's true and estimated pose, state and frontiers to its trace."""
    body = m.node.body
    tr = m.trace
    tr.t.append(t)
    tr.true.append((*map(float, st.pose.position), st.pose.yaw))
    tr.odom.append(
        (float(body.position[0]), float(body.position[1]), body.yaw)
        if body is not None
        else (np.nan, np.nan, np.nan)
    )
    tr.state.append(m.sm.state.value)
    tr.frontiers.append(list(m.node.frontiers_now))
    tr.raw.append(list(m.node.raw_now))


def report(m: Mission) -> dict:
    cfg = m.cfg
    tr = m.trace
    g = m.mine.graph()
    true = np.array(tr.true, float).reshape(-1, 4)
    t = np.array(tr.t)
    start = np.asarray(m.mine.meta["start"]["position"], float)
    dist = float(np.sum(np.linalg.norm(np.diff(true[:, :2], axis=0), axis=1))) if len(true) > 1 else 0.0
    explored = (
        gt.explored_length(g, m.backend.caster.mesh, true[:, :3], cfg.explored_range_m) if len(true) else 0.0
    )
    turn_min = np.radians(cfg.exploration.behaviour.turn_min_deg)
    explore_end = next(
        (tt for tt, s in zip(t, tr.state, strict=True) if s not in ("START", "EXPLORE", "STOP", "ESTOP")),
        np.inf,
    )
    passes = gt.junction_passes(g, t, true[:, :2], turn_min) if len(true) > 8 else []
    out_passes = [p for p in passes if p["t"] < explore_end]
    odom = np.array(tr.odom, float).reshape(-1, 3)
    tp, fp, fn = gt.branch_matches(g, out_passes, true[:, :2], true[:, 3], odom[:, 2], tr.frontiers)
    rtp, rfp, rfn = gt.branch_matches(g, out_passes, true[:, :2], true[:, 3], odom[:, 2], tr.raw)
    ok, asked = gt.turn_compliance(out_passes, m.sm.turns, turn_min)
    final = float(np.hypot(*(true[-1, :2] - start[:2]))) if len(true) else float("nan")
    ex = m.node.explorer
    mine_start = m.node.sm.started
    detected = [
        {
            "t": round(j.stamp, 2),
            "branches_deg": [round(float(np.degrees(b)), 1) for b in j.branches],
            "chosen_deg": None if j.chosen is None else round(float(np.degrees(j.chosen)), 1),
            "action": j.action,
        }
        for j in ex.junctions
    ]
    return {
        "mine": str(m.mine.path),
        "fidelity": getattr(m.backend.world.robot(m.backend.robots()[0]), "fidelity", ""),
        "sim_s": round(m.sim_s, 2),
        "wall_s": round(m.wall_s, 2),
        "rtf": round(m.sim_s / m.wall_s, 3) if m.wall_s > 0 else None,
        "cpu_s": round(m.cpu_s, 2),
        "time_limit_s": m.sm.time_limit,
        "explore_started_s": mine_start,
        "distance_m": round(dist, 2),
        "explored_length_m": round(explored, 1),
        "junctions": [{**p, "action_taken": p["action"]} for p in out_passes],
        "junctions_detected": detected,
        "turns_requested": list(m.sm.turns),
        "turns_taken": list(ex.taken),
        "turn_compliance": {"followed": ok, "junctions": asked},
        "branch_detection": {"tp": tp, "fp": fp, "fn": fn},
        "branch_detection_raw": {"tp": rtp, "fp": rfp, "fn": rfn},
        "returned_to_base": bool(m.sm.state is State.ATBASE and final <= cfg.success_radius_m),
        "final_distance_to_start_m": round(final, 2),
        "states": m.sm.history(),
        "events": [{"t": round(a, 2), "event": b} for a, b in m.node.events],
        "falls": m.falls,
        "mapper": None
        if m.mapper is None
        else {
            "running": bool(m.mapper_gate.alive),
            "poses": m.mapper_link.poses,
            **{k: v for k, v in m.mapper.stats().items()},
        },
        "return_frame": m.node.nav_frame or None,
        "backend_cpu_s": {k: round(v, 2) for k, v in m.backend.stats.items()},
    }


class Recorder:
    """Rerun: robot, scans, panorama with frontiers, costmap and path, keyframe graph, states."""

    def __init__(self, rrd: Path) -> None:
        from minequad.viz import open_recording

        self.rec = open_recording("minequad_explore", rrd)
        self._next_scan = 0.0
        self._next_graph = 0.0
        self._n_states = 0
        self.path: list[np.ndarray] = []

    def start(self, m: Mission) -> None:
        import rerun as rr

        rec = self.rec
        for u, v, e in m.mine.graph().edges(data=True):
            rec.log(
                f"world/mine/drifts/{u}_{v}",
                rr.LineStrips3D([np.asarray(e["polyline"])], colors=[(150, 150, 150)], radii=0.05),
                static=True,
            )
        pos = np.array([d["position"] for _, d in m.mine.graph().nodes(data=True)])
        rec.log("world/mine/nodes", rr.Points3D(pos, radii=0.4, colors=[(200, 200, 80)]), static=True)

    def sample(self, t: float, m: Mission) -> None:
        import rerun as rr

        rec, tr = self.rec, m.trace
        rec.set_time("sim_time", duration=float(t))
        x, y, z, yaw = tr.true[-1]
        self.path.append(np.array([x, y, z]))
        rec.log(
            "world/robot",
            rr.Transform3D(translation=[x, y, z], rotation=rr.RotationAxisAngle(axis=[0, 0, 1], radians=yaw)),
        )
        rec.log("world/robot/body", rr.Boxes3D(half_sizes=[[0.45, 0.15, 0.12]], colors=[(240, 120, 30)]))
        rec.log(
            "world/trajectory", rr.LineStrips3D([np.array(self.path)], colors=[(240, 120, 30)], radii=0.08)
        )
        while self._n_states < len(m.sm.log):
            s = m.sm.log[self._n_states]
            rec.log("mission/states", rr.TextLog(f"{s.source.value} -> {s.target.value}: {s.reason}"))
            self._n_states += 1
        rec.log("mission/state", rr.Scalars(float(list(State).index(m.sm.state))))
        rec.log("mission/frontiers", rr.Scalars(float(len(m.node.frontiers_now))))
        # Odometry -> world (truth), to draw odometry-frame things in the world.
        ox, oy, oyaw = tr.odom[-1]
        if t >= self._next_scan and np.isfinite(ox):
            self._next_scan = t + m.cfg.record_scan_s
            c, s = np.cos(yaw - oyaw), np.sin(yaw - oyaw)
            R = np.array([[c, -s], [s, c]])
            off = np.array([x, y]) - R @ np.array([ox, oy])
            self._scan(m, rec, yaw, oyaw, R, off, z)
        if t >= self._next_graph and m.mapper_link is not None and m.mapper_link.graph.number_of_nodes():
            self._next_graph = t + 5.0
            kg = m.mapper_link.graph
            p = np.array([kg.nodes[i]["position"] for i in kg.nodes])
            rec.log("world/keyframes/vertices", rr.Points3D(p, radii=0.25, colors=[(60, 160, 240)]))
            segs = [np.array([kg.nodes[a]["position"], kg.nodes[b]["position"]]) for a, b in kg.edges]
            if segs:
                rec.log("world/keyframes/edges", rr.LineStrips3D(segs, colors=[(60, 160, 240)], radii=0.05))

    def _scan(
        self, m: Mission, rec, yaw: float, oyaw: float, R: np.ndarray, off: np.ndarray, z: float
    ) -> None:
        import cv2
        import rerun as rr

        node = m.node
        robot = m.backend.world.robot(m.backend.robots()[0])
        scan = node.scan
        if scan is not None:
            lp = robot.site_pose("lidar")
            pts = scan.points()[::3] @ lp.rotation_matrix().T + lp.position
            rec.log("world/scan", rr.Points3D(pts, radii=0.03, colors=[(120, 200, 120)]))
        if node.panorama is not None and scan is not None:
            pano = np.where(np.isfinite(node.panorama), node.panorama, 60.0)
            img = np.clip(pano / 30.0 * 255, 0, 255).astype(np.uint8)
            img = cv2.applyColorMap(img, cv2.COLORMAP_VIRIDIS)[:, :, ::-1]
            far = node.panorama > m.cfg.exploration.detection.threshold_m
            img[far] = (0.6 * img[far] + 0.4 * np.array([255, 60, 60])).astype(np.uint8)
            rec.log("panorama/image", rr.Image(img))
            h = img.shape[0]
            cols = [
                int(np.argmin(np.abs(wrap_angle(scan.azimuths - (b - oyaw - node.lidar_yaw)))))
                for b in node.frontiers_now
            ]
            rec.log(
                "panorama/frontiers",
                rr.LineStrips2D(
                    [[[c, 0], [c, h]] for c in cols],
                    colors=[(255, 255, 255)],
                    radii=2.0,
                    labels=[f"{np.degrees(wrap_angle(b - oyaw)):+.0f}" for b in node.frontiers_now],
                ),
            )
            ccols = [int(np.argmin(np.abs(wrap_angle(scan.azimuths - c.azimuth)))) for c in node.candidates]
            rec.log(
                "panorama/candidates",
                rr.Points2D([[c, h / 2] for c in ccols], radii=4.0, colors=[(255, 200, 0)]),
            )
        cyc = m.planner.cycle
        if cyc is not None:
            G = np.nan_to_num(cyc.G, nan=-1.0)
            img = np.where(G < 0, 0, np.clip(60 + 195 * G / max(m.cfg.planner.cost_threshold, 1e-6), 60, 255))
            rec.log("costmap/G", rr.Image(img.astype(np.uint8)))
            wp = cyc.waypoints
            if len(wp):
                px, py, pyaw = cyc.pose
                c, s = np.cos(pyaw), np.sin(pyaw)
                od = np.column_stack([px + c * wp[:, 0] - s * wp[:, 1], py + s * wp[:, 0] + c * wp[:, 1]])
                wxy = od @ R.T + off
                rec.log(
                    "world/path",
                    rr.LineStrips3D(
                        [np.column_stack([wxy, np.full(len(wxy), z)])], colors=[(250, 50, 200)], radii=0.06
                    ),
                )
        if node.d_des is not None:
            b = node.d_des - oyaw + yaw
            x0 = robot.body_pose().position
            rec.log(
                "world/d_des",
                rr.Arrows3D(
                    origins=[x0], vectors=[[2 * np.cos(b), 2 * np.sin(b), 0.0]], colors=[(255, 255, 0)]
                ),
            )


def write_report(rep: dict, out: Path) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    p = out / "report.json"
    p.write_text(json.dumps(rep, indent=1, default=float))
    return p
