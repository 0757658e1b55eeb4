"""minequad.geometry: quaternions, SE(3) and angle wrapping, against scipy where it has them."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from minequad import geometry as g
from minequad.messages import Pose


def _rotations() -> Rotation:
    rots = Rotation.random(200, random_state=np.random.default_rng(0))
    half_turns = Rotation.from_rotvec([[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi],
                                       np.pi * np.array([1.0, 1.0, 0.0]) / np.sqrt(2),
                                       np.pi * np.array([1.0, -2.0, 3.0]) / np.sqrt(14)])
    return Rotation.concatenate([rots, half_turns, Rotation.identity()])


def _wxyz(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array([w, x, y, z]) * (1 if w >= 0 else -1)


def test_quaternion_matrix_round_trip_matches_scipy():
    for r in _rotations():
        q = _wxyz(r)
        assert np.allclose(g.quat_to_matrix(q), r.as_matrix(), atol=1e-12)
        got = g.matrix_to_quat(r.as_matrix())
        assert got[0] >= 0 and (np.allclose(got, q, atol=1e-9) or np.allclose(got, -q, atol=1e-9))
        assert np.isclose(np.linalg.norm(got), 1.0)


def test_quaternion_product_and_conjugate_match_scipy():
    rots = _rotations()
    for a, b in zip(rots[:-1], rots[1:], strict=True):
        ab = g.quat_multiply(_wxyz(a), _wxyz(b))
        assert np.allclose(g.quat_to_matrix(ab), (a * b).as_matrix(), atol=1e-12)
        assert np.allclose(g.quat_to_matrix(g.quat_conjugate(_wxyz(a))), a.inv().as_matrix(), atol=1e-12)


@pytest.mark.parametrize("yaw", [0.0, 0.5, -2.9, np.pi / 2, -np.pi / 2, 3.1])
def test_yaw_of_quaternion(yaw):
    q = g.yaw_quat(yaw)
    assert np.allclose(g.quat_to_matrix(q), Rotation.from_euler("z", yaw).as_matrix(), atol=1e-12)
    assert np.isclose(g.quat_yaw(q), yaw)
    # the heading of a tilted body is its ZYX yaw, as scipy's intrinsic "ZYX" Euler angles give it
    r = Rotation.from_euler("ZYX", [yaw, 0.3, -0.2])
    assert np.isclose(g.quat_yaw(_wxyz(r)), yaw)


def test_yaw_of_a_half_turn():
    assert abs(g.quat_yaw(g.yaw_quat(np.pi))) == pytest.approx(np.pi)
    assert g.quat_yaw(_wxyz(Rotation.from_rotvec([np.pi, 0, 0]))) == pytest.approx(0.0, abs=1e-12)


def test_pose_matrix_round_trip_and_inverse():
    rng = np.random.default_rng(1)
    for r in _rotations():
        p = rng.normal(size=3) * 5
        t = g.pose_to_matrix(p, _wxyz(r))
        assert np.allclose(t[:3, :3], r.as_matrix(), atol=1e-12) and np.array_equal(t[:3, 3], p)
        assert np.array_equal(t[3], [0, 0, 0, 1])
        p2, q2 = g.matrix_to_pose(t)
        assert np.allclose(g.pose_to_matrix(p2, q2), t, atol=1e-12)
        inv = g.se3_inverse(t)
        assert np.allclose(inv, np.linalg.inv(t), atol=1e-12)
        assert np.allclose(inv @ t, np.eye(4), atol=1e-12)
    m = Pose.from_xy_yaw(1.0, -2.0, 2.5, z=0.3).matrix()
    assert np.array_equal(Pose.from_matrix(m).matrix(), g.pose_to_matrix(*g.matrix_to_pose(m)))


def test_transform_points_keeps_precision_and_matches_matrix_product():
    t = g.pose_to_matrix(np.array([1.0, 2.0, 3.0]), _wxyz(Rotation.from_rotvec([0.1, -0.4, 2.0])))
    pts = np.random.default_rng(2).normal(size=(50, 3))
    want = (t @ np.c_[pts, np.ones(50)].T).T[:, :3]
    assert np.allclose(g.transform_points(t, pts), want, atol=1e-12)
    assert g.transform_points(t, pts.astype(np.float32)).dtype == np.float32


def test_exp_log_adjoint_and_angle():
    rng = np.random.default_rng(3)
    for _ in range(50):
        xi = np.concatenate([rng.normal(size=3) * 0.8, rng.normal(size=3)])
        t = g.exp_se3(xi)
        assert np.allclose(g.log_se3(t), xi, atol=1e-9)
        assert np.isclose(g.rotation_angle(t), np.linalg.norm(xi[:3]))
        # exp_se3 is exact in rotation and first order in the coupling: the adjoint holds to first order
        eta = rng.normal(size=6) * 1e-5
        assert np.allclose(g.exp_se3(g.adjoint(t) @ eta) @ t, t @ g.exp_se3(eta), atol=1e-8)
    assert g.rotation_angle(g.exp_se3(np.array([0.0, np.pi, 0, 0, 0, 0]))) == pytest.approx(np.pi)


def test_wrap_angle_half_open_interval():
    a = np.array([-np.pi, np.pi, 3 * np.pi, -3 * np.pi, 0.0, 7.0, -7.0, 1e-12 - np.pi])
    w = g.wrap_angle(a)
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    assert w[0] == -np.pi and w[1] == -np.pi  # pi itself wraps to -pi
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))
    assert isinstance(g.wrap_angle(4.0), float) and g.wrap_angle(4.0) == pytest.approx(4.0 - 2 * np.pi)


def test_interpolate_pose_matches_scipy_slerp():
    from scipy.spatial.transform import Slerp

    rots = _rotations()
    rng = np.random.default_rng(4)
    for ra, rb in zip(rots[:40], rots[1:41], strict=True):
        a = g.pose_to_matrix(rng.normal(size=3), _wxyz(ra))
        b = g.pose_to_matrix(rng.normal(size=3), _wxyz(rb))
        for s in (0.0, 0.3, 1.0):
            m = g.interpolate_pose(a, b, s)
            want = Slerp([0.0, 1.0], Rotation.concatenate([ra, rb]))([s]).as_matrix()[0]
            assert np.allclose(m[:3, :3], want, atol=1e-9)
            assert np.allclose(m[:3, 3], (1 - s) * a[:3, 3] + s * b[:3, 3])
    assert np.allclose(g.interpolate_pose(a, b, 1.0), b, atol=1e-9)
