"""Robots in a generated mine (minequad.worlds): staging placement, rock stops the kinematic robot."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from minequad.messages import Mode, Twist
from minequad.robot import World
from minequad.worlds import MineConfig, generate, write_mine


@pytest.fixture(scope="module")
def mine_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("mine")
    write_mine(generate(MineConfig(seed=3, length_m=60.0, n_artifacts=2)), out)
    return out


def inside_rock_cavity(world, p) -> bool:
    """In the mine: floor below, and rock within 40 m in the four horizontal directions."""
    g = world.ground
    gid = np.zeros(1, dtype=np.int32)
    down = mujoco.mj_ray(g.model, g.data, p, np.array([0.0, 0.0, -1.0]), g.groups, 1, -1, gid)
    sides = [mujoco.mj_ray(g.model, g.data, p, np.array(v), g.groups, 1, -1, gid)
             for v in ([1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0])]
    return 0 <= down < 3.0 and all(0 <= s < 40.0 for s in sides)


def test_robots_line_up_in_the_staging_area_and_stay_in_the_tunnel(mine_dir):
    world = World.mine(mine_dir, n_robots=3, fidelity="kinematic", seed=1)
    starts = [r.state().pose.position for r in world.robots.values()]
    for p in starts:
        assert inside_rock_cavity(world, p)
        assert abs(p[2] - world.ground.height(p[0], p[1], p[2]) - 0.47) < 0.05
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    r.command(Twist(0.0, 0.0, 1.0))  # face a side wall, then walk into it
    world.step(math.pi / 2 + 0.3)
    r.command(Twist(1.0, 0.0, 0.0))
    start = r.state().pose
    heading = np.array([math.cos(start.yaw), math.sin(start.yaw), 0.0])
    g, gid = world.ground, np.zeros(1, dtype=np.int32)
    rock_ahead = mujoco.mj_ray(g.model, g.data, start.position, heading, g.groups, 1, -1, gid)
    assert 0 < rock_ahead < 8.0
    worst = 0.0
    for _ in range(160):
        world.step(0.05)
        p = r.state().pose.position
        assert inside_rock_cavity(world, p), p
        d = world.data
        mine = r.check_geoms
        for k in range(d.ncon):
            if d.contact.geom1[k] in mine or d.contact.geom2[k] in mine:
                worst = min(worst, d.contact.dist[k])
    assert worst > -0.02
    # 8 m of walking towards rock less than 8 m away ends against it (sliding along it), never beyond
    progress = (r.state().pose.position - start.position) @ heading
    assert progress < rock_ahead - 0.41 + 0.02


def test_dynamic_robot_walks_out_of_the_staging_area(mine_dir):
    world = World.mine(mine_dir, n_robots=1, fidelity="dynamic")
    r = world.robot("robot1")
    r.set_mode(Mode.WALK)
    r.command(Twist(0.5, 0.0, 0.0))
    p0 = r.state().pose.position.copy()
    world.step(4.0)
    assert not r.state().fallen
    assert np.linalg.norm(r.state().pose.position[:2] - p0[:2]) > 1.2
