"""Scenario: the physics Vision 60 (MuJoCo dynamics, QP stance control) under the whole stack, knocked down.

The dynamic robot, not the kinematic one, walks a drift with rails on sleepers and rubble under the
mapper, planner, controller and explorer. Mid-walk something knocks it down from above (a 3 kN push on
the trunk for 0.2 s, as a falling slab would): the fall must be detected, the robot must stand up by
itself and go on with its mission, down the drift, without another fall. A shove from the side rolls
it onto its flank, from where this model cannot right itself (the real robot's self-righting is not
modelled): it must keep trying and say that it is down, never claim to walk.
Outcomes are read from the simulator's ground truth.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from minequad.backends.sim import SimBackend, SimBackendConfig  # noqa: E402
from minequad.exploration import mission as mi  # noqa: E402
from minequad.exploration.state_machine import State  # noqa: E402
from minequad.robot.world import RobotSpec, World  # noqa: E402
from minequad.runconfig import RunConfig  # noqa: E402
from minequad.stack.robot import needed_streams  # noqa: E402
from test_planning_scenario import drift_arena  # noqa: E402

pytestmark = pytest.mark.scenario


def mission(length: float, rocks: int):
    world = World(drift_arena(length, rocks=rocks, seed=2), [RobotSpec("robot1", "dynamic", seed=2)])
    cfg = RunConfig.model_validate({"mission": {"go_at_s": 1.0}})
    be = SimBackend(world, SimBackendConfig(seed=5).only(needed_streams(cfg)))
    return world, be, mi.assemble(be, 600.0, [], cfg)


def knock(world, ex, force) -> None:
    """A push on the trunk for 0.2 s (MuJoCo's applied body force, world frame)."""
    body = world.robot("robot1").trunk_body
    world.data.xfrc_applied[body, :3] = force
    mi.run(ex, 0.2)
    world.data.xfrc_applied[body, :3] = 0.0


def until_x(be, ex, x: float, limit_s: float) -> None:
    t_end = be.clock.now() + limit_s
    while be.clock.now() < t_end and be.state("robot1").pose.position[0] < x:
        mi.run(ex, 0.5)
        assert not be.state("robot1").fallen
    assert be.state("robot1").pose.position[0] >= x, f"not at x={x} m by {be.clock.now():.0f} s"


def knocked_down_gets_up_and_goes_on(length: float, rocks: int, knock_at_x: float, then_m: float) -> None:
    world, be, ex = mission(length, rocks)
    r = ex.robot
    try:
        until_x(be, ex, knock_at_x, 8.0 + 2.5 * knock_at_x)
        knock(world, ex, (0.0, 0.0, -3000.0))
        mi.run(ex, 0.5)
        st = be.state("robot1")
        assert st.fallen and st.pose.position[2] < 0.25  # down on its belly
        assert "[fallen: getting up]" in r.exploration.state_label
        t_down = be.clock.now()
        x_down = st.pose.position[0]
        t_end = t_down + 10.0
        while be.state("robot1").fallen or "[fallen" in r.exploration.state_label:
            assert be.clock.now() < t_end, "never got up"
            mi.run(ex, 0.5)
        assert r.sm.state is State.EXPLORE and r.exploration.recovery.falls == 1
        events = [e for _, e in r.exploration.events]
        assert any(e.startswith("fell") for e in events) and any(e.startswith("up again") for e in events)
        until_x(be, ex, x_down + then_m, 6.0 + 2.5 * then_m)  # and on down the drift, on its own feet
        assert be.state("robot1").pose.position[2] > 0.4
    finally:
        be.close()


def test_knocked_down_in_the_drift_it_stands_up_and_goes_on():
    knocked_down_gets_up_and_goes_on(16.0, rocks=3, knock_at_x=3.0, then_m=3.0)


@pytest.mark.slow
def test_50_m_over_rubble_and_rail_knocked_down_on_the_way():
    knocked_down_gets_up_and_goes_on(56.0, rocks=30, knock_at_x=20.0, then_m=28.0)


def test_rolled_onto_its_side_it_keeps_trying_and_says_it_is_down():
    world, be, ex = mission(16.0, rocks=0)
    r = ex.robot
    try:
        until_x(be, ex, 3.0, 16.0)
        knock(world, ex, (0.0, 800.0, 0.0))
        mi.run(ex, 9.0)
        st = be.state("robot1")
        assert st.fallen
        assert "[fallen: getting up]" in r.exploration.state_label
        tries = [e for _, e in r.exploration.events if e.startswith("standing up after the fall")]
        assert len(tries) >= 2  # tried, and tried again
        assert not np.isnan(st.pose.position).any()
    finally:
        be.close()
