"""Frames of the fused cloud and the node's bookkeeping: extrinsics, pose lookup by stamp, levelling."""

import numpy as np
import pytest

from minequad.geometry import transform_points
from minequad.messages import Pose
from minequad.planning import cloud
from minequad.planning import synthetic as syn
from minequad.planning.node import PoseHistory


def rpy_pose(x, y, z, roll, pitch, yaw):
    from scipy.spatial.transform import Rotation

    qx, qy, qz, qw = Rotation.from_euler("xyz", [roll, pitch, yaw]).as_quat()
    return Pose(np.array([x, y, z]), np.array([qw, qx, qy, qz]))


def test_compose_and_inverse_match_the_matrices():
    a, b = rpy_pose(1, 2, 0.5, 0.1, -0.2, 0.7), rpy_pose(-0.3, 0.2, 0.1, 0.0, 0.4, -1.0)
    assert np.allclose(cloud.compose(a, b).matrix(), a.matrix() @ b.matrix())
    assert np.allclose(cloud.inverse(a).matrix(), np.linalg.inv(a.matrix()))
    assert np.allclose(Pose.from_matrix(a.matrix()).matrix(), a.matrix())


def test_levelled_frame_removes_roll_and_pitch_but_keeps_yaw():
    body = rpy_pose(3.0, -1.0, 0.5, 0.2, -0.15, 0.9)
    floor_pt_world = np.array([4.0, -0.5, 0.0])
    sensor = Pose(np.array([0.2, 0.0, 0.1]))
    in_sensor = transform_points(np.linalg.inv(body.matrix() @ sensor.matrix()), floor_pt_world[None])
    (pts, T), = cloud.fused_parts(body, [(in_sensor, sensor)])
    p = transform_points(T, pts)[0]
    c, s = np.cos(0.9), np.sin(0.9)
    d = floor_pt_world - body.position
    assert p == pytest.approx([c * d[0] + s * d[1], -s * d[0] + c * d[1], -0.5], abs=1e-9)


def test_a_cloud_measured_earlier_lands_where_it_belongs_now():
    world_pt = np.array([[5.0, 0.3, 0.0]])
    sensor = Pose(np.array([0.1, 0.0, 0.2]))
    then, now = Pose.from_xy_yaw(0.0, 0.0, 0.0, z=0.5), Pose.from_xy_yaw(0.4, 0.1, 0.2, z=0.5)
    seen_then = transform_points(np.linalg.inv(then.matrix() @ sensor.matrix()), world_pt)
    seen_now = transform_points(np.linalg.inv(now.matrix() @ sensor.matrix()), world_pt)
    (p1, T1), = cloud.fused_parts(now, [(seen_then, sensor)], [then])
    (p2, T2), = cloud.fused_parts(now, [(seen_now, sensor)])
    assert transform_points(T1, p1) == pytest.approx(transform_points(T2, p2), abs=1e-9)


def test_pose_history_returns_the_nearest_stamp_and_forgets_old_ones():
    h = PoseHistory(horizon_s=1.0)
    for k in range(30):
        h.add(0.1 * k, Pose.from_xy_yaw(float(k), 0.0, 0.0))
    assert h.at(2.26).position[0] == 23.0
    assert h.at(2.24).position[0] == 22.0
    assert h.at(99.0).position[0] == 29.0
    assert h.at(0.0).position[0] in (19.0, 20.0)  # older than the 1 s horizon: the oldest kept
    assert h.latest().position[0] == 29.0


def test_tof_points_follow_the_site_frame_convention():
    # a floor 0.5 m below a camera pitched 45 deg down: every point must lie on it
    body = Pose.from_xy_yaw(0.0, 0.0, 0.0, z=0.5)
    ext = {"tof": Pose(np.array([0.0, 0.0, 0.0]), np.array([np.cos(np.pi / 8), 0.0, np.sin(np.pi / 8), 0.0]))}
    world = syn.BoxDrift(width=20.0, height=10.0)
    depth = syn.tof_depth(world, syn.compose(body, ext["tof"]), "tof")
    pts = transform_points(body.matrix() @ ext["tof"].matrix(), cloud.tof_points(depth, 10.0))
    assert len(pts) > 1000
    assert np.allclose(pts[:, 2], 0.0, atol=1e-5)
    assert pts[:, 0].min() > 0.0  # all ahead of the camera
    # image left (u < cx) is +y
    left = cloud.tof_points(syn.tof_depth(world, syn.compose(body, ext["tof"]), "tof"), 10.0)
    assert left[:, 1].max() > 0 and left[:, 1].min() < 0


def test_a_simulated_robots_mounts_compose_back_to_its_sites():
    pytest.importorskip("mujoco")
    from minequad.planning.node import SENSORS
    from minequad.robot.world import World

    world = World.terrain("flat", n_robots=1, fidelity="kinematic")
    robot = world.robot("robot1")
    robot.world.step(1.0)  # standing, walking: body-from-site stays the mount
    ext = robot.mounts()
    body = robot.body_pose()
    for s in (*SENSORS, "t265"):
        assert np.allclose(cloud.compose(body, ext[s]).matrix(), robot.site_pose(s).matrix(), atol=1e-9)
    assert ext["lidar"].position[2] > 0  # the OS-1 sits on top of the trunk
