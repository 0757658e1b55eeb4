"""Closed loop in the simulator (kinematic fidelity): the planner alone walks a robot down a drift.

The drift is built here: a 4 m wide, 3 m high gallery with a rail track (two 10 cm rails on
sleepers) along its left side and rubble on the floor. Only the planner and the controller run,
on the LiDAR, the two ToF cameras and the T265 odometry: no mapper. The robot must get down the
drift without its trunk ever touching a wall.
"""

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")
mjcf = pytest.importorskip("dm_control.mjcf")

from minequad import topics  # noqa: E402
from minequad.backends.sim import SimBackend, SimBackendConfig  # noqa: E402
from minequad.messages import Mode  # noqa: E402
from minequad.planning.config import PlannerConfig  # noqa: E402
from minequad.planning.node import ControllerNode, PlannerNode  # noqa: E402
from minequad.planning.planner import PlanStatus  # noqa: E402
from minequad.robot.arena import ARENA_XML, Arena  # noqa: E402
from minequad.robot.world import RobotSpec, World  # noqa: E402
from minequad.runtime import Bus, Executor  # noqa: E402

HALF_WIDTH = 2.0


def drift_arena(length: float, rocks: int, seed: int, rock_ahead: bool = False) -> Arena:
    rng = np.random.default_rng(seed)
    root = mjcf.from_path(str(ARENA_XML))
    root.model = "drift"
    wb = root.worldbody
    wb.add("geom", name="ground", type="plane", size=[length + 20, 10, 0.1], dclass="terrain")
    cx, half = length / 2, length / 2 + 6
    for k, s in enumerate((-1, 1)):
        wb.add("geom", name=f"wall_{k}", type="box", size=[half, 0.2, 1.6],
               pos=[cx, s * (HALF_WIDTH + 0.2), 1.5], dclass="terrain")
        wb.add("geom", name=f"face_{k}", type="box", size=[0.2, HALF_WIDTH + 0.4, 1.6],
               pos=[cx + s * half, 0, 1.5], dclass="terrain")
    wb.add("geom", name="roof", type="box", size=[half, HALF_WIDTH + 0.4, 0.1], pos=[cx, 0, 3.1],
           dclass="terrain")
    for k, y in enumerate((0.7, 1.3)):  # rail track, 0.6 m gauge, on sleepers
        wb.add("geom", name=f"rail_{k}", type="box", size=[half, 0.03, 0.04], pos=[cx, y, 0.08],
               dclass="terrain")
    for i, x in enumerate(np.arange(1.0, length + 4, 0.7)):
        wb.add("geom", name=f"sleeper_{i}", type="box", size=[0.08, 0.5, 0.02], pos=[x, 1.0, 0.02],
               dclass="terrain")
    placed = []
    if rock_ahead:
        placed.append((3.0, 0.0, 0.25, 0.25, 0.3))
    while len(placed) < rocks + rock_ahead:
        x, y = rng.uniform(4.0, length), rng.uniform(-HALF_WIDTH + 0.3, 0.3)
        placed.append((x, y, *rng.uniform(0.08, 0.2, 2), rng.uniform(0.1, 0.3)))
    for i, (x, y, sx, sy, h) in enumerate(placed):
        wb.add("geom", name=f"rock_{i}", type="box", size=[sx, sy, h / 2], pos=[x, y, h / 2],
               euler=[0, 0, rng.uniform(0, np.pi)], dclass="terrain")
    return Arena(name="drift", mjcf_root=root, start_xy_yaw=(0.0, 0.0, 0.0))


def walk(arena: Arena, distance: float, t_max: float):
    world = World(arena, [RobotSpec("robot1", "kinematic", seed=1)])
    be = SimBackend(world, SimBackendConfig(seed=3).only(["lidar", "tof_left", "tof_right", "odom"]))
    robot = world.robot("robot1")
    bus = Bus()
    statuses = []
    bus.subscribe(topics.PLANNER_STATUS.of("robot1"), statuses.append)
    planner = PlannerNode(be, "robot1", be.extrinsics("robot1"), PlannerConfig(), bus,
                          d_des=np.array([1.0, 0.0]))
    ex = Executor(be)
    ex.add(planner, start=0.05)
    ex.add(ControllerNode(planner), start=0.06)
    be.set_mode("robot1", Mode.WALK)
    m, d = world.model, world.data
    trunk = [g for g in robot.geom_ids if m.geom_contype[g] != 0]
    walls = [m.geom(f"wall_{k}").id for k in (0, 1)]
    clearance, xs = np.inf, []
    t = 0.0
    while t < t_max:
        t += 0.5
        ex.run_until(t)
        st = be.state("robot1")
        xs.append(st.pose.position[0])
        for g in trunk:
            for w in walls:
                clearance = min(clearance, mujoco.mj_geomDistance(m, d, g, w, 1.0, None))
        assert not st.fallen
        if st.pose.position[0] >= distance:
            break
    return np.array(xs), clearance, statuses


def test_walks_down_a_short_drift_around_a_rock_without_touching_a_wall():
    xs, clearance, statuses = walk(drift_arena(8.0, rocks=0, seed=0, rock_ahead=True), 4.5, 15.0)
    assert xs[-1] >= 4.5  # got past the rock (0.3 m tall, 0.5 m wide, straight ahead at 3 m)
    assert clearance > 0.05
    assert sum(s.status is PlanStatus.OK for s in statuses) > 0.9 * len(statuses)


@pytest.mark.slow
def test_walks_50_m_down_a_drift_with_rubble_and_rails_without_touching_a_wall():
    xs, clearance, statuses = walk(drift_arena(56.0, rocks=30, seed=2), 50.0, 150.0)
    assert xs[-1] >= 50.0
    assert clearance > 0.05
    assert np.all(np.diff(xs) > -0.5)  # never walks back down the drift
