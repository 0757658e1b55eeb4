"""Closed loop in the simulator (kinematic fidelity): the whole single-robot stack in a T-shaped drift.

The drift is built here from boxes: 19 m along +x into a cross drift (a T). The mapper is killed
mid-run; the robot must keep exploring on its own local planner and tunnel tracks without its trunk
touching a wall, say so in its state, and (slow test) come home over its breadcrumb trail. Both arms
of the cross drift end in rock: sent left, the robot must remember the right arm it did not take and
walk there from the dead end instead of going home (the paper's behaviour, kept as an option).
"""

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
mjcf = pytest.importorskip("dm_control.mjcf")

from minequad.backends.sim import SimBackend, SimBackendConfig  # noqa: E402
from minequad.exploration import mission as mi  # noqa: E402
from minequad.exploration.state_machine import State  # noqa: E402
from minequad.mapping.node import MappingNode  # noqa: E402
from minequad.robot.arena import ARENA_XML, Arena  # noqa: E402
from minequad.robot.world import RobotSpec, World  # noqa: E402
from minequad.runconfig import RunConfig  # noqa: E402
from minequad.stack.robot import needed_streams  # noqa: E402

WALLS = {  # name: (centre, half sizes)
    "wall_left": ((6.5, 2.2, 1.5), (9.5, 0.2, 1.6)),
    "wall_right": ((6.5, -2.2, 1.5), (9.5, 0.2, 1.6)),
    "wall_back": ((-3.2, 0.0, 1.5), (0.2, 2.4, 1.6)),
    "wall_far": ((20.2, 0.0, 1.5), (0.2, 15.4, 1.6)),
    "wall_near_l": ((15.8, 8.7, 1.5), (0.2, 6.5, 1.6)),
    "wall_near_r": ((15.8, -8.7, 1.5), (0.2, 6.5, 1.6)),
    "wall_end_l": ((18.0, 15.2, 1.5), (2.4, 0.2, 1.6)),
    "wall_end_r": ((18.0, -15.2, 1.5), (2.4, 0.2, 1.6)),
}


def tee_arena() -> Arena:
    root = mjcf.from_path(str(ARENA_XML))
    root.model = "tee"
    wb = root.worldbody
    wb.add("geom", name="ground", type="plane", size=[40, 40, 0.1], dclass="terrain")
    for name, (c, h) in WALLS.items():
        wb.add("geom", name=name, type="box", size=list(h), pos=list(c), dclass="terrain")
    wb.add("geom", name="roof", type="box", size=[12.5, 15.6, 0.1], pos=[8.5, 0, 3.1], dclass="terrain")
    return Arena(name="tee", mjcf_root=root, start_xy_yaw=(0.0, 0.0, 0.0))


@pytest.fixture
def killable_mapper(monkeypatch):
    """Mappers whose ids are put in the returned set stop taking sensor messages from then on: the
    mapping subsystem dies, as when the launch manager loses its process on the robot."""
    dead: set[int] = set()
    for name in ("_on_lidar", "_on_imu", "_on_odom"):
        orig = getattr(MappingNode, name)
        monkeypatch.setattr(MappingNode, name,
                            lambda self, msg, orig=orig: None if id(self) in dead else orig(self, msg))
    return dead


def kill(ex, dead: set[int]) -> None:
    dead.add(id(ex.robot.mapper))
    ex.robot.exploration.event(ex.backend.clock.now(), "mapper killed")


def mission(time_limit: float, turns, cfg: RunConfig | None = None):
    world = World(tee_arena(), [RobotSpec("robot1", "kinematic", seed=1)])
    cfg = cfg or RunConfig()
    be = SimBackend(world, SimBackendConfig(seed=3).only(needed_streams(cfg)))
    return mi.assemble(be, time_limit, turns, cfg)


def clearance_probe(m):
    be = m.backend
    world = be.world  # the test looks below the Backend at the simulated world
    robot = world.robot("robot1")
    mdl, d = world.model, world.data
    trunk = [g for g in robot.geom_ids if mdl.geom_contype[g] != 0]
    walls = [mdl.geom(n).id for n in WALLS]
    worst = [np.inf]

    def on_sample(t, m):
        for g in trunk:
            for w in walls:
                worst[0] = min(worst[0], mujoco.mj_geomDistance(mdl, d, g, w, 1.0, None))

    return worst, on_sample


