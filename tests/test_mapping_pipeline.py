"""The mapper end to end on ray-cast traverses: keyframe rules, degeneracy, loop closure, CLI."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from minequad import topics
from minequad.mapping import metrics
from minequad.mapping import synthetic as sy
from minequad.mapping.config import MapperConfig
from minequad.mapping.mapper import Mapper
from minequad.mapping.scans import ScanRecorder, load_scans
from minequad.messages import LidarScan
from minequad.sensors.lidar import LidarConfig

LIDAR = LidarConfig(beams=32, columns=512)


def run(mapper: Mapper, frames, recorder: ScanRecorder | None = None):
    results, truth, odom = [], [], []
    for fr in frames:
        for x in fr.imu:
            mapper.add_imu(x)
        for x in fr.odom:
            mapper.add_odom(x)
        results.append(mapper.process(fr.scan))
        truth.append(fr.truth)
        odom.append(mapper.odom_at(results[-1].stamp))
        if recorder is not None:
            recorder.scans.append(fr.scan)
            recorder.imu += fr.imu
            recorder.odom += fr.odom
            recorder.truth.append(fr.truth)
    return results, np.array(truth), np.array(odom)


def small_config(**keyframe) -> MapperConfig:
    cfg = MapperConfig()
    cfg.icp.col_step = 4  # 512 columns: keep as many ICP points as the 1024-column default
    for k, v in keyframe.items():
        setattr(cfg.keyframe, k, v)
    return cfg


@pytest.fixture(scope="module")
def rough_frames():
    cl = np.array([[0.0, 0, 0], [20, 0, 0], [35, 6, 0.4]])
    caster, refl = sy.caster_for(*sy.tunnel_mesh(cl, roughness_m=0.15, seed=5))
    return list(sy.simulate(sy.Traverse(cl, 1.0), caster, refl, 8.0, lidar=LIDAR, seed=1))


def test_new_keyframe_by_distance_and_mapper_beats_odometry(rough_frames):
    cfg = small_config(max_distance_m=1.5)
    m = Mapper(cfg)
    res, truth, odom = run(m, rough_frames)
    starts = [r for r in res if r.new_keyframe]
    assert 5 <= len(m.keyframes) <= 7  # ~8 m at one keyframe per 1.5 m
    origins = np.array([m.keyframes[r.keyframe].pose[:3, 3] for r in starts])
    assert np.all(np.linalg.norm(np.diff(origins, axis=0), axis=1) < 1.5 + 0.15)
    _, est = m.trajectory()
    assert metrics.ate_m(est, truth) < 0.5 * metrics.ate_m(odom, truth)
    assert metrics.ate_m(est, truth) < 0.03


def test_new_keyframe_when_the_sweep_is_not_represented(rough_frames):
    m = Mapper(small_config(max_distance_m=50.0))
    res, _, _ = run(m, rough_frames[:10])
    assert [r.new_keyframe for r in res] == [True] + [False] * 9
    # An occluder right in front of the sensor over most of the view (a robot, a closed door).
    fr = rough_frames[10]
    r = fr.scan.ranges.copy()
    r[:, 64:448] = np.where(r[:, 64:448] > 0, 1.2, 0.0).astype(np.float32)
    blocked = LidarScan(
        fr.scan.stamp,
        "lidar",
        r,
        fr.scan.intensity,
        fr.scan.column_stamps,
        fr.scan.elevations,
        fr.scan.azimuths,
    )
    for x in fr.imu:
        m.add_imu(x)
    for x in fr.odom:
        m.add_odom(x)
    out = m.process(blocked)
    assert out.new_keyframe and out.coverage < m.cfg.keyframe.min_coverage
    assert len(m.graph.edges) >= 1 and len(m.graph) == 2


def test_featureless_corridor_is_degenerate_and_pose_does_not_jump():
    cl = np.array([[0.0, 0, 0], [80, 0, 0]])
    caster, refl = sy.caster_for(*sy.tunnel_mesh(cl, roughness_m=0.0, end_caps=False))
    frames = list(sy.simulate(sy.Traverse(cl, 1.0, weave_m=0.0), caster, refl, 5.0, lidar=LIDAR, seed=2))
    m = Mapper(small_config())
    res, truth, odom = run(m, frames)
    assert sum(r.degenerate > 0 for r in res[1:]) >= 0.9 * (len(res) - 1)
    _, est = m.trajectory()
    e = metrics.relative_to_start(est)[:, :3, 3]
    t = metrics.relative_to_start(truth)[:, :3, 3]
    o = metrics.relative_to_start(odom)[:, :3, 3]
    steps = np.diff(e[:, 0])
    assert np.all(steps > 0.05) and np.all(steps < 0.15)  # moves on at ~0.1 m per sweep, no jumps
    assert abs(e[-1, 0] - o[-1, 0]) < 0.02  # along the axis: the odometry
    assert np.max(np.abs(e[:, 1:] - t[:, 1:])) < 0.03  # across it: ICP holds the walls


def test_loop_verification_corrects_a_drifted_guess_and_rejects_a_wrong_one(rough_frames):
    from minequad.geometry import exp_se3, log_se3, se3_inverse
    from minequad.mapping import loopclosure

    m = Mapper(small_config(max_distance_m=2.0))
    run(m, rough_frames[:45])
    a, b = m.keyframes[0], m.keyframes[2]
    # the map's own consistent relative pose (tracking is tested elsewhere)
    truth = se3_inverse(a.pose) @ b.pose
    p = MapperConfig().loop
    drifted = exp_se3(np.array([0.0, 0.0, 0.03, 0.25, -0.2, 0.05])) @ truth
    lc = loopclosure.verify(a, b, drifted, 40.0, p)
    assert lc is not None
    err = log_se3(se3_inverse(truth) @ lc.transform)
    assert np.linalg.norm(err[3:]) < 0.03 and np.linalg.norm(err[:3]) < 0.005
    assert lc.correction_m > 0.25
    wrong = exp_se3(np.array([0.0, 0.0, 0.0, 6.0, 0.0, 0.0])) @ truth  # a different stretch of tunnel
    assert loopclosure.verify(a, b, wrong, 40.0, p) is None


def test_loop_closure_on_a_ring_tunnel():
    ang = np.linspace(0, 2 * np.pi, 73)[:-1]
    ring = np.stack([6.5 * np.cos(ang), 6.5 * np.sin(ang), np.zeros_like(ang)], 1)
    caster, refl = sy.caster_for(*sy.tunnel_mesh(ring, roughness_m=0.15, seed=7, closed=True))
    trav = sy.Traverse(ring, 2.0, closed=True, weave_m=0.0)
    from minequad.sensors.t265 import T265Config

    odom = T265Config(yaw_walk_per_sqrt_m=4e-3, scale_error_std=0.02)  # a poor odometry
    frames = list(sy.simulate(trav, caster, refl, 1.3 * trav.length_m / 2.0, lidar=LIDAR, odom=odom, seed=3))
    cfg = small_config()
    cfg.graph.icp_floor_rad = 0.004  # make the chain drift visibly: weak ICP edges
    cfg.loop.min_path_m = 20.0
    cfg.loop.min_index_gap = 4
    on = Mapper(cfg)
    _, truth, _ = run(on, frames)
    assert len(on.loops) >= 1
    lc = on.loops[0]
    assert lc.target < lc.source - 4
    cfg_off = cfg.model_copy(deep=True)
    cfg_off.loop.enabled = False
    off = Mapper(cfg_off)
    run(off, frames)
    _, e_on = on.trajectory()
    _, e_off = off.trajectory()
    assert metrics.ate_m(e_on, truth) < metrics.ate_m(e_off, truth)


def test_recorded_scans_round_trip_and_cli(rough_frames, tmp_path):
    rec = ScanRecorder()
    m = Mapper(small_config())
    run(m, rough_frames[:15], rec)
    path = tmp_path / "scans.npz"
    rec.save(path)
    back = load_scans(path)
    assert back.n_sweeps == 15 and back.truth.shape == (15, 4, 4)
    kinds = [k for k, _ in back.events()]
    assert kinds.count("lidar") == 15 and kinds.count("imu") == len(rec.imu)
    rrd, out = tmp_path / "map.rrd", tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "minequad.cli",
        "map",
        "--scans",
        str(path),
        "--rrd",
        str(rrd),
        "--out",
        str(out),
        "--set",
        "icp.col_step=4",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "keyframes" in p.stdout and "ATE" in p.stdout
    assert rrd.stat().st_size > 10_000
    assert (out / "pose_graph.bin").stat().st_size > 0 and list((out / "keyframes").glob("*.png"))


def test_bad_recordings_and_arguments_get_one_line_errors(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, format=np.array("minequad-scans-1"), elevations=np.zeros(4))
    nan = tmp_path / "nan.npz"
    rec = ScanRecorder()
    rec.scans.append(
        LidarScan(
            0.1,
            "lidar",
            np.full((4, 8), 5.0, np.float32),
            np.zeros((4, 8), np.float32),
            np.linspace(0, 0.1, 8),
            np.linspace(0.2, -0.2, 4),
            np.linspace(3, -3, 8),
        )
    )
    rec.save(nan)
    d = dict(np.load(nan))
    d["lidar_ranges"][0, 1, 1] = np.nan
    np.savez(nan, **d)
    for args, needle in (
        (["--scans", str(bad)], "azimuths: missing"),
        (["--scans", str(nan)], "lidar_ranges: contains NaN"),
        (["--scans", str(tmp_path / "none.npz")], "no such file"),
        (["--mine", str(tmp_path)], "no mine.json"),
        (["--scans", str(bad), "--set", "icp.col_step=0"], "icp.col_step"),
        (["--mine", str(tmp_path), "--planner", "--route"], "choose one way to walk"),
    ):
        p = subprocess.run(
            [sys.executable, "-m", "minequad.cli", "map", *args], capture_output=True, text=True, timeout=60
        )
        assert p.returncode == 2, (args, p.stdout, p.stderr)
        msg = " ".join(p.stderr.split())  # rich wraps long lines at the terminal width
        assert needle in msg and "Traceback" not in msg
        assert msg.startswith("error:") and msg.count("error:") == 1


def test_map_cli_walked_by_the_terrain_planner(tmp_path):
    mine = tmp_path / "mine"
    gen = subprocess.run([sys.executable, "-m", "minequad.cli", "mine", "generate", "--length-m", "80",
                          "--seed", "3", "--out", str(mine)], capture_output=True, text=True, timeout=120)
    assert gen.returncode == 0, gen.stderr
    p = subprocess.run([sys.executable, "-m", "minequad.cli", "map", "--mine", str(mine), "--planner",
                        "--duration", "6"], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "COLUMNS": "120"})
    assert p.returncode == 0, p.stderr
    row = next(line for line in p.stdout.splitlines() if "distance (m)" in line)
    assert float(row.split("│")[2]) > 1.5  # the planner walked it down the drift


def test_mapping_node_on_the_sim_backend():
    from minequad.backends.sim import SimBackend, SimBackendConfig
    from minequad.mapping.node import MappingNode
    from minequad.messages import Mode, Pose, Twist
    from minequad.runtime import Bus

    backend = SimBackend.from_terrain(
        "flat", fidelity="kinematic", config=SimBackendConfig().only(["lidar", "imu", "odom"])
    )
    robot = backend.robots()[0]
    bus = Bus()
    poses: list[Pose] = []
    bus.subscribe(topics.MAP_POSE.of(robot), poses.append)
    node = MappingNode(backend, robot, bus)
    backend.set_mode(robot, Mode.WALK)
    backend.send_twist(robot, Twist(0.5, 0.0, 0.0))
    backend.advance(backend.clock.now() + 1.0)
    assert len(poses) == 10 and all(isinstance(p, Pose) for p in poses)
    assert poses[-1].position[0] > poses[0].position[0]  # walking forward
    scan = node.mapper.projection  # a sweep with NaNs is dropped with a warning, not raised
    bad = np.full(scan.shape, np.nan, np.float32)
    node._on_lidar(
        LidarScan(
            99.0, "lidar", bad, bad, np.linspace(98.9, 99.0, scan.shape[1]), scan.elevations, scan.azimuths
        )
    )
    assert node.errors == 1 and len(poses) == 10
    # What leaves the robot names it: keyframe indices restart at 0 on every robot.
    from minequad.mapping import export

    graphs, kfs = [], []
    bus.subscribe(topics.MAP_POSE_GRAPH.of(robot), graphs.append)
    bus.subscribe(topics.MAP_KEYFRAME.of(robot), kfs.append)
    node._publish_finished(0, 98.0)
    assert graphs[-1].robot == robot and graphs[-1].stamp == 98.0  # the keyframe's topic names the robot
    assert export.keyframe_uid(robot, kfs[-1].id) == f"{robot}/k0"
    kf, proj = kfs[-1], node.mapper.projection
    assert kf.png.startswith(b"\x89PNG")  # the row the database stores, with the image's beam angles
    assert np.array_equal(kf.elevations, proj.elevations) and np.array_equal(kf.azimuths, proj.azimuths)
    backend.close()


def float32_gyro(frames):
    """The frames with their gyro rounded to float32, as every real IMU packet carries it."""
    import dataclasses

    return [
        dataclasses.replace(fr, imu=[dataclasses.replace(x, angular_velocity=np.float32(x.angular_velocity))
                                     for x in fr.imu])
        for fr in frames
    ]


def test_float32_imu_with_and_without_odometry(rough_frames):
    # Without odometry this 6 s traverse lost track (ATE 1.8 m) and its degenerate ICP edges, left
    # to a 10 m sigma for an odometry edge that never came, made GTSAM's system indeterminate.
    frames = float32_gyro(rough_frames[:60])
    m64 = Mapper(small_config(max_distance_m=1.5))
    _, truth, odom = run(m64, rough_frames[:60])
    m32 = Mapper(small_config(max_distance_m=1.5))
    run(m32, frames)
    _, e64 = m64.trajectory()
    _, e32 = m32.trajectory()
    assert abs(metrics.ate_m(e32, truth) - metrics.ate_m(e64, truth)) < 1e-3
    cfg = small_config(max_distance_m=1.5)
    cfg.odometry = "none"
    blind = Mapper(cfg)
    res, _, _ = run(blind, frames)
    assert not blind._odom and len(blind.keyframes) >= 3
    _, est = blind.trajectory()
    assert metrics.ate_m(est, truth) < 0.02 and metrics.drift_pct(est, truth) < 1.0
    assert metrics.ate_m(est, truth) < 0.25 * metrics.ate_m(odom, truth)
    assert {e.kind for e in blind.graph.edges} == {"icp"}


def test_a_failed_graph_update_is_retried_with_qr_or_rolled_back():
    from minequad.mapping.posegraph import GraphError, PoseGraph

    g = PoseGraph()
    step = np.eye(4)
    step[0, 3] = 1.0
    g.add_node(0, np.eye(4), fixed=True)
    g.add_node(1, step)
    g.add_edge(0, 1, step, np.eye(6) * 1e-4)
    g.optimise()
    before = g.poses()
    # Millimetre sigmas beside a kilometre one along a mixed direction: Cholesky finds the system
    # indeterminate (it squares the condition number); QR solves it.
    g.add_node(2, step @ step)
    g.add_edge(1, 2, step, 1e-8 * np.eye(6) + 1e6 * np.outer(ILL_POSED, ILL_POSED))
    g.optimise()
    assert g.isam.params().getFactorization() == "QR" and g.nodes == [0, 1, 2]
    assert np.allclose(g.pose(2)[:3, 3], [2.0, 0, 0], atol=1e-6)
    # An update GTSAM cannot do at all: rolled back, the graph as it was.
    before = g.poses()
    g.add_node(3, step @ step @ step)
    g.add_edge(2, 3, step, np.eye(6) * 1e-4)
    g.add_edge(3, 99, step, np.eye(6) * 1e-4)  # a node the graph never had
    with pytest.raises(GraphError, match="rolled back"):
        g.optimise()
    assert g.nodes == [0, 1, 2] and len(g.edges) == 2
    assert all(np.allclose(g.poses()[i], before[i]) for i in before)
    g.add_node(3, step @ step @ step)
    g.add_edge(2, 3, step, np.eye(6) * 1e-4)
    g.optimise()
    assert np.allclose(g.pose(3)[:3, 3], [3.0, 0, 0], atol=1e-6) and g.marginal(1)[3, 3] < 1e-3


ILL_POSED = np.array([0.3, 0.1, 0.2, 0.8, 0.4, 0.2]) / np.linalg.norm([0.3, 0.1, 0.2, 0.8, 0.4, 0.2])


def poison_next_edge(graph):
    """Make the graph's next update one GTSAM fails on (an edge to a node it never had, besides the
    real edge); returns a function that undoes it."""
    real = graph.add_edge

    def poisoned(i, j, measured, covariance, kind="icp", robust_scale=1.0):
        real(i, j, measured, covariance, kind, robust_scale)
        real(j, 10**6, measured, covariance, kind, robust_scale)

    graph.add_edge = poisoned

    def undo() -> None:
        graph.add_edge = real

    return undo


def test_mapper_after_a_failed_graph_update_is_as_accurate(rough_frames):
    from minequad.mapping.posegraph import GraphError

    frames = rough_frames[:60]
    cfg = small_config(max_distance_m=1.5)
    cfg.odometry = "none"
    m = Mapper(cfg)
    truth, failed = [], 0
    undo = None
    for k, fr in enumerate(frames):
        for x in fr.imu:
            m.add_imu(x)
        for x in fr.odom:
            m.add_odom(x)
        if k == 20:
            undo = poison_next_edge(m.graph)
        try:
            m.process(fr.scan)
        except GraphError:
            failed += 1
            undo()
            assert len(m.graph) == len(m.keyframes) and len(m.track.stamps) == k
            continue
        truth.append(fr.truth)
    assert failed == 1 and len(m.graph) == len(m.keyframes) >= 4
    _, est = m.trajectory()
    assert metrics.ate_m(est, np.array(truth)) < 0.01


def test_mapping_node_survives_a_failed_graph_update_and_maps_without_odometry():
    from minequad.backends.sim import SimBackend, SimBackendConfig
    from minequad.mapping.node import MappingNode
    from minequad.messages import Mode, Twist
    from minequad.runtime import Bus

    # Rails across the way: without odometry a bare plane would leave the motion along it unseen.
    backend = SimBackend.from_terrain(
        "rails", fidelity="kinematic", config=SimBackendConfig().only(["lidar", "imu", "odom"])
    )
    robot = backend.robots()[0]
    bus = Bus()
    poses, graphs = [], []
    bus.subscribe(topics.MAP_POSE.of(robot), poses.append)
    bus.subscribe(topics.MAP_POSE_GRAPH.of(robot), graphs.append)
    cfg = MapperConfig()
    cfg.odometry = "none"
    cfg.keyframe.max_distance_m = 0.4
    node = MappingNode(backend, robot, bus, cfg)
    m = node.mapper
    backend.set_mode(robot, Mode.WALK)
    backend.send_twist(robot, Twist(0.5, 0.0, 0.0))
    start = backend.state(robot).pose.position.copy()
    backend.advance(backend.clock.now() + 2.0)
    assert node.odom_messages == 0 and not m._odom  # not subscribed
    n_kf = len(m.keyframes)
    assert n_kf >= 2 and len(m.graph) == n_kf
    undo = poison_next_edge(m.graph)  # the next keyframe's update: GTSAM itself fails on it
    n_poses, graph_before, track_before = len(poses), m.graph.poses(), len(m.track.stamps)
    while node.graph_errors == 0:
        backend.advance(backend.clock.now() + 0.1)
        assert len(m.track.stamps) < track_before + 10
    assert len(m.keyframes) == len(m.graph) == len(graph_before)  # the last good graph, unchanged
    assert all(np.allclose(m.graph.pose(i), p) for i, p in graph_before.items())
    assert len(poses) == n_poses + len(m.track.stamps) - track_before  # no pose for the dropped sweep
    assert node.stats()["graph_errors"] == 1 and node.stats()["dropped_sweeps"] == 1
    undo()
    backend.advance(backend.clock.now() + 1.0)
    assert len(m.keyframes) > len(graph_before) and len(m.keyframes) == len(m.graph)
    truth = backend.state(robot).pose.position - start
    est = m.pose()[:3, 3] - m.initial_pose[:3, 3]
    assert np.linalg.norm(truth) > 1.0 and abs(est[0] - truth[0]) < 0.15  # still tracking the walk
    assert all(k in m.graph.poses() for k in m.track.keyframe) and np.all(np.isfinite(m.trajectory()[1]))
    backend.close()
