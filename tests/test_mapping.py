"""Unit tests of the atlas mapper's pieces on hand-made and ray-cast inputs."""

from __future__ import annotations

import numpy as np
import pytest

from minequad.geometry import exp_se3, log_se3, se3_inverse, transform_points
from minequad.mapping import degeneracy, export
from minequad.mapping import synthetic as sy
from minequad.mapping.config import IcpConfig, KeyframeConfig
from minequad.mapping.deskew import check_scan, deskew
from minequad.mapping.geometry import Projection
from minequad.mapping.icp import register
from minequad.mapping.keyframe import Keyframe
from minequad.mapping.posegraph import PoseGraph
from minequad.messages import LidarScan
from minequad.sensors.lidar import LidarConfig, beam_angles, column_stamps, lidar_scan

CFG = LidarConfig(beams=32, columns=512, noise=False)


@pytest.fixture(scope="module")
def tunnel():
    cl = np.array([[0.0, 0, 0], [25, 0, 0], [40, 8, 0.5]])
    v, f = sy.tunnel_mesh(cl, roughness_m=0.15, seed=3)
    return sy.caster_for(v, f)


@pytest.fixture(scope="module")
def projection():
    el, az = beam_angles(CFG)
    return Projection(el, az)


def cast_points(caster, proj: Projection, pose: np.ndarray) -> np.ndarray:
    """Undistorted sweep from ``pose``: points (N, 3) in the sensor frame."""
    dirs = proj.directions.reshape(-1, 3) @ pose[:3, :3].T
    dist, _ = caster.mesh.cast(np.broadcast_to(pose[:3, 3], dirs.shape), dirs, 60.0)
    r = np.where(np.isfinite(dist), dist, 0.0).reshape(proj.shape)
    return proj.points(r)[r > 0]


