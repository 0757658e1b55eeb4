"""``minequad map``: run the atlas mapper on a simulated traverse or on recorded scans.

- ``--mine DIR --duration S --twist vx,vy,wz``: the robot walks the mine in
  the simulator (SimBackend, kinematic fidelity, LiDAR + IMU + T265 only)
  with a constant body twist.
- ``--mine DIR --duration S --planner``: the same, walked by the terrain planner
  (paper Sec. V) toward the robot's starting heading, with the ToF cameras on too.
- ``--mine DIR --duration S --route``: a scripted walk along the mine's
  drifts round one loop (the benchmark's traverse; no MuJoCo, fast).
- ``--scans FILE``: recorded sweeps (see :mod:`minequad.mapping.scans`).

``--save-scans FILE`` records a simulated traverse in the ``--scans`` format,
``--rrd FILE`` writes keyframes, pose graph, trajectory vs ground truth and
the assembled cloud to Rerun, ``--out DIR`` writes keyframe PNGs, the pose
graph and the trajectory.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from minequad import topics
from minequad.config import parse_floats
from minequad.errors import UserError
from minequad.resources import config_path

console = Console()
_DEFAULT_CONFIG = config_path("mapper.yaml")


def _interp_truth(stamps: np.ndarray, t: np.ndarray, poses: np.ndarray) -> np.ndarray:
    from minequad.mapping.mapper import _interp_pose

    out = []
    for s in stamps:
        j = int(np.clip(np.searchsorted(t, s), 1, len(t) - 1))
        out.append(_interp_pose(t[j - 1], poses[j - 1], t[j], poses[j], s))
    return np.array(out)


def _run_sim(mine: Path, duration: float, twist: tuple[float, float, float] | None, cfg, recorder,
             seed: int):
    """Walk the robot in the simulator with the mapping node on the bus; returns the mapper too.

    With ``twist`` None the terrain planner (paper Sec. V) walks it, toward its starting heading.
    """
    from minequad.backends.sim import SimBackend, SimBackendConfig
    from minequad.mapping.node import MappingNode
    from minequad.messages import Mode, Twist
    from minequad.planning.node import PLANNER_STREAMS, add_planner
    from minequad.runtime import Bus, Executor

    streams = {"lidar", "imu", "odom"} | (set(PLANNER_STREAMS) if twist is None else set())
    sensors = SimBackendConfig(seed=seed).only(sorted(streams))
    backend = SimBackend.from_mine(mine, n_robots=1, fidelity="kinematic", config=sensors)
    robot = backend.robots()[0]
    lidar_mount = backend.extrinsics(robot)["lidar"].matrix()
    truth_t, truth_p = [], []

    def on_lidar(scan):  # the simulator's state is the true pose
        truth_t.append(scan.stamp)
        truth_p.append(backend.state(robot).pose.matrix() @ lidar_mount)

    backend.subscribe(robot, "lidar", on_lidar)
    bus = Bus()
    node = MappingNode(backend, robot, bus, cfg)
    if recorder is not None:
        backend.subscribe(robot, "imu", recorder.imu.append)
        backend.subscribe(robot, "odom", recorder.odom.append)
        backend.subscribe(robot, "lidar", recorder.scans.append)
    sent: list = []  # what the node would transmit: finished keyframes as 16-bit PNGs
    bus.subscribe(topics.MAP_KEYFRAME.of(robot), sent.append)
    backend.set_mode(robot, Mode.WALK)
    executor = Executor(backend)
    if twist is None:
        add_planner(executor, backend, robot, bus, np.array([1.0, 0.0]))
    else:
        backend.send_twist(robot, Twist(*twist))
    t0 = backend.clock.now()
    t = t0
    while t < t0 + duration - 1e-9:
        t = min(t + 0.1, t0 + duration)
        executor.run_until(t)
    backend.close()
    mapper = node.mapper
    # Ground truth at each sweep start, from the LiDAR site at the sweep ends.
    stamps, _ = mapper.trajectory()
    tt, tp = np.array(truth_t), np.array(truth_p)
    truth = _interp_truth(stamps, tt, tp) if len(tt) >= 2 and len(stamps) else None
    if recorder is not None and len(tt) >= 2:
        recorder.truth = list(_interp_truth(np.array([s.column_stamps[0] for s in recorder.scans]), tt, tp))
    errors = [f"{node.errors} sweeps dropped (see the log)"] if node.errors else []
    if sent:
        size = sum(len(m.png) for m in sent)
        console.print(f"mapping node sent {len(sent)} keyframe PNGs, {size} bytes")
    return mapper, truth, errors


def _run_route(mine: Path, duration: float, mapper, recorder, seed: int, speed: float):
    from minequad.mapping import synthetic as sy
    from minequad.worlds import load_mine

    m = load_mine(mine)
    caster, refl = sy.caster_for(m.vertices, m.faces)
    nodes = sy.loop_route(m.meta, 300.0)
    trav = sy.Traverse(sy.follow_floor(caster, sy.route_polyline(sy.mine_graph(m.meta), nodes)), speed)
    duration = min(duration, trav.length_m / speed)
    truth, errors = [], []
    for fr in sy.simulate(trav, caster, refl, duration, seed=seed):
        for x in fr.imu:
            mapper.add_imu(x)
        for x in fr.odom:
            mapper.add_odom(x)
        if recorder is not None:
            recorder.scans.append(fr.scan)
            recorder.imu += fr.imu
            recorder.odom += fr.odom
            recorder.truth.append(fr.truth)
        try:
            mapper.process(fr.scan)
            truth.append(fr.truth)
        except ValueError as e:
            errors.append(str(e))
    return (np.array(truth) if truth else None), errors


def _run_scans(path: Path, mapper):
    from minequad.mapping.scans import load_scans

    rec = load_scans(path)
    truth, errors = [], []
    for kind, msg in rec.events():
        if kind == "imu":
            mapper.add_imu(msg)
        elif kind == "odom":
            mapper.add_odom(msg)
        else:
            try:
                mapper.process(msg)
                if rec.truth is not None:
                    truth.append(rec.truth[len(truth) + len(errors)])
            except ValueError as e:
                errors.append(str(e))
    return (np.array(truth) if rec.truth is not None and truth else None), errors


def _log_rerun(rrd: Path, mapper, truth: np.ndarray | None) -> None:
    import rerun as rr

    from minequad.mapping import export
    from minequad.viz import open_recording

    rec = open_recording("minequad-map", rrd)
    stamps, est = mapper.trajectory()
    for k, (s, p) in enumerate(zip(stamps, est, strict=True)):
        rec.set_time("sim", duration=float(s))
        rec.log("map/pose", rr.Transform3D(translation=p[:3, 3], mat3x3=p[:3, :3]))
        if k > 0 and mapper.track.keyframe[k] != mapper.track.keyframe[k - 1]:
            kf = mapper.keyframes[mapper.track.keyframe[k - 1]]
            rec.log("map/keyframe_depth", rr.DepthImage(kf.depth, meter=1.0))
            rec.log("map/keyframe_confidence", rr.Image(kf.confidence))
    active = mapper.keyframes[mapper.track.keyframe[-1]]  # the last, still active local map
    rec.log("map/keyframe_depth", rr.DepthImage(active.depth, meter=1.0))
    rec.log("map/keyframe_confidence", rr.Image(active.confidence))
    rec.log("map/trajectory", rr.LineStrips3D([est[:, :3, 3]], colors=[(255, 160, 0)]), static=True)
    if truth is not None and len(truth) == len(est):
        rec.log("map/truth", rr.LineStrips3D([truth[:, :3, 3]], colors=[(0, 200, 0)]), static=True)
    poses = mapper.graph.poses()
    origins = np.array([poses[i][:3, 3] for i in sorted(poses)])
    rec.log(
        "map/keyframes",
        rr.Points3D(origins, radii=0.15, colors=[(80, 160, 255)], labels=[str(i) for i in sorted(poses)]),
        static=True,
    )
    for kind, color in (("icp", (120, 120, 255)), ("loop", (255, 0, 255))):
        strips = [[poses[e.i][:3, 3], poses[e.j][:3, 3]] for e in mapper.graph.edges if e.kind == kind]
        if strips:
            rec.log(f"map/pose_graph/{kind}", rr.LineStrips3D(strips, colors=[color]), static=True)
    cfg = mapper.cfg
    depths = {
        i: export.png_to_depth(export.depth_to_png(k.depth, cfg.png_row_step, cfg.png_col_step))
        for i, k in mapper.keyframes.items()
    }
    cloud = export.global_cloud(depths, poses, mapper.projection, cfg.png_row_step, cfg.png_col_step)
    if len(cloud) > 400_000:
        cloud = cloud[:: int(np.ceil(len(cloud) / 400_000))]
    rec.log("map/cloud", rr.Points3D(cloud, radii=0.02, colors=[(200, 200, 200)]), static=True)


def _write_out(out: Path, mapper, truth: np.ndarray | None) -> None:
    from minequad.config import save_config
    from minequad.mapping import export

    (out / "keyframes").mkdir(parents=True, exist_ok=True)
    cfg = mapper.cfg
    for i, kf in mapper.keyframes.items():
        (out / "keyframes" / f"{i:05d}.png").write_bytes(
            export.depth_to_png(kf.depth, cfg.png_row_step, cfg.png_col_step)
        )
    (out / "pose_graph.bin").write_bytes(export.pose_graph_to_bytes(mapper.graph))
    stamps, est = mapper.trajectory()
    cols = [stamps[:, None], est[:, :3, 3]]
    header = "stamp,x,y,z"
    if truth is not None and len(truth) == len(est):
        cols.append(truth[:, :3, 3])
        header += ",truth_x,truth_y,truth_z"
    np.savetxt(out / "trajectory.csv", np.hstack(cols), delimiter=",", header=header, comments="", fmt="%.4f")
    save_config(cfg, out, "mapper.yaml")


def command(
    mine: Annotated[
        Path | None, typer.Option("--mine", help="Mine directory from `minequad mine generate`.")
    ] = None,
    scans: Annotated[
        Path | None, typer.Option("--scans", help="Recorded scans (.npz, minequad-scans-1).")
    ] = None,
    duration: Annotated[float, typer.Option("--duration", help="Seconds of simulated time.")] = 30.0,
    twist: Annotated[
        str | None, typer.Option("--twist", help="Constant body twist vx,vy,wz (default 0.6,0,0).")
    ] = None,
    route: Annotated[
        bool, typer.Option("--route", help="Scripted walk round a loop of the mine instead of the simulator.")
    ] = False,
    speed: Annotated[float, typer.Option("--speed", help="Walking speed for --route, m/s.")] = 1.2,
    planner: Annotated[
        bool, typer.Option("--planner", help="The terrain planner walks the robot (start heading).")
    ] = False,
    save_scans: Annotated[
        Path | None, typer.Option("--save-scans", help="Record the traverse here (.npz).")
    ] = None,
    rrd: Annotated[Path | None, typer.Option("--rrd", help="Write a Rerun recording here.")] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Write keyframe PNGs, pose graph, trajectory.")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Sensor noise seed.")] = 0,
    config: Annotated[
        Path | None, typer.Option("--config", help="Mapper config YAML (default configs/mapper.yaml).")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="Config override key=value (repeatable).")
    ] = None,
) -> None:
    """Map a simulated traverse (--mine) or recorded scans (--scans); report accuracy and speed."""
    from minequad.config import load_config
    from minequad.mapping import metrics
    from minequad.mapping.config import MapperConfig
    from minequad.mapping.mapper import Mapper
    from minequad.mapping.scans import ScanRecorder

    if (mine is None) == (scans is None):
        raise UserError("give exactly one of --mine DIR or --scans FILE")
    if not duration > 0:
        raise UserError(f"--duration {duration}: must be positive")
    if sum((twist is not None, route, planner)) > 1:
        raise UserError("choose one way to walk: --twist, --route or --planner")
    if not speed > 0:
        raise UserError(f"--speed {speed}: must be positive")
    if mine is not None and not (mine / "mine.json").is_file():
        raise UserError(
            f"--mine {mine}: no mine.json there (make one with `minequad mine generate --out DIR`)"
        )
    if scans is not None and save_scans is not None:
        raise UserError("--save-scans records a simulated traverse; it cannot be used with --scans")
    cfg_path = config if config is not None else (_DEFAULT_CONFIG if _DEFAULT_CONFIG.is_file() else None)
    cfg = load_config(MapperConfig, cfg_path, set_ or [])
    try:
        mapper = Mapper(cfg)
    except ValueError as e:  # e.g. device: cuda on a machine without a GPU
        raise UserError(f"{cfg_path or 'mapper config'}: {e}") from None
    recorder = ScanRecorder() if save_scans is not None else None
    t0 = time.perf_counter()
    if scans is not None:
        truth, errors = _run_scans(scans, mapper)
    elif route:
        truth, errors = _run_route(mine, duration, mapper, recorder, seed, speed)
    else:
        walk = None if planner else parse_floats(twist or "0.6,0,0", 3, "--twist", "vx,vy,wz")
        mapper, truth, errors = _run_sim(mine, duration, walk, cfg, recorder, seed)
    wall = time.perf_counter() - t0
    if not mapper.track.stamps:
        raise UserError("no usable LiDAR sweeps: " + (errors[0] if errors else "none arrived"))
    if recorder is not None:
        recorder.save(save_scans)
    stamps, est = mapper.trajectory()
    table = Table(title="minequad map")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    s = mapper.summary()
    table.add_row("sweeps", str(len(stamps)))
    table.add_row("dropped sweeps", str(len(errors)))
    table.add_row("keyframes", str(s["keyframes"]))
    table.add_row("loop closures", str(s["loop_closures"]))
    table.add_row("distance (m)", f"{s['path_m']:.1f}")
    if truth is not None and len(truth) == len(est) and len(est) > 1:
        table.add_row("drift (% of distance)", f"{metrics.drift_pct(est, truth):.3f}")
        table.add_row("ATE (m)", f"{metrics.ate_m(est, truth):.3f}")
    table.add_row("wall time (s)", f"{wall:.1f}")
    console.print(table)
    if errors:
        console.print(f"[yellow]first dropped sweep:[/] {errors[0]}")
    if out is not None:
        _write_out(out, mapper, truth)
        console.print(f"wrote {out}")
    if rrd is not None:
        _log_rerun(rrd, mapper, truth)
        console.print(f"wrote {rrd}")
