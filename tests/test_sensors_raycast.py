"""Ray casting and the LiDAR/ToF models in scenes with known geometry."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import trimesh

from minequad.sensors import lidar, tof
from minequad.sensors.motion import PoseHistory
from minequad.sensors.raycast import (
    BodyCaster,
    MeshScene,
    RayCaster,
    geom_triangles,
    mesh_model,
    mj_multiray_cast,
)

HALF = np.array([5.0, 3.0, 1.5])  # box room 10 x 6 x 3 m centred on the origin


def caster_for(mesh: trimesh.Trimesh, material: int = 0) -> RayCaster:
    f = len(mesh.faces)
    return RayCaster(mesh.vertices, mesh.faces, np.full(f, material), np.full(f, -1), ["rock"])


@pytest.fixture(scope="module")
def box_room() -> RayCaster:
    return caster_for(trimesh.creation.box(2 * HALF))


def box_range(p: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Exact distance from points p (N,3) inside the box along unit d (N,3) to its walls."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.sign(d) * HALF - p) / d
    t[~np.isfinite(t) | (t < 0)] = np.inf
    return t.min(axis=1)


def random_dirs(n: int, seed: int = 0) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_box_room_exact_ranges(box_room):
    p = np.array([1.0, -0.5, 0.2])
    d = random_dirs(5000)
    hits = box_room.cast(p, d)
    assert hits.hit.all()
    np.testing.assert_allclose(hits.distance, box_range(np.broadcast_to(p, d.shape), d), atol=1e-5)
    # Incidence: |cos| between ray and the wall normal it hit.
    axis = np.argmin(np.where(np.abs(d) > 0, (np.sign(d) * HALF - p) / d, np.inf), axis=1)
    np.testing.assert_allclose(hits.cos_incidence, np.abs(d[np.arange(len(d)), axis]), atol=1e-6)


def test_cylinder_ranges_and_max_range():
    radius, n = 3.0, 720
    cyl = trimesh.creation.cylinder(radius=radius, height=40.0, sections=n)
    c = caster_for(cyl)
    az = np.linspace(-np.pi, np.pi, 1000, endpoint=False)
    d = np.stack([np.cos(az), np.sin(az), np.zeros_like(az)], 1)
    hits = c.cast(np.zeros(3), d)
    # A regular n-gon lies between its apothem and its circumradius.
    assert (hits.distance >= radius * np.cos(np.pi / n) - 1e-5).all()
    assert (hits.distance <= radius + 1e-5).all()
    short = c.cast(np.zeros(3), d, max_range=2.0)
    assert not short.hit.any()


def test_embree_matches_mj_multiray(box_room):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=4.0)
    c = caster_for(mesh)
    model = mesh_model(mesh.vertices, mesh.faces)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    origin = np.array([0.5, -1.0, 0.3])
    d = random_dirs(2000, seed=1)
    ref = mj_multiray_cast(model, data, origin, d)
    ours = c.cast(origin, d).distance
    assert np.isfinite(ref).all()
    assert np.abs(ours - ref).max() < 1e-3


def pose_robots(model: mujoco.MjModel, data: mujoco.MjData, rng: np.random.Generator) -> None:
    """Every robot moved near its start, tilted and yawed, its legs at random joint angles."""
    J = mujoco.mjtJoint
    for j in range(model.njnt):
        a = model.jnt_qposadr[j]
        if model.jnt_type[j] == J.mjJNT_FREE:
            data.qpos[a:a + 3] = model.qpos0[a:a + 3] + rng.normal(scale=[0.3, 0.3, 0.05])
            q = rng.normal(size=4) * [1.0, 0.1, 0.1, 1.0]
            data.qpos[a + 3:a + 7] = q / np.linalg.norm(q)
        elif model.jnt_type[j] == J.mjJNT_HINGE:
            data.qpos[a] = rng.uniform(*model.jnt_range[j]) if model.jnt_limited[j] else rng.uniform(-1, 1)
    mujoco.mj_kinematics(model, data)


def rebuilt_scene_cast(bodies: BodyCaster, origins: np.ndarray, directions: np.ndarray,
                       max_range: np.ndarray, exclude_robot: int):
    """The reference: one Embree scene of the other robots' geoms moved to their live poses."""
    m, d = bodies.model, bodies.data
    verts, faces, face_geom, n = [], [], [], 0
    for g in np.flatnonzero((bodies.geom_robot >= 0) & (bodies.geom_robot != exclude_robot)):
        v, f = geom_triangles(m, int(g))
        verts.append(v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g])
        faces.append(f + n)
        face_geom.append(np.full(len(f), g))
        n += len(v)
    scene = MeshScene(np.concatenate(verts), np.concatenate(faces))
    dist, face = scene.cast(origins, directions, max_range)
    hit = face >= 0
    robot = np.where(hit, bodies.geom_robot[np.concatenate(face_geom)[face]], -1)
    cos_inc = np.where(hit, np.abs(np.einsum("ij,ij->i", scene.face_normals[face], directions)), 0.0)
    return dist, robot, cos_inc