def pose_xyz(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    return exp_se3(np.array([0.0, 0.0, yaw, x, y, z]))


def test_icp_recovers_known_rigid_transform(tunnel, projection):
    caster, _ = tunnel
    t0 = pose_xyz(8.0, 0.2, 1.1)
    kf = Keyframe(0, 0.0, projection, t0)
    kf.integrate(cast_points(caster, projection, t0))
    true_rel = exp_se3(np.array([0.01, -0.008, 0.05, 0.6, -0.15, 0.04]))
    src = cast_points(caster, projection, t0 @ true_rel)
    guess = exp_se3(np.array([-0.01, 0.01, -0.03, 0.2, 0.1, -0.05])) @ true_rel
    res = register(kf, src[::2], guess, IcpConfig(max_iterations=15))
    err = log_se3(se3_inverse(true_rel) @ res.transform)
    before = log_se3(se3_inverse(true_rel) @ guess)
    assert res.ok and res.converged
    assert np.linalg.norm(err[:3]) < 1.5e-3 and np.linalg.norm(err[3:]) < 0.01
    assert np.linalg.norm(before[3:]) > 0.2  # it really had to move
    assert res.normal_matrix.shape == (6, 6)


def test_deskew_removes_rotation_distortion(tunnel, projection):
    caster, refl = tunnel
    rate = 1.5  # rad/s yaw: 8.6 degrees over the sweep
    t_end = 0.1
    stamps = column_stamps(t_end, CFG)
    pos = np.tile([8.0, 0.0, 1.1], (len(stamps), 1))
    rot = np.array([exp_se3(np.array([0, 0, rate * t, 0, 0, 0]))[:3, :3] for t in stamps])
    scan = lidar_scan(caster, pos, rot, t_end, CFG, refl, None)
    # Truth: every return in the frame of the first column.
    el, az = beam_angles(CFG)
    d = projection.directions
    world = np.einsum("wij,hwj->hwi", rot, d * scan.ranges[..., None])
    truth = world @ rot[0]  # R0^T (R_c p)
    valid = scan.ranges > 0
    imu_t = np.arange(0.0, 0.11, 0.005)
    gyro = np.tile([0.0, 0.0, rate], (len(imu_t), 1))
    fixed = deskew(scan, projection, imu_t, gyro)
    raw = deskew(scan, projection, np.zeros(0), np.zeros((0, 3)))
    e_fixed = np.linalg.norm(fixed.points - truth, axis=-1)[valid]
    e_raw = np.linalg.norm(raw.points - truth, axis=-1)[valid]
    assert np.percentile(e_raw, 90) > 0.2
    assert np.max(e_fixed) < 5e-3


def test_keyframe_update_averages_and_drops_confidence():
    proj = Projection(np.linspace(0.2, -0.2, 8), np.pi - 2 * np.pi * np.arange(32) / 32)
    kf = Keyframe(0, 0.0, proj, np.eye(4), KeyframeConfig(agree_abs_m=0.1, agree_rel=0.0))
    ray = proj.directions[3, 5]
    out = kf.integrate(ray[None] * 5.0)
    assert out["new"] == 1 and kf.depth[3, 5] == pytest.approx(5.0) and kf.confidence[3, 5] == 1
    kf.integrate(ray[None] * 5.06)
    assert kf.depth[3, 5] == pytest.approx(5.03, abs=1e-5) and kf.confidence[3, 5] == 2
    out = kf.integrate(ray[None] * 7.0)  # disagrees: confidence drops, range kept
    assert (
        out["disagree"] == 1 and kf.depth[3, 5] == pytest.approx(5.03, abs=1e-5) and kf.confidence[3, 5] == 1
    )
    out = kf.integrate(ray[None] * 7.0)  # no confidence left: the new range replaces it
    assert out["replaced"] == 1 and kf.depth[3, 5] == pytest.approx(7.0) and kf.confidence[3, 5] == 1
    assert kf.coverage(ray[None] * 7.0) == 1.0 and kf.coverage(ray[None] * 3.0) == 0.0


def test_corridor_normal_matrix_is_degenerate_along_axis(projection):
    cl = np.array([[0.0, 0, 0], [60, 0, 0]])
    v, f = sy.tunnel_mesh(cl, roughness_m=0.0, end_caps=False)
    caster, _ = sy.caster_for(v, f)
    t0 = pose_xyz(30.0, 0.0, 1.1)
    kf = Keyframe(0, 0.0, projection, t0)
    kf.integrate(cast_points(caster, projection, t0))
    src = cast_points(caster, projection, t0 @ pose_xyz(0.3, 0, 0))
    res = register(kf, src, pose_xyz(0.3, 0.0, 0.0), IcpConfig(max_iterations=4))
    dg = res.degeneracy
    assert dg.is_degenerate
    axes = dg.translation_axes()
    assert len(axes) >= 1 and abs(axes[0][0]) > 0.95  # the corridor axis
    # Along the axis the estimate stays at the guess (no jump), across it ICP still works.
    assert abs(res.transform[0, 3] - 0.3) < 1e-6
    rough = degeneracy.analyse(np.diag([50.0, 50, 50, 40, 40, 40]), 100.0, 5.0, 0.01)
    assert not rough.is_degenerate


def test_png_round_trip_is_lossless():
    rng = np.random.default_rng(0)
    q = rng.integers(0, 65535, size=(64, 512)).astype(np.uint16)
    q[rng.random(q.shape) < 0.2] = 0
    depth = q.astype(np.float64) * export.DEPTH_UNIT_M
    png = export.depth_to_png(depth, 1, 1)
    assert np.array_equal(export.png_to_raw(png), q)
    back = export.png_to_depth(png)
    assert np.array_equal(np.rint(back / export.DEPTH_UNIT_M).astype(np.uint16), q)
    smooth = np.tile(np.linspace(1, 30, 1024), (64, 1))
    small = export.depth_to_png(smooth, 1, 2)
    assert export.png_to_raw(small).shape == (64, 512)
    assert len(small) < smooth[:, ::2].size * 2  # compressed below raw 16-bit
    with pytest.raises(ValueError, match="finite"):
        export.depth_to_png(np.full((4, 4), np.nan), 1, 2)


def _square_loop(n_side: int = 10, step: float = 3.0):
    poses = []
    for k in range(4 * n_side):
        side, i = divmod(k, n_side)
        yaw = side * np.pi / 2
        start = [
            np.array([0, 0]),
            np.array([n_side * step, 0]),
            np.array([n_side * step, n_side * step]),
            np.array([0, n_side * step]),
        ][side]
        p = start + i * step * np.array([np.cos(yaw), np.sin(yaw)])
        poses.append(pose_xyz(p[0], p[1], 0.0, yaw))
    return poses


def test_loop_closure_pulls_drifted_graph_back():
    truth = _square_loop()
    bias = exp_se3(np.array([0, 0, 0.01, 0.03, 0, 0]))  # 0.6 degrees and 1 % scale per step
    cov = np.diag([1e-4] * 3 + [1e-3] * 3)

    def build(with_loop: bool, scale: float = 600.0) -> PoseGraph:
        g = PoseGraph()
        est = truth[0]
        g.add_node(0, est, fixed=True)
        for k in range(1, len(truth)):
            rel = se3_inverse(truth[k - 1]) @ truth[k] @ bias
            est = est @ rel
            g.add_node(k, est)
            g.add_edge(k - 1, k, rel, cov)
        if with_loop:
            rel = se3_inverse(truth[0]) @ truth[-1]
            # Kernel width: the drift the chain may have (6 m) over the closure's 1 cm sigma.
            g.add_edge(0, len(truth) - 1, rel, np.diag([1e-5] * 3 + [1e-4] * 3), "loop", robust_scale=scale)
        g.optimise(extra_iterations=3)
        return g

    def err(g: PoseGraph) -> float:
        return float(np.mean([np.linalg.norm(g.pose(k)[:3, 3] - truth[k][:3, 3]) for k in range(len(truth))]))

    drifted, closed = build(False), build(True)
    assert err(drifted) > 2.0
    assert err(closed) < 0.25 * err(drifted)
    # The kernel width matters: a closure judged far beyond plausible drift barely pulls.
    narrow = build(True, scale=1.0)
    assert err(narrow) > 0.8 * err(drifted)


def test_pose_graph_serialisation_and_topology():
    g = PoseGraph()
    poses = _square_loop(3)
    g.add_node(0, poses[0], 0.0, fixed=True)
    for k in range(1, len(poses)):
        g.add_node(k, poses[k], float(k))
        g.add_edge(k - 1, k, se3_inverse(poses[k - 1]) @ poses[k], np.eye(6) * 1e-4)
    g.add_edge(0, len(poses) - 1, se3_inverse(poses[0]) @ poses[-1], np.eye(6) * 1e-4, "loop")
    g.optimise()
    data = export.pose_graph_to_bytes(g, "robot2")
    robot, nodes, edges = export.read_pose_graph(data)
    assert robot == "robot2"
    assert len(data) < 80 * len(poses)  # ~60 bytes per keyframe: shared often
    for k, (stamp, p) in nodes.items():
        assert stamp == float(k) and np.allclose(p, g.pose(k), atol=1e-6)
    assert (0, len(poses) - 1, "loop") in edges
    topo = export.topological_graph(g)
    assert topo.number_of_nodes() == len(poses) and topo.number_of_edges() == len(poses)
    with pytest.raises(ValueError, match="pose graph"):
        export.read_pose_graph(data[:-3])
    # Version 1 (no robot name) still reads.
    head = 14 + 2 + len("robot2")  # header, name length, name
    v1 = b"MQPG" + (1).to_bytes(2, "little") + data[6:14] + data[head:]
    r1, n1, e1 = export.read_pose_graph(v1)
    assert r1 == "" and e1 == edges and all(np.array_equal(n1[k][1], nodes[k][1]) for k in nodes)
    with pytest.raises(ValueError, match="robot"):
        export.pose_graph_to_bytes(g, "robot/2")
    # The Bus message: the same graph, typed, poses in full precision.
    msg = export.pose_graph_message(g, "robot2", 7.5)
    assert (msg.robot, msg.stamp, msg.node_ids.tolist()) == ("robot2", 7.5, sorted(nodes))
    assert all(np.allclose(m, g.pose(k), atol=1e-12) for k, m in msg.matrices().items())
    assert sorted(zip(map(tuple, msg.edges.tolist()), msg.kinds, strict=True)) == sorted(
        ((i, j), k) for i, j, k in edges
    )
    with pytest.raises(ValueError, match="robot"):
        export.keyframe_uid("", 3)


def test_bad_scans_get_clear_errors(projection):
    w = projection.shape[1]
    el, az = projection.elevations, projection.azimuths

    def scan(r, cols=w):
        return LidarScan(
            0.0,
            "lidar",
            r,
            np.zeros_like(r),
            np.linspace(0, 0.1, cols),
            el if r.shape[0] == len(el) else np.linspace(0.2, -0.2, r.shape[0]),
            az if cols == w else np.linspace(3, -3, cols),
        )

    good = np.full(projection.shape, 5.0, np.float32)
    nan = good.copy()
    nan[3, 4] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        check_scan(scan(nan), projection)
    with pytest.raises(ValueError, match="no returns"):
        check_scan(scan(np.zeros(projection.shape, np.float32)), projection)
    with pytest.raises(ValueError, match="does not match"):
        check_scan(scan(np.full((16, 64), 5.0, np.float32), 64), projection)
    with pytest.raises(ValueError, match="empty"):
        check_scan(scan(np.zeros((0, 64), np.float32), 64))
    with pytest.raises(ValueError, match="source"):
        kf = Keyframe(0, 0.0, projection, np.eye(4))
        register(kf, np.full((10, 3), np.nan), np.eye(4), IcpConfig())
    check_scan(scan(good), projection)
    assert transform_points(np.eye(4), np.ones((2, 3))).shape == (2, 3)


def test_attitude_factors_keep_a_biased_chain_level():
    truth = [pose_xyz(3.0 * k, 0.0, 0.0) for k in range(30)]
    bias = exp_se3(np.array([0.004, 0.003, 0.0, 0.0, 0.0, 0.0]))  # roll and pitch creep per edge

    def build(attitude: bool) -> PoseGraph:
        g = PoseGraph()
        est = truth[0]
        g.add_node(0, est, fixed=True)
        for k in range(1, len(truth)):
            rel = se3_inverse(truth[k - 1]) @ truth[k] @ bias
            est = est @ rel
            g.add_node(k, est)
            g.add_edge(k - 1, k, rel, np.diag([1e-6] * 3 + [1e-4] * 3))
            if attitude:  # the T265 sees gravity: its up, in the body, is the true one
                g.add_attitude(k, np.array([0.0, 0, 1]), truth[k][:3, :3].T[:, 2], 0.002)
        g.optimise(extra_iterations=2)
        return g

    def z_err(g: PoseGraph) -> float:
        return abs(g.pose(len(truth) - 1)[2, 3])

    assert z_err(build(False)) > 3.0
    assert z_err(build(True)) < 0.1 * z_err(build(False))


def test_configs_mapper_yaml_is_the_defaults():
    # configs/mapper.yaml says its values are the defaults: the model is their one home.
    from pathlib import Path

    from minequad.config import load_config
    from minequad.mapping.config import MapperConfig

    yaml = Path(__file__).resolve().parents[1] / "configs" / "mapper.yaml"
    assert load_config(MapperConfig, yaml).model_dump() == MapperConfig().model_dump()
