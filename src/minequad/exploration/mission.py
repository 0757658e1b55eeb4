"""``minequad explore``: one robot's stack on the simulator, end to end: explore a mine and come back.

The robot is built by the composition root (:func:`minequad.stack.robot.build_robot`) without a
database: planner + controller, mapper, exploration. The simulator streams only what those nodes read
(LiDAR, IMU, both ToF, T265: cameras, thermal, Bluetooth and radio stay off, and rendering them would
take the run below real time on this machine). The operator's "go" comes at ``mission.go_at_s``.
Scoring against the mine's ground truth (:mod:`minequad.exploration.groundtruth`) takes the
:class:`~minequad.worlds.Mine` explicitly: nothing the robot runs sees it.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from minequad.exploration import groundtruth as gt
from minequad.exploration.state_machine import State
from minequad.geometry import wrap_angle
from minequad.runconfig import RunConfig
from minequad.runtime import Bus, Executor
from minequad.stack import loop
from minequad.stack.robot import RobotNodes, build_robot, sim_backend

if TYPE_CHECKING:
    from minequad.backends.sim import SimBackend
    from minequad.worlds import Mine

log = logging.getLogger(__name__)


@dataclass
class Trace:
    """What a simulated run samples of one robot every ``mission.sample_s``, for its report: its true
    pose (the simulator's state), odometry pose, mission state, frontiers and falls. Only the harness
    keeps it: nothing the robot runs reads it."""

    t: list[float] = field(default_factory=list)
    true: list[tuple[float, float, float, float]] = field(default_factory=list)  # x, y, z, yaw
    odom: list[tuple[float, float, float]] = field(default_factory=list)
    state: list[str] = field(default_factory=list)
    frontiers: list[list[float]] = field(default_factory=list)
    raw: list[list[float]] = field(default_factory=list)  # per-sweep candidates: the untracked baseline
    falls: int = 0
    fallen: bool = False

    def sample(self, r: RobotNodes, t: float) -> None:
        st = r.backend.state(r.name)
        if st.fallen and not self.fallen:
            self.falls += 1
        self.fallen = bool(st.fallen)
        ex, body = r.exploration, r.exploration.body
        self.t.append(t)
        self.true.append((*map(float, st.pose.position), st.pose.yaw))
        self.odom.append((float(body.position[0]), float(body.position[1]), body.yaw) if body is not None
                         else (np.nan, np.nan, np.nan))
        self.state.append(r.sm.state.value)
        self.frontiers.append(list(ex.frontiers_now))
        self.raw.append(list(ex.raw_now))


@dataclass
class Explore:
    """One robot on its own in a mine, and what a run measured."""

    robot: RobotNodes
    mine: Mine  # ground truth for the report only
    cfg: RunConfig
    trace: Trace = field(default_factory=Trace)
    wall_s: float = 0.0
    cpu_s: float = 0.0  # process CPU time, every thread
    sim_s: float = 0.0

    @property
    def backend(self) -> SimBackend:
        return self.robot.backend  # type: ignore[return-value]

    @property
    def executor(self) -> Executor:
        return self.robot.executor

    def close(self) -> None:
        self.robot.close()
        self.backend.close()


def build(mine_dir: Path, time_limit_s: float, turns: list[str], cfg: RunConfig | None = None) -> Explore:
    """The whole stack for one robot in a generated mine."""
    from minequad.worlds import load_mine

    cfg = cfg or RunConfig()
    mine = load_mine(mine_dir)
    be = sim_backend(cfg, ["robot1"], mine)
    try:
        return assemble(be, time_limit_s, turns, cfg, mine)
    except BaseException:
        be.close()
        raise


def assemble(be: Any, time_limit_s: float, turns: list[str], cfg: RunConfig | None = None,
             mine: Any = None) -> Explore:
    """The first robot of ``be`` on its own Bus and Executor, its go at ``mission.go_at_s``."""
    cfg = cfg or RunConfig()
    r = build_robot(be, be.robots()[0], cfg, Bus(), Executor(be), time_limit_s=time_limit_s, turns=turns,
                    go_at=cfg.mission.go_at_s)
    return Explore(r, mine, cfg)


def run(ex: Explore, duration_s: float, on_sample: Callable[[float, Explore], None] | None = None,
        recorder: Recorder | None = None) -> None:
    """Simulate until ``duration_s`` or shortly after arriving at base."""
    m = ex.cfg.mission
    w0, c0 = time.perf_counter(), time.process_time()
    if recorder is not None:
        recorder.start(ex)

    def sample(t: float) -> None:
        ex.trace.sample(ex.robot, t)
        if on_sample is not None:
            on_sample(t, ex)
        if recorder is not None:
            recorder.sample(t, ex)

    ex.sim_s = loop.run(ex.executor, [ex.robot], duration_s, m.sample_s, m.linger_s, sample)
    ex.wall_s += time.perf_counter() - w0
    ex.cpu_s += time.process_time() - c0


def report(r: RobotNodes, tr: Trace, mine: Any, cfg: RunConfig, sim_s: float, wall_s: float,
           cpu_s: float) -> dict:
    """One robot's run (its nodes and its trace) scored against the mine's ground truth."""
    m = cfg.mission
    g = mine.graph()
    true = np.array(tr.true, float).reshape(-1, 4)
    t = np.array(tr.t)
    start = np.asarray(mine.meta["start"]["position"], float)
    dist = float(np.sum(np.linalg.norm(np.diff(true[:, :2], axis=0), axis=1))) if len(true) > 1 else 0.0
    explored = (gt.explored_length(g, mine.rock_scene, true[:, :3], m.explored_range_m)
                if len(true) else 0.0)
    turn_min = np.radians(m.exploration.behaviour.turn_min_deg)
    explore_end = next(
        (tt for tt, s in zip(t, tr.state, strict=True) if s not in ("START", "EXPLORE", "STOP", "ESTOP")),
        np.inf,
    )
    passes = gt.junction_passes(g, t, true[:, :2], turn_min) if len(true) > 8 else []
    out_passes = [p for p in passes if p["t"] < explore_end]
    odom = np.array(tr.odom, float).reshape(-1, 3)
    tp, fp, fn = gt.branch_matches(g, out_passes, true[:, :2], true[:, 3], odom[:, 2], tr.frontiers)
    rtp, rfp, rfn = gt.branch_matches(g, out_passes, true[:, :2], true[:, 3], odom[:, 2], tr.raw)
    sm, node = r.sm, r.exploration
    ok, asked = gt.turn_compliance(out_passes, sm.turns, turn_min)
    final = float(np.hypot(*(true[-1, :2] - start[:2]))) if len(true) else float("nan")
    ex = node.explorer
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
        "mine": str(mine.path),
        "fidelity": cfg.sim.fidelity,
        "sim_s": round(sim_s, 2),
        "wall_s": round(wall_s, 2),
        "rtf": round(sim_s / wall_s, 3) if wall_s > 0 else None,
        "cpu_s": round(cpu_s, 2),
        "time_limit_s": sm.time_limit,
        "explore_started_s": sm.started,
        "distance_m": round(dist, 2),
        "explored_length_m": round(explored, 1),
        "junctions": [{**p, "action_taken": p["action"]} for p in out_passes],
        "junctions_detected": detected,
        "turns_requested": list(sm.turns),
        "turns_taken": list(ex.taken),
        "turn_compliance": {"followed": ok, "junctions": asked},
        "branch_detection": {"tp": tp, "fp": fp, "fn": fn},
        "branch_detection_raw": {"tp": rtp, "fp": rfp, "fn": rfn},
        "returned_to_base": bool(sm.state is State.ATBASE and final <= m.success_radius_m),
        "final_distance_to_start_m": round(final, 2),
        "states": sm.history(),
        "events": [{"t": round(a, 2), "event": b} for a, b in node.events],
        "falls": tr.falls,
        "mapper": None
        if r.mapper is None
        else {"poses": r.mapper_link.poses, **{k: v for k, v in r.mapper.stats().items()}},
        "return_frame": node.nav_frame or None,
        "frontiers": [f.as_dict() for f in node.memory.items.values()],
        "trail_points": len(node.trail),
        "path_xy": np.round(true[:, :2], 1).tolist(),  # the true path, every mission.sample_s
        "backend_cpu_s": {k: round(v, 2) for k, v in getattr(r.backend, "stats", {}).items()},
    }


def explore_report(ex: Explore) -> dict:
    return report(ex.robot, ex.trace, ex.mine, ex.cfg, ex.sim_s, ex.wall_s, ex.cpu_s)


class Recorder:
    """Rerun: robot, scans, panorama with frontiers, costmap and path, keyframe graph, states."""

    def __init__(self, rrd: Path) -> None:
        from minequad.viz import open_recording

        self.rec = open_recording("minequad_explore", rrd)
        self._next_scan = 0.0
        self._next_graph = 0.0
        self._n_states = 0
        self.path: list[np.ndarray] = []

    def start(self, ex: Explore) -> None:
        import rerun as rr

        rec, mine = self.rec, ex.mine
        for u, v, e in mine.graph().edges(data=True):
            rec.log(
                f"world/mine/drifts/{u}_{v}",
                rr.LineStrips3D([np.asarray(e["polyline"])], colors=[(150, 150, 150)], radii=0.05),
                static=True,
            )
        pos = np.array([d["position"] for _, d in mine.graph().nodes(data=True)])
        rec.log("world/mine/nodes", rr.Points3D(pos, radii=0.4, colors=[(200, 200, 80)]), static=True)

    def sample(self, t: float, ex: Explore) -> None:
        import rerun as rr

        r = ex.robot
        rec, tr = self.rec, ex.trace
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
        while self._n_states < len(r.sm.log):
            s = r.sm.log[self._n_states]
            rec.log("mission/states", rr.TextLog(f"{s.source.value} -> {s.target.value}: {s.reason}"))
            self._n_states += 1
        rec.log("mission/state", rr.Scalars(float(list(State).index(r.sm.state))))
        rec.log("mission/frontiers", rr.Scalars(float(len(r.exploration.frontiers_now))))
        # Odometry -> world (truth), to draw odometry-frame things in the world.
        ox, oy, oyaw = tr.odom[-1]
        if t >= self._next_scan and np.isfinite(ox):
            self._next_scan = t + ex.cfg.mission.record_scan_s
            c, s = np.cos(yaw - oyaw), np.sin(yaw - oyaw)
            R = np.array([[c, -s], [s, c]])
            off = np.array([x, y]) - R @ np.array([ox, oy])
            self._scan(ex, rec, yaw, oyaw, R, off, (x, y, z))
        if t >= self._next_graph and r.mapper_link is not None and r.mapper_link.graph.number_of_nodes():
            self._next_graph = t + 5.0
            kg = r.mapper_link.graph
            p = np.array([kg.nodes[i]["position"] for i in kg.nodes])
            rec.log("world/keyframes/vertices", rr.Points3D(p, radii=0.25, colors=[(60, 160, 240)]))
            segs = [np.array([kg.nodes[a]["position"], kg.nodes[b]["position"]]) for a, b in kg.edges]
            if segs:
                rec.log("world/keyframes/edges", rr.LineStrips3D(segs, colors=[(60, 160, 240)], radii=0.05))
            self._frontiers(rec, r, z)

    def _frontiers(self, rec, r: RobotNodes, z: float) -> None:
        """The global frontier memory (map frame: the mapper starts at the robot's true pose): open
        ones green, the one walked to white, closed ones red with why."""
        import rerun as rr

        node = r.exploration
        fs = list(node.memory.items.values())
        for part, sel, col in (("open", lambda f: f.status == "open", (60, 220, 60)),
                               ("closed", lambda f: f.status != "open", (220, 60, 60))):
            pick = [f for f in fs if sel(f)]
            pts = np.array([[*f.xy, z] for f in pick], float).reshape(-1, 3)
            labels = [f"f{f.id}" + ("" if f.status == "open" else f" {f.status}") for f in pick]
            cols = [(255, 255, 255) if node.goal is not None and f.id == node.goal.frontier else col
                    for f in pick]
            rec.log(f"world/frontiers/{part}", rr.Points3D(pts, radii=0.5, colors=cols, labels=labels))

    def _scan(
        self, ex: Explore, rec, yaw: float, oyaw: float, R: np.ndarray, off: np.ndarray,
        body: tuple[float, float, float],
    ) -> None:
        import cv2
        import rerun as rr

        r = ex.robot
        node = r.exploration
        x, y, z = body
        scan = node.scan
        if scan is not None:
            # the scan in the world at the robot's (true, level) pose: for the viewer only
            c, s = np.cos(yaw), np.sin(yaw)
            world_body = np.array([[c, -s, 0.0, x], [s, c, 0.0, y], [0.0, 0.0, 1.0, z], [0, 0, 0, 1.0]])
            lp = world_body @ r.extrinsics["lidar"].matrix()
            pts = scan.points()[::3] @ lp[:3, :3].T + lp[:3, 3]
            rec.log("world/scan", rr.Points3D(pts, radii=0.03, colors=[(120, 200, 120)]))
        if node.panorama is not None and scan is not None:
            pano = np.where(np.isfinite(node.panorama), node.panorama, 60.0)
            img = np.clip(pano / 30.0 * 255, 0, 255).astype(np.uint8)
            img = cv2.applyColorMap(img, cv2.COLORMAP_VIRIDIS)[:, :, ::-1]
            far = node.panorama > ex.cfg.mission.exploration.detection.threshold_m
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
        cyc = r.planner.cycle
        if cyc is not None:
            G = np.nan_to_num(cyc.G, nan=-1.0)
            top = max(ex.cfg.mission.planner.cost_threshold, 1e-6)
            img = np.where(G < 0, 0, np.clip(60 + 195 * G / top, 60, 255))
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
            x0 = np.array([x, y, z])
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