def test_body_caster_matches_rebuilt_world_scene():
    # Rays moved into each body's frame hit what a scene of the triangles moved to the world hits.
    from minequad.robot.world import World

    world = World.terrain("flat", n_robots=3, fidelity="kinematic")
    m, d = world.model, world.data
    bodies = BodyCaster(m, d, list(world.robots))
    rng = np.random.default_rng(4)
    misses = limited = hits = 0
    seen: set[int] = set()
    for pose in range(4):
        pose_robots(m, d, rng)
        me = pose % 3
        origin = world.robot(f"robot{me + 1}").site_pose("lidar").position
        aims = [world.robot(f"robot{k + 1}").body_pose().position for k in range(3) if k != me]
        dirs = np.concatenate([a - origin + rng.normal(scale=0.3, size=(1500, 3)) for a in aims] +
                              [random_dirs(1000, seed=pose)])
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        origins = origin + rng.normal(scale=0.05, size=dirs.shape)  # a sweep's origins spread out
        max_range = rng.uniform(1.0, 3.0, len(dirs))
        dist, robot, cos_inc = bodies.cast(origins, dirs, max_range, exclude_robot=me)
        ref_d, ref_r, ref_c = rebuilt_scene_cast(bodies, origins, dirs, max_range, me)
        far, _, _ = bodies.cast(origins, dirs, 50.0, exclude_robot=me)
        hit = np.isfinite(ref_d)
        np.testing.assert_array_equal(np.isfinite(dist), hit)
        np.testing.assert_allclose(dist[hit], ref_d[hit], atol=1e-4)
        np.testing.assert_array_equal(robot, ref_r)
        np.testing.assert_allclose(cos_inc, ref_c, atol=1e-4)
        assert (dist[hit] <= max_range[hit]).all()
        seen |= set(robot[hit].tolist())
        hits += hit.sum()
        misses += (~np.isfinite(far)).sum()
        limited += (np.isfinite(far) & ~hit).sum()
    assert min(hits, misses, limited) > 500 and seen == {0, 1, 2}  # every case well represented


