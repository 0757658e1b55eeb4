"""The mapper's hot path gives the same results on every implementation: the numpy reference, the
numba kernels, torch on the CPU (and torch on CUDA where a GPU exists)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from minequad.geometry import exp_se3
from minequad.mapping import synthetic as sy
from minequad.mapping.config import IcpConfig, MapperConfig
from minequad.mapping.geometry import Projection
from minequad.mapping.icp import register
from minequad.mapping.keyframe import Keyframe
from minequad.mapping.mapper import Mapper
from minequad.mapping.ops import make_ops, resolve_device
from minequad.sensors.lidar import LidarConfig, beam_angles

DEVICES = ["numpy", "numba", "cpu"] + (["cuda"] if torch.cuda.is_available() else [])
CFG = LidarConfig(beams=32, columns=512, noise=False)


@pytest.fixture(scope="module")
def scene():
    cl = np.array([[0.0, 0, 0], [25, 0, 0], [40, 8, 0.5]])
    caster, _ = sy.caster_for(*sy.tunnel_mesh(cl, roughness_m=0.15, seed=3))
    el, az = beam_angles(CFG)
    return caster, Projection(el, az)


def cast(caster, proj: Projection, pose: np.ndarray, noise: float = 0.0) -> np.ndarray:
    dirs = proj.directions.reshape(-1, 3) @ pose[:3, :3].T
    dist, _ = caster.mesh.cast(np.broadcast_to(pose[:3, 3], dirs.shape), dirs, 60.0)
    r = np.where(np.isfinite(dist), dist, 0.0).reshape(proj.shape)
    r = np.where(r > 0, r + noise * np.random.default_rng(7).standard_normal(r.shape), 0.0)
    return proj.points(r)[r > 0]


def keyframe(device: str, proj: Projection, caster, pose: np.ndarray) -> Keyframe:
    kf = Keyframe(0, 0.0, proj, pose, ops=make_ops(device))
    kf.integrate(cast(caster, proj, pose, noise=0.01))
    return kf


def test_auto_picks_cuda_only_where_it_exists_and_cuda_absent_is_a_clear_error():
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "numba")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="device: cuda requested"):
            Mapper(MapperConfig(device="cuda"))
    with pytest.raises(ValueError, match="device: expected one of"):
        resolve_device("tpu")


@pytest.mark.parametrize("device", DEVICES[1:])
def test_icp_and_keyframe_update_match_the_numpy_reference(scene, device):
    caster, proj = scene
    t0 = exp_se3(np.array([0.0, 0.0, 0.0, 8.0, 0.2, 1.1]))
    ref, other = keyframe("numpy", proj, caster, t0), keyframe(device, proj, caster, t0)
    np.testing.assert_array_equal(other.depth, ref.depth)
    np.testing.assert_array_equal(other.confidence, ref.confidence)

    rel = exp_se3(np.array([0.01, -0.008, 0.05, 0.6, -0.15, 0.04]))
    src = cast(caster, proj, t0 @ rel, noise=0.01).astype(np.float32)
    # A second sweep fused from a slightly wrong pose: averaging, disagreement and replacement.
    counts = [kf.integrate(src, rel @ exp_se3(np.array([0, 0, 0.002, 0.03, 0, 0]))) for kf in (ref, other)]
    assert counts[0] == counts[1] and counts[0]["agree"] > 1000 and counts[0]["disagree"] > 10
    np.testing.assert_array_equal(other.depth, ref.depth)
    np.testing.assert_array_equal(other.confidence, ref.confidence)
    assert other.coverage(src, rel) == ref.coverage(src, rel)

    guess = exp_se3(np.array([-0.01, 0.01, -0.03, 0.2, 0.1, -0.05])) @ rel
    params = IcpConfig(max_iterations=10)
    a, b = register(ref, src[::3], guess, params), register(other, src[::3], guess, params)
    assert a.ok and a.iterations == b.iterations and a.n_inliers == b.n_inliers
    np.testing.assert_allclose(b.transform, a.transform, rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.normal_matrix, a.normal_matrix, rtol=1e-10, atol=1e-8)
    assert abs(a.rms_m - b.rms_m) < 1e-12

    # A new keyframe re-rendered from this one 1.2 m on.
    step = exp_se3(np.array([0.0, 0.0, 0.04, 1.2, 0.05, 0.0]))
    seeded = []
    for kf, dev in ((ref, "numpy"), (other, device)):
        new = Keyframe(1, 0.1, proj, kf.pose @ step, ops=make_ops(dev))
        new.seeded_from(kf, step)
        seeded.append(new)
    assert (seeded[0].depth > 0).mean() > 0.5
    np.testing.assert_array_equal(seeded[1].depth, seeded[0].depth)
    np.testing.assert_array_equal(seeded[1].confidence, seeded[0].confidence)


def test_non_uniform_beam_elevations_project_alike(scene):
    caster, _ = scene
    el, az = beam_angles(CFG)
    el = np.sign(el) * np.abs(el) ** 1.3 / np.abs(el).max() ** 0.3  # denser near the horizon
    proj = Projection(el, az)
    assert not proj._uniform_el
    t0 = exp_se3(np.array([0.0, 0.0, 0.0, 8.0, 0.2, 1.1]))
    kfs = [keyframe(d, proj, caster, t0) for d in DEVICES]
    src = cast(caster, proj, t0 @ exp_se3(np.array([0, 0, 0.02, 0.4, 0, 0])))
    guess = exp_se3(np.array([0, 0, 0.01, 0.3, 0.05, 0.0]))
    res = [register(kf, src[::2], guess, IcpConfig(max_iterations=8)) for kf in kfs]
    for kf, r in zip(kfs[1:], res[1:], strict=True):
        np.testing.assert_array_equal(kf.depth, kfs[0].depth)
        np.testing.assert_allclose(r.transform, res[0].transform, rtol=0, atol=1e-10)


def test_mapped_trajectory_is_the_same_on_every_device():
    cl = np.array([[0.0, 0, 0], [14, 0, 0], [24, 5, 0.3]])
    caster, refl = sy.caster_for(*sy.tunnel_mesh(cl, roughness_m=0.15, seed=9))
    lidar = LidarConfig(beams=32, columns=512)
    frames = list(sy.simulate(sy.Traverse(cl, 1.2), caster, refl, 3.5, lidar=lidar))
    out = {}
    for dev in DEVICES:
        cfg = MapperConfig(device=dev)
        cfg.icp.col_step, cfg.keyframe.max_distance_m = 4, 1.5
        m = Mapper(cfg)
        for fr in frames:
            for x in fr.imu:
                m.add_imu(x)
            for x in fr.odom:
                m.add_odom(x)
            m.process(fr.scan)
        out[dev] = (m.trajectory()[1], len(m.keyframes))
    ref, n_kf = out["numpy"]
    assert n_kf >= 3  # the run crossed keyframes (seeding and graph updates took part)
    for dev in DEVICES[1:]:
        assert out[dev][1] == n_kf
        np.testing.assert_allclose(out[dev][0], ref, rtol=0, atol=1e-9)
