"""Robot models as specs (minequad.robot.model): the Vision 60's, its MJCF files, and a second model."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from minequad.config import load_config
from minequad.errors import UserError
from minequad.messages import Mode, Twist
from minequad.robot import MODELS, VISION60, RobotConfig, RobotSpec, World, robot_model
from minequad.robot import kinematics as K
from minequad.robot.arena import make_terrain
from minequad.robot.model import model_dir

SHORT = 0.25  # thigh and shank of the second model (the Vision 60's are 0.34 m)


def short_legged(tmp_path):
    """A Vision 60 with 0.25 m thighs and shanks: its own MJCF in its own model directory, and its spec."""
    text = VISION60.mjcf.read_text()
    assert text.count('-0.34"') == 24  # per leg: shank body, toe, visual toe, foot site, two visual links
    for old, new in (('-0.34"', f'-{SHORT}"'), ('-0.32"', '-0.23"'), ('-0.27"', '-0.2"')):
        text = text.replace(old, new)
    path = tmp_path / "short60" / "short60.xml"
    path.parent.mkdir()
    path.write_text(text)
    legs = dataclasses.replace(VISION60.legs, thigh=SHORT, shank=SHORT)
    return dataclasses.replace(VISION60, name="short60", mjcf=path, legs=legs)


def test_vision60_spec_is_its_mjcf():
    assert robot_model("vision60") is VISION60 and VISION60.mjcf == model_dir("vision60") / "vision60.xml"
    m = mujoco.MjModel.from_xml_path(str(VISION60.mjcf))
    VISION60.check(m)
    assert [m.joint(i).name for i in range(m.njnt)] == list(VISION60.joint_names)
    assert [m.actuator(i).name for i in range(m.nu)] == list(VISION60.joint_names)
    wrong = dataclasses.replace(VISION60, legs=dataclasses.replace(VISION60.legs, shank=0.3),
                                joint_range=((-0.7, 0.7), (-1.4, 2.9), (-2.9, -0.05)))
    with pytest.raises(UserError, match=r"vision60\.xml: robot model vision60: joint FL_knee: range .* "
                                         r"shank is \(0, 0, -0.34\)"):
        wrong.check(m)
    with pytest.raises(ValueError, match="front-left, rear-left"):  # the gait's leg order is part of the spec
        dataclasses.replace(VISION60.legs, abduction=VISION60.legs.abduction[::-1])


def test_home_keyframe_and_standalone_scene():
    m = mujoco.MjModel.from_xml_path(str(VISION60.mjcf))
    home = m.key("home")
    q_stand = K.inverse(VISION60.legs, K.nominal_feet(VISION60.legs, RobotConfig().gait.stand_height)).ravel()
    assert np.allclose(home.qpos, q_stand, atol=1e-6) and np.allclose(home.ctrl, q_stand, atol=1e-6)
    scene = mujoco.MjModel.from_xml_path(str(VISION60.mjcf.parent / "scene.xml"))
    assert scene.nq == 19 and scene.geom("floor").type == mujoco.mjtGeom.mjGEOM_PLANE
    assert mujoco.mjtLightType.mjLIGHT_DIRECTIONAL in scene.light_type  # a sky light besides the headlight
    d = mujoco.MjData(scene)
    mujoco.mj_resetDataKeyframe(scene, d, scene.key("vision60/home").id)
    mujoco.mj_forward(scene, d)
    toes = np.array([d.site(f"vision60/{f}").xpos for f in VISION60.feet])
    assert np.allclose(toes[:, 2], VISION60.legs.toe_radius, atol=1e-5)  # standing on the floor
    # the world composes the robot without the keyframe (it has no free-joint values): none in missions
    assert World.terrain("flat", fidelity="kinematic").model.nkey == 0


def test_unknown_model_is_a_user_error():
    with pytest.raises(UserError, match=r"unknown robot model 'spot' \(known: vision60\)"):
        robot_model("spot")
    with pytest.raises(UserError, match=r"--set 'model=spot': model: .*unknown robot model 'spot'"):
        load_config(RobotConfig, None, ["model=spot"])
    with pytest.raises(UserError, match="unknown robot model 'spot'"):
        World(make_terrain("flat"), [RobotSpec("a", "kinematic", model="spot")])


def test_a_second_model_is_registered_and_walks_in_a_world(tmp_path, monkeypatch):
    short = short_legged(tmp_path)
    monkeypatch.setitem(MODELS, "short60", short)
    cfg = RobotConfig(model="short60")
    specs = [RobotSpec("a", "dynamic", pose=(0.0, 0.0, 0.0)),
             RobotSpec("b", "kinematic", pose=(0.0, 2.0, 0.0)),
             RobotSpec("c", "kinematic", pose=(0.0, -2.0, 0.0), model="vision60")]
    world = World(make_terrain("flat"), specs, cfg)
    m = world.model
    assert world.robot("a").robot_model is short and world.robot("c").robot_model is VISION60
    assert m.body("a/FL_shank").pos[2] == -SHORT and m.body("c/FL_shank").pos[2] == -0.34
    h = cfg.gait.stand_height
    for name in ("a", "b", "c"):  # every robot's IK used its own legs: toes on the ground at stand height
        r = world.robot(name)
        feet = np.array([r.site_pose(f).position for f in r.robot_model.feet])
        assert np.allclose(feet[:, 2], r.robot_model.legs.toe_radius, atol=2e-3), (name, feet[:, 2])
        assert abs(r.state().pose.position[2] - h) < 1e-6
    for name in ("a", "b"):
        world.robot(name).set_mode(Mode.WALK)
        world.robot(name).command(Twist(0.4, 0.0, 0.0))
    world.step(3.0)
    for name in ("a", "b"):  # the dynamic controller balances short legs too
        s = world.robot(name).state()
        assert not s.fallen and s.pose.position[0] > 0.5 and abs(s.pose.position[2] - h) < 0.05, (name, s)
    assert np.allclose(world.robot("c").state().pose.position, [0.0, -2.0, h], atol=1e-6)


def test_a_spec_that_disagrees_with_its_mjcf_or_config_is_refused(tmp_path, monkeypatch):
    short = short_legged(tmp_path)
    monkeypatch.setitem(MODELS, "short60", short)
    monkeypatch.setitem(MODELS, "liar", dataclasses.replace(short, name="liar", mjcf=VISION60.mjcf))
    with pytest.raises(UserError, match=r"vision60\.xml: robot model liar: leg FL: thigh"):
        World(make_terrain("flat"), [RobotSpec("a", "kinematic")], RobotConfig(model="liar"))
    tall = RobotConfig(model="short60", gait={"stand_height": 0.6})
    with pytest.raises(UserError, match=r"gait\.stand_height 0\.6 m: out of reach of the short60's legs"):
        World(make_terrain("flat"), [RobotSpec("a", "kinematic")], tall)
    weak_xml = tmp_path / "weak.xml"
    weak_xml.write_text(short.mjcf.read_text().replace('forcerange="-87.5 87.5"', 'forcerange="-40 40"'))
    weak = dataclasses.replace(short, name="weak", mjcf=weak_xml, torque_limit=40.0)
    monkeypatch.setitem(MODELS, "weak", weak)
    with pytest.raises(UserError, match="tau_ff_max 87.5 N m: more than the weak's joint torque limit 40.0"):
        World(make_terrain("flat"), [RobotSpec("a", "dynamic")], RobotConfig(model="weak"))
    cfg = RobotConfig(model="weak", dynamic={"tau_ff_max": 30.0})
    assert World(make_terrain("flat"), [RobotSpec("a", "dynamic")], cfg).robot("a").qp.tau_max == 30.0