def spin_history(wz: float, vx: float, t0: float, t1: float) -> PoseHistory:
    h = PoseHistory()
    for t in np.arange(t0, t1 + 1e-9, 0.005):
        yaw = wz * t
        h.add(t, [vx * t, 0.0, 0.0], [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    return h


@pytest.mark.parametrize("wz, vx", [(2.0, 0.0), (0.0, 1.5), (1.0, 1.0)])
def test_lidar_motion_distortion_matches_analytic(box_room, wz, vx):
    cfg = lidar.LidarConfig(columns=512, noise=False)
    end = 0.3
    stamps = lidar.column_stamps(end, cfg)
    assert np.all(np.diff(stamps) > 0) and stamps[-1] == pytest.approx(end)
    assert stamps[-1] - stamps[0] == pytest.approx(0.1 * (1 - 1 / cfg.columns))
    hist = spin_history(wz, vx, 0.0, 0.4)
    pos, rot = hist.interpolate(stamps)
    refl = np.array([0.8, 0.3])
    scan = lidar.lidar_scan(box_room, pos, rot, end, cfg, refl, None)
    # Analytic: column c looks along yaw(t_c) + azimuth from (vx t_c, 0, 0).
    el = scan.elevations[:, None]
    yaw = wz * stamps[None, :] + scan.azimuths[None, :]
    d = np.stack([np.cos(el) * np.cos(yaw), np.cos(el) * np.sin(yaw), np.sin(el) * np.ones_like(yaw)], -1)
    p = np.broadcast_to(np.stack([vx * stamps, 0 * stamps, 0 * stamps], -1)[None], d.shape)
    expected = box_range(p.reshape(-1, 3), d.reshape(-1, 3)).reshape(scan.shape)
    np.testing.assert_allclose(scan.ranges, expected, atol=2e-4)
    # And it really is distorted: the sweep-end pose alone gives other ranges.
    p_end, r_end = hist.interpolate(np.full(cfg.columns, end))
    static = lidar.lidar_scan(box_room, p_end, r_end, end, cfg, refl, None)
    assert np.abs(static.ranges - scan.ranges).max() > 0.05


def test_lidar_noise_statistics():
    cfg = lidar.LidarConfig()
    rng = np.random.default_rng(3)
    n = 200_000
    r_true = np.full(n, 5.0)
    # Strong return (80 % at 5 m, normal incidence): precision is sigma_min.
    r, inten = lidar.returns(r_true, np.full(n, 0.8), np.ones(n), cfg, rng)
    ok = r > 0
    assert ok.mean() == pytest.approx(1 - cfg.dropout_prob, abs=2e-3)
    assert np.std(r[ok] - 5.0) == pytest.approx(cfg.range_sigma_min_m, rel=0.02)
    assert abs(np.mean(r[ok] - 5.0)) < 1e-3
    assert np.mean(inten[ok]) == pytest.approx(0.8 * 255, rel=0.01)
    # At the detection threshold half the returns are lost and precision is sigma_max.
    r_thr = np.sqrt(0.1 / cfg.min_signal)
    r, _ = lidar.returns(np.full(n, r_thr), np.full(n, 0.1), np.ones(n), cfg, rng)
    ok = r > 0
    assert ok.mean() == pytest.approx(0.5 * (1 - cfg.dropout_prob), abs=0.01)
    assert np.std(r[ok] - r_thr) == pytest.approx(cfg.range_sigma_max_m, rel=0.03)
    # Datasheet reach: 80 % target at 100 m mostly seen, a 10 % target at 60 m mostly not.
    far, _ = lidar.returns(np.full(n, 100.0), np.full(n, 0.8), np.ones(n), cfg, rng)
    dark, _ = lidar.returns(np.full(n, 60.0), np.full(n, 0.1), np.ones(n), cfg, rng)
    assert (far > 0).mean() > 0.8 and (dark > 0).mean() < 0.2
    # Grazing incidence is noisier than normal incidence at the same range.
    g, _ = lidar.returns(np.full(n, 5.0), np.full(n, 0.8), np.full(n, 0.2), cfg, rng)
    assert np.std(g[g > 0] - 5.0) > 1.3 * cfg.range_sigma_min_m
    # Blind zone and noise-free exactness.
    r, _ = lidar.returns(np.array([0.5, 3.0]), np.array([0.8, 0.8]), np.ones(2), cfg, None)
    assert r[0] == 0 and r[1] == pytest.approx(3.0)


def test_tof_depth_is_z_depth_with_one_percent_noise(box_room):
    cfg = tof.TofConfig()
    # Facing the +x wall from 2.5 m away: z-depth is 2.5 m on every pixel that sees that wall.
    pos = np.array([2.5, 0.0, 0.0])
    exact = tof.tof_depth(box_room, pos, np.eye(3), 1.0, cfg, np.array([0.8, 0.3]), None, frame="tof_left")
    k = exact.intrinsics
    assert exact.depth.shape == (171, 224)
    assert k.fx == pytest.approx(112 / np.tan(np.deg2rad(31)))
    centre = exact.depth[70:100, 90:130]
    np.testing.assert_allclose(centre, 2.5, atol=1e-5)
    noisy = tof.tof_depth(box_room, pos, np.eye(3), 1.0, cfg, np.array([0.8, 0.3]),
                          np.random.default_rng(0))
    err = noisy.depth[60:110, 80:140] / 2.5 - 1
    assert np.std(err) == pytest.approx(cfg.range_noise_frac, rel=0.1)
    # Past 4 m nothing reads: from the room's far end the +x wall is 8 m away.
    far = tof.tof_depth(box_room, np.array([-3.0, 0, 0]), np.eye(3), 1.0, cfg, np.array([0.8, 0.3]), None)
    assert (far.depth[70:100, 90:130] == 0).all()
