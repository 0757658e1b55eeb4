"""Vision 60 model, World API and both locomotion fidelities (minequad.robot)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from minequad.errors import UserError
from minequad.geometry import wrap_angle
from minequad.messages import Mode, Twist
from minequad.robot import VISION60, CommandError, RobotConfig, RobotSpec, World
from minequad.robot import kinematics as K
from minequad.robot.arena import make_terrain
from minequad.robot.balance import BalanceQP
from minequad.robot.config import CONFIG_YAML

MODEL_XML, LEGS = VISION60.mjcf, VISION60.legs


def tilt_deg(pose) -> float:
    return math.degrees(math.acos(np.clip(pose.rotation_matrix()[2, 2], -1, 1)))


def body_twist_over(world, robot, seconds: float, dt: float = 0.05) -> np.ndarray:
    """Average body-frame twist from displacements (what the benchmark calls achieved)."""
    acc = np.zeros(3)
    prev = robot.state().pose
    n = int(round(seconds / dt))
    for _ in range(n):
        world.step(dt)
        pose = robot.state().pose
        d = pose.position - prev.position
        c, s = math.cos(prev.yaw), math.sin(prev.yaw)
        dyaw = wrap_angle(pose.yaw - prev.yaw)
        acc += [c * d[0] + s * d[1], -s * d[0] + c * d[1], dyaw]
        prev = pose
    return acc / (n * dt)


# ---------------------------------------------------------------------------------------------- model


def test_model_matches_the_public_figures():
    m = mujoco.MjModel.from_xml_path(str(MODEL_XML))
    assert m.njnt == 12 and m.nu == 12
    assert [m.joint(i).name for i in range(3)] == ["FL_abduction", "FL_hip", "FL_knee"]
    assert [m.joint(3 * i).name[:2] for i in range(4)] == list(VISION60.leg_names)
    assert abs(m.body_subtreemass[1] - 51.0) < 1.0
    assert np.allclose(m.actuator_forcerange, [[-87.5, 87.5]] * 12)
    for leg, pos in zip(VISION60.leg_names, LEGS.abduction_pos, strict=True):
        assert np.allclose(m.body(f"{leg}_hip").pos, pos)
        assert np.allclose(m.geom(f"{leg}_toe").size[0], 0.035)
    for site in VISION60.sites:
        m.site(site)
    for cam in VISION60.cameras:
        m.camera(cam)
    assert m.light("headlight").type == mujoco.mjtLightType.mjLIGHT_SPOT
    baseline = np.linalg.norm(m.camera("zed_left").pos - m.camera("zed_right").pos)
    assert abs(baseline - 0.063) < 1e-6
    assert abs(m.camera("zed_left").fovy[0] - 54.0) < 1e-6
    vis = m.geom_group == 2
    assert np.all(m.geom_contype[vis] == 0) and np.all(m.geom_conaffinity[vis] == 0)
    assert np.all(m.geom_group[~vis] == 3)
    # cameras look along their site's x axis (MuJoCo cameras look along -z)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    for cam in VISION60.cameras:
        look = -d.cam_xmat[m.camera(cam).id].reshape(3, 3)[:, 2]
        assert np.allclose(look, d.site_xmat[m.site(cam).id].reshape(3, 3)[:, 0], atol=1e-6)


def test_kinematics_agree_with_mujoco():
    m = mujoco.MjModel.from_xml_path(str(MODEL_XML))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    q = np.stack([rng.uniform(-0.4, 0.4, 4), rng.uniform(-0.5, 1.5, 4), rng.uniform(-2.5, -0.3, 4)], 1)
    d.qpos[:] = q.ravel()
    mujoco.mj_kinematics(m, d)
    toes = np.array([d.site(foot).xpos for foot in VISION60.feet])
    assert np.allclose(K.forward(LEGS, q), toes, atol=1e-9)
    assert np.allclose(K.inverse(LEGS, toes), q, atol=1e-9)
    J = K.jacobian(LEGS, q)
    for j in range(3):
        dq = np.zeros((4, 3))
        dq[:, j] = 1e-6
        assert np.allclose((K.forward(LEGS, q + dq) - toes) / 1e-6, J[:, :, j], atol=1e-5)
    assert np.all(np.isfinite(K.inverse(LEGS, np.full((4, 3), 5.0))))  # out of reach: clamped, not NaN


def test_balance_qp_respects_friction_torque_and_contacts():
    qp = BalanceQP(mu=0.6, fz_max=800, tau_max=87.5)
    q = K.inverse(LEGS, K.nominal_feet(LEGS, 0.47))
    tmap = -K.jacobian(LEGS, q).transpose(0, 2, 1)  # trunk level: R = I
    r = K.nominal_feet(LEGS, 0.47)
    weight = np.array([0, 0, 51 * 9.81, 0, 0, 0])
    f = qp.solve(r, weight, np.ones(4, dtype=bool), tmap)
    assert np.allclose(f.sum(0), [0, 0, 51 * 9.81], atol=2.0)
    f = qp.solve(r, weight + [60, 0, 0, 0, 0, 0], np.array([True, False, False, True]), tmap)
    assert np.allclose(f[[1, 2]], 0.0)
    assert np.all(np.abs(f[:, :2]) <= 0.6 * f[:, 2:3] + 1e-2)
    assert np.all(np.abs(np.einsum("lij,lj->li", tmap, f)) <= 87.5 + 0.5)


def test_config_file_loads():
    from minequad.config import load_config

    cfg = load_config(RobotConfig, CONFIG_YAML)
    assert cfg.limits.vx == 1.5 and cfg.dynamic.physics_dt <= 0.002


# ---------------------------------------------------------------------------------------------- dynamic


def test_dynamic_robot_stands_still_for_10_s():
    world = World.terrain("flat")
    r = world.robot("robot1")
    start = r.state().pose
    heights = []
    for _ in range(20):
        world.step(0.5)
        heights.append(r.state().pose.position[2])
    s = r.state()
    assert not s.fallen and s.mode == Mode.STAND
    assert np.linalg.norm(s.pose.position[:2] - start.position[:2]) < 0.03
    assert abs(np.mean(heights) - RobotConfig().gait.stand_height) < 0.02 and np.ptp(heights) < 0.01
    assert tilt_deg(s.pose) < 2.0
    assert abs(world.time - 10.0) < 1e-6


@pytest.mark.parametrize("twist", [Twist(0.5, 0.0, 0.0), Twist(0.0, 0.0, 0.8)])
def test_dynamic_flat_tracking(twist):
    world = World.terrain("flat")
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    r.command(twist)
    world.step(3.0)
    got = body_twist_over(world, r, 3.0)
    want = np.array([twist.vx, twist.vy, twist.wz])
    assert not r.state().fallen
    assert np.all(np.abs(got - want) <= 0.1 * np.abs(want) + 0.03), got
    # the toes stay on the ground most of the time and never sink (soft, not spongy, contacts)
    assert world.data.contact.dist.min() > -0.015


def test_estop_sits_and_ignores_twists_until_cleared():
    cfg = RobotConfig()
    world = World.terrain("flat", config=cfg)
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    r.command(Twist(0.5, 0.0, 0.0))
    world.step(2.0)
    r.set_mode(Mode.ESTOP)
    assert r.command(Twist(1.0, 0.0, 0.5)) == Twist()
    world.step(3.0)
    p0 = r.state().pose.position.copy()
    assert r.command(Twist(1.0, 0.0, 0.0)) == Twist()
    world.step(1.0)
    s = r.state()
    assert s.mode == Mode.ESTOP and not s.fallen
    assert abs(s.pose.position[2] - cfg.gait.sit_height) < 0.04
    assert np.linalg.norm(s.pose.position[:2] - p0[:2]) < 0.03
    r.set_mode(Mode.STAND)  # cleared: it stands back up
    world.step(2.5)
    assert abs(r.state().pose.position[2] - cfg.gait.stand_height) < 0.03


def test_shove_that_topples_it_is_reported_within_half_a_second():
    cfg = RobotConfig()
    world = World.terrain("flat", config=cfg)
    r = world.robot("robot1")
    world.step(1.0)
    assert not r.state().fallen
    body = r.trunk_body
    world.data.xfrc_applied[body] = [0.0, 2500.0, 0.0, 600.0, 0.0, 0.0]  # sideways shove high on the trunk
    world.step(0.15)
    world.data.xfrc_applied[body] = 0.0
    toppled_at = None
    while world.time < 5.0:
        world.step(0.01)
        if toppled_at is None and tilt_deg(r.state().pose) > cfg.fall.tilt_deg:
            toppled_at = world.time
        if toppled_at is not None and r.state().fallen:
            break
    assert toppled_at is not None, "the shove did not topple the robot"
    assert r.state().fallen and world.time - toppled_at <= 0.5


def test_fallen_robot_on_its_belly_stands_back_up():
    world = World.terrain("flat")
    r = world.robot("robot1")
    world.step(0.5)
    r.fallen = True  # as after a fall: the controller goes limp and the trunk drops onto its belly
    world.step(3.0)
    assert r.state().pose.position[2] < 0.12 and r.state().fallen
    r.set_mode(Mode.STAND)
    world.step(3.5)
    s = r.state()
    assert not s.fallen and abs(s.pose.position[2] - RobotConfig().gait.stand_height) < 0.02
    assert tilt_deg(s.pose) < 3.0


# ---------------------------------------------------------------------------------------------- kinematic


@pytest.mark.parametrize("twist", [Twist(0.5, 0.0, 0.0), Twist(0.0, 0.3, 0.0), Twist(0.0, 0.0, 0.8)])
def test_kinematic_flat_tracking(twist):
    world = World.terrain("flat", fidelity="kinematic", seed=2)
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    r.command(twist)
    world.step(2.0)
    got = body_twist_over(world, r, 4.0)
    want = np.array([twist.vx, twist.vy, twist.wz])
    assert np.all(np.abs(got - want) <= 0.05 * np.abs(want) + 0.02), got
    # legs animate: toes move relative to the trunk, the trunk bobs
    z = []
    for _ in range(10):
        world.step(0.04)
        z.append(r.site_pose("lidar").position[2])
    assert np.ptp(z) > 0.003


def _trunk_speed_along_x(dt: float, seconds: float = 6.0) -> np.ndarray:
    world = World.terrain("flat", fidelity="kinematic", seed=5)
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    r.command(Twist(1.0, 0.0, 0.0))
    world.step(2.0)
    x = []
    for _ in range(int(seconds / dt)):
        world.step(dt)
        x.append(world.data.qpos[world.robot("robot1").qadr])
    return np.diff(x) / dt


def test_kinematic_slip_noise_does_not_depend_on_the_step():
    # White noise drawn per step would give accelerations ~ slip_std * v / step: huge at 5 ms.
    fine, coarse = _trunk_speed_along_x(0.005), _trunk_speed_along_x(0.02)
    accel_fine = np.percentile(np.abs(np.diff(fine)) / 0.005, 95)
    accel_coarse = np.percentile(np.abs(np.diff(coarse)) / 0.02, 95)
    assert accel_fine < 1.0 and accel_fine < 1.5 * accel_coarse, (accel_fine, accel_coarse)
    assert abs(fine.std() - coarse.std()) < 0.5 * max(fine.std(), coarse.std()) + 0.005
    assert 0.005 < coarse.std() < 0.1  # the robot does slip, about slip_std of its speed


def test_kinematic_robot_cannot_walk_through_a_wall():
    arena = make_terrain("flat")
    arena.mjcf_root.worldbody.add("geom", name="wall", type="box", size=[0.2, 3.0, 1.5], pos=[3.0, 0.0, 1.5],
                                  dclass="terrain")
    world = World(arena, [RobotSpec("scout", "kinematic")])
    r = world.robot("scout")
    r.set_mode(Mode.WALK)
    r.command(Twist(1.0, 0.0, 0.0))
    for _ in range(200):  # 10 s at 1 m/s would carry it 9 m
        world.step(0.05)
        front = r.state().pose.position[0] + 0.415
        assert front < 2.8 + 0.01, front
    assert r.state().twist.vx < 0.05 and not r.state().fallen
    # at an angle it slides along the rock instead of sticking
    r.command(Twist(0.5, 0.5, 0.0))
    y0 = r.state().pose.position[1]
    world.step(3.0)
    assert r.state().pose.position[1] - y0 > 0.5 and r.state().pose.position[0] + 0.415 < 2.81


def test_kinematic_robot_falls_off_an_edge_and_reports_it():
    arena = make_terrain("flat")
    arena.mjcf_root.find("geom", "ground").remove()
    arena.mjcf_root.worldbody.add("geom", name="ledge", type="box", size=[3.0, 3.0, 0.5],
                                  pos=[0.0, 0.0, -0.5], dclass="terrain")
    arena.mjcf_root.worldbody.add("geom", name="pit", type="plane", size=[20, 20, 0.1], pos=[0, 0, -3.0],
                                  dclass="terrain")
    world = World(arena, [RobotSpec("robot1", "kinematic")])
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    r.command(Twist(1.0, 0.0, 0.0))
    fell_at = None
    while world.time < 6.0:
        world.step(0.05)
        if r.state().fallen:
            fell_at = r.state().pose.position.copy()
            break
    assert fell_at is not None and 2.0 < fell_at[0] < 3.5
    assert fell_at[2] < -2.0  # it went down the hole rather than hovering over it
    r.set_mode(Mode.STAND)  # standing up is allowed where the ground under it is fine (the pit floor)
    assert not r.state().fallen


def test_kinematic_robot_topples_on_ground_too_steep():
    arena = make_terrain("flat")
    arena.mjcf_root.worldbody.add("geom", name="ramp", type="box", size=[3.0, 3.0, 0.2], pos=[4.5, 0, 0.0],
                                  euler=[0, -math.radians(40), 0], dclass="terrain")
    world = World(arena, [RobotSpec("robot1", "kinematic")])
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    r.command(Twist(0.8, 0.0, 0.0))
    world.step(8.0)
    assert r.state().fallen


# ---------------------------------------------------------------------------------------------- world


def test_kinematic_robots_cannot_walk_through_each_other():
    specs = [RobotSpec("alpha", "kinematic", pose=(0.0, 0.0, 0.0)),
             RobotSpec("bravo", "kinematic", pose=(3.0, 0.0, 0.0))]
    world = World(make_terrain("flat"), specs)
    a, b = world.robot("alpha"), world.robot("bravo")
    a.set_mode(Mode.WALK)
    a.command(Twist(1.0, 0.0, 0.0))
    for _ in range(120):  # 6 s at 1 m/s would carry alpha 5 m, through bravo
        world.step(0.05)
        gap = b.state().pose.position[0] - a.state().pose.position[0]
        assert gap > 0.8, gap  # trunks ~0.9 m long: nose to tail at most
    assert a.state().twist.vx < 0.05 and not a.state().fallen
    assert abs(b.state().pose.position[0] - 3.0) < 0.01  # the one standing is not pushed


def test_three_robots_share_a_world_without_name_clashes():
    specs = [RobotSpec("alpha", "dynamic"), RobotSpec("bravo", "kinematic"),
             RobotSpec("charlie", "kinematic")]
    world = World(make_terrain("flat"), specs)
    m = world.model
    names = [m.body(i).name for i in range(m.nbody)]
    assert len(names) == len(set(names))
    for spec in specs:
        assert f"{spec.name}/trunk" in names
        world.robot(spec.name).camera_name("zed_left")
        m.camera(f"{spec.name}/zed_left")
        m.light(f"{spec.name}/headlight")
    positions = np.array([world.robot(s.name).state().pose.position[:2] for s in specs])
    gaps = np.linalg.norm(positions[:, None] - positions[None], axis=-1)[np.triu_indices(3, 1)]
    assert gaps.min() > 1.0
    world.robot("bravo").set_mode(Mode.WALK)
    world.robot("bravo").command(Twist(0.5, 0.0, 0.0))
    world.step(2.0)
    after = np.array([world.robot(s.name).state().pose.position[:2] for s in specs])
    moved = np.linalg.norm(after - positions, axis=1)
    assert moved[1] > 0.5 and moved[0] < 0.05 and moved[2] < 0.01
    lidar = world.robot("bravo").site_pose("lidar")
    assert lidar.position[2] > world.robot("bravo").state().pose.position[2] + 0.15


def test_bad_commands_are_clamped_or_refused():
    world = World.terrain("flat", fidelity="kinematic")
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    with pytest.raises(ValueError, match="finite"):
        Twist(float("nan"), 0.0, 0.0)
    with pytest.raises(CommandError, match="Twist"):
        r.command((0.5, 0.0, 0.0))
    with pytest.raises(CommandError, match="Mode"):
        r.set_mode("walk")
    assert r.command(Twist(5.0, -2.0, 3.0)) == Twist(1.5, -0.5, 1.0)
    world.step(0.1)  # smoothed, never jumped: at most accel * dt after 0.1 s
    assert r.state().twist.vx <= RobotConfig().limits.accel_xy * 0.1 + 1e-6
    with pytest.raises(UserError, match="unique"):
        World(make_terrain("flat"), [RobotSpec("a"), RobotSpec("a")])
    with pytest.raises(UserError, match="prefix"):
        World(make_terrain("flat"), [RobotSpec("robot/1")])
    with pytest.raises(UserError, match="fidelity"):
        World(make_terrain("flat"), [RobotSpec("a", "magic")])
    with pytest.raises(UserError, match="terrain"):
        make_terrain("lava")