def test_mapper_killed_mid_run_the_robot_keeps_exploring_without_touching_a_wall(killable_mapper):
    m = mission(60.0, ["L"])
    r = m.robot
    worst, probe = clearance_probe(m)
    mi.run(m, 4.0, on_sample=probe)
    assert r.mapper_link.healthy(m.backend.clock.now(), 2.0)  # the mapper was running ...
    x_kill = m.trace.true[-1][0]
    mi.run(m, 0.5, on_sample=probe)
    kill(m, killable_mapper)
    mi.run(m, 8.5, on_sample=probe)
    t = m.backend.clock.now()
    assert not r.mapper_link.healthy(t, 2.0)  # ... and is dead now
    assert "[mapper failed]" in r.exploration.state_label and r.sm.state is State.EXPLORE
    x_end = m.trace.true[-1][0]
    assert x_end - x_kill > 2.0  # kept going down the drift on the local planner and tunnel tracks
    assert worst[0] > 0.05
    assert not any(s == "MOVEBASE" for s in m.trace.state)


@pytest.mark.slow
def test_mapper_killed_the_robot_takes_the_left_branch_and_comes_home_on_breadcrumbs(killable_mapper):
    m = mission(45.0, ["L"])
    r = m.robot
    worst, probe = clearance_probe(m)
    mi.run(m, 8.0, on_sample=probe)
    kill(m, killable_mapper)
    mi.run(m, 112.0, on_sample=probe)
    assert r.exploration.explorer.taken == ["L"]
    ys = np.array([p[1] for p in m.trace.true])
    assert ys.max() > 3.0  # went into the left arm of the T
    assert r.exploration.nav_frame == "odom"  # returned over the breadcrumb trail
    assert r.sm.state is State.ATBASE
    assert np.hypot(*m.trace.true[-1][:2]) < 3.0
    assert worst[0] > 0.05


def until(m, done, limit_s: float, step_s: float = 2.0) -> bool:
    t = 0.0
    while t < limit_s:
        mi.run(m, step_s)
        t += step_s
        if done():
            return True
    return False


def test_from_the_dead_end_of_the_left_arm_the_robot_walks_to_the_right_arm_it_remembered():
    m = mission(300.0, ["L"])
    r = m.robot
    ys = lambda: np.array([p[1] for p in m.trace.true])  # noqa: E731
    assert until(m, lambda: ys().max() > 5.0 and ys()[-1] < -4.0, 120.0)
    ex = r.exploration
    assert ex.explorer.taken == ["L"] and r.sm.state is State.EXPLORE
    events = [e for _, e in ex.events]
    assert any("heading for frontier" in e for e in events)
    assert any(e.startswith("at frontier") for e in events)
    # the right arm was remembered at the junction, in the map frame, pointing -y
    right = [f for f in ex.memory.items.values() if np.sin(f.bearing) < -0.7]
    assert right and 14.0 < right[0].seen_from[0] < 20.0
    m.close()


@pytest.mark.slow
def test_the_papers_behaviour_goes_home_from_the_dead_end():
    cfg = RunConfig.model_validate({"mission": {"exploration": {"global_frontiers": False}}})
    m = mission(300.0, ["L"], cfg)
    r = m.robot
    assert until(m, lambda: r.sm.state is not State.EXPLORE, 120.0)
    assert r.sm.log[-1].reason == "no traversable frontier left"
    ys = np.array([p[1] for p in m.trace.true])
    assert ys.min() > -2.0  # never went into the right arm
    m.close()


def test_the_robot_heads_home_in_time_to_be_back_by_its_time_limit():
    m = mission(40.0, ["L"])
    r = m.robot
    assert until(m, lambda: r.sm.state is State.ATBASE, 60.0)
    back = next(t for t in r.sm.log if t.target is State.MOVEBASE)
    assert back.reason.startswith("time to get home")
    arrived = r.sm.log[-1].stamp - r.sm.started
    assert arrived <= 40.0 and back.stamp - r.sm.started > 5.0  # back in time, not at once
    assert max(p[0] for p in m.trace.true) > 3.0  # it did go out
    m.close()


def test_without_a_mapper_the_robot_heads_home_in_time_on_its_breadcrumbs():
    m = mission(40.0, ["L"], RunConfig.model_validate({"mission": {"mapping": False}}))
    r = m.robot
    assert until(m, lambda: r.sm.state is State.ATBASE, 60.0)
    back = next(t for t in r.sm.log if t.target is State.MOVEBASE)
    assert back.reason.startswith("time to get home")
    assert r.exploration.nav_frame == "odom"
    assert r.sm.log[-1].stamp - r.sm.started <= 40.0 and back.stamp - r.sm.started > 5.0
    assert max(p[0] for p in m.trace.true) > 3.0
    m.close()
