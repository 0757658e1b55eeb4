"""SimBackend on test terrains: rates, timestamps, determinism, other robots in the sensors."""

from __future__ import annotations

import numpy as np
import pytest

from minequad.backends.sim import SimBackend, SimBackendConfig
from minequad.messages import Mode, Twist
from minequad.robot.arena import make_terrain
from minequad.robot.world import RobotSpec, World

CHEAP = ["lidar", "imu", "tof_left", "tof_right", "odom", "bluetooth", "link"]


def collect(backend: SimBackend, streams: list[str], robot: str = "robot1") -> dict[str, list]:
    got: dict[str, list] = {s: [] for s in streams}
    for s in streams:
        backend.subscribe(robot, s, got[s].append)
    return got


def cheap_config(**lidar) -> SimBackendConfig:
    cfg = SimBackendConfig().only(CHEAP)
    cfg.lidar = cfg.lidar.model_copy(update={"columns": 512, **lidar})
    return cfg


def test_rates_and_timestamps_kinematic():
    b = SimBackend.from_terrain("flat", fidelity="kinematic", config=cheap_config())
    got = collect(b, CHEAP)
    b.set_mode("robot1", Mode.WALK)
    b.send_twist("robot1", Twist(1.0, 0.0, 0.5))
    b.advance(2.0)
    assert b.clock.now() == pytest.approx(2.0)
    cfg = b.cfg
    for s, rate in [("lidar", cfg.lidar.rate_hz), ("tof_left", cfg.tof.rate_hz), ("odom", cfg.odom.rate_hz),
                    ("bluetooth", cfg.bluetooth.rate_hz), ("link", cfg.radio.rate_hz)]:
        stamps = np.array([m.stamp for m in got[s]])
        np.testing.assert_allclose(stamps, np.arange(1, len(stamps) + 1) / rate, atol=1e-9, err_msg=s)
        assert len(stamps) == int(round(2.0 * rate)), s
    imu = np.array([m.stamp for m in got["imu"]])
    np.testing.assert_allclose(np.diff(imu), 1 / cfg.imu.rate_hz, atol=1e-9)
    assert imu[-1] == pytest.approx(2.0)
    # LiDAR and IMU share one clock: each sweep ends on an IMU sample, its columns span the period.
    for scan in got["lidar"]:
        assert np.min(np.abs(imu - scan.stamp)) < 1e-9
        assert scan.column_stamps[-1] == pytest.approx(scan.stamp)
        assert scan.column_stamps[0] == pytest.approx(scan.stamp - 0.1 + 0.1 / 512)
    assert got["link"][0].peer == "basestation"


def test_rates_dynamic_world_on_physics_grid():
    cfg = SimBackendConfig().only(["imu", "odom"])
    b = SimBackend.from_terrain("flat", fidelity="dynamic", config=cfg)
    got = collect(b, ["imu", "odom"])
    b.advance(0.5)
    h = b.world.model.opt.timestep
    imu = np.array([m.stamp for m in got["imu"]])
    nominal = np.arange(2, len(imu) + 2) / cfg.imu.rate_hz
    assert len(imu) == 99
    assert np.all(imu <= nominal + 1e-9) and np.all(nominal - imu < h + 1e-9)
    acc = np.array([m.linear_acceleration for m in got["imu"]])
    # Standing still: the accelerometer reads gravity (plus bias and noise).
    np.testing.assert_allclose(acc[20:].mean(axis=0), [0, 0, 9.81], atol=0.3)


def test_deterministic_with_seed():
    def run(seed):
        cfg = cheap_config()
        cfg.seed = seed
        b = SimBackend.from_terrain("flat", fidelity="kinematic", config=cfg)
        got = collect(b, ["lidar", "imu", "odom"])
        b.set_mode("robot1", Mode.WALK)
        b.send_twist("robot1", Twist(0.8, 0.0, 0.2))
        b.advance(0.5)
        return got

    a, b2, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a["lidar"][-1].ranges, b2["lidar"][-1].ranges)
    np.testing.assert_array_equal(a["imu"][-1].angular_velocity, b2["imu"][-1].angular_velocity)
    assert not np.array_equal(a["lidar"][-1].ranges, c["lidar"][-1].ranges)


def test_another_robot_seen_in_the_lidar():
    # Lidar 0.68 m up: the lowest beam (-16.6 deg) reaches the flat floor at ~2.3 m, so any return
    # nearer than 2 m on a flat terrain is a robot.
    def near_returns(n_robots):
        b = SimBackend.from_terrain("flat", n_robots=n_robots, fidelity="kinematic",
                                    config=cheap_config(noise=False))
        got = collect(b, ["lidar"])
        b.advance(0.1)
        scan = got["lidar"][-1]
        near = (scan.ranges > 0) & (scan.ranges < 2.0)
        return scan, near

    scan, near = near_returns(2)
    assert near.sum() > 50
    az = np.broadcast_to(scan.azimuths[None, :], scan.ranges.shape)[near]
    assert np.all(np.abs(az - np.pi / 2) < 0.8)  # robot2 stands 1.5 m to the left
    assert np.min(scan.ranges[near]) == pytest.approx(1.5 - 0.125, abs=0.1)  # its trunk side
    _, alone = near_returns(1)
    assert alone.sum() == 0  # and its own body never shows up


def test_other_robot_in_cameras_and_thermal():
    world = World(make_terrain("flat"), [RobotSpec("robot1", "kinematic", pose=(0.0, 0.0, 0.0)),
                                         RobotSpec("robot2", "kinematic", pose=(3.0, 0.0, np.pi / 2))])
    cfg = SimBackendConfig().only(["thermal", "segmentation"])
    b = SimBackend(world, cfg)
    got = collect(b, ["thermal", "segmentation"])
    b.advance(0.2)
    ids = b.rig.segmentation("robot1/zed_left", *cfg.stereo.size)
    robot2 = b.caster.bodies.geom_robot[np.maximum(ids, 0)] == 1
    assert robot2.mean() > 0.01
    seg = got["segmentation"][-1]
    assert seg.class_id.shape == (376, 672) and (seg.class_id == 0).all()  # robots are not artifacts
    t = got["thermal"][-1].temperature_c
    assert t.max() > 25.0 and np.median(t) < 14.0  # a warm robot in front of cold ground


def test_robot_rays_match_mj_multiray():
    # The other robot's tessellated geoms give MuJoCo's exact ranges to within a millimetre.
    import mujoco

    b = SimBackend.from_terrain("flat", n_robots=2, fidelity="kinematic", config=cheap_config())
    m, d = b.world.model, b.world.data
    origin = b.world.robot("robot1").site_pose("lidar").position
    rng = np.random.default_rng(0)
    target = b.world.robot("robot2").body_pose().position
    dirs = target - origin + rng.normal(scale=0.25, size=(400, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    dist, robot, _ = b.caster.bodies.cast(np.broadcast_to(origin, dirs.shape), dirs, 50.0, exclude_robot=0)
    group = np.zeros(6, np.uint8)
    group[2] = 1
    own = b.world.robot("robot1").geom_ids
    saved = m.geom_group[own].copy()
    m.geom_group[own] = 5
    gid = np.zeros(len(dirs), np.int32)
    ref = np.zeros(len(dirs))
    mujoco.mj_multiRay(m, d, origin, dirs.ravel(), group, 0, -1, gid, ref, None, len(dirs), 50.0)
    m.geom_group[own] = saved
    both = (gid >= 0) & np.isfinite(dist)
    assert both.sum() > 100
    assert ((gid >= 0) == np.isfinite(dist)).mean() > 0.97  # silhouettes differ by the tessellation
    err = np.abs(dist[both] - ref[both])
    assert np.median(err) < 1e-4 and np.percentile(err, 90) < 3e-3  # curved surfaces: chords
    assert (robot[both] == 1).all()


def test_executor_drives_sim_backend():
    # The runtime's executor runs nodes on the backend's simulated clock, messages arriving in between.
    from minequad.runtime import Executor, Node

    b = SimBackend.from_terrain("flat", fidelity="kinematic", config=cheap_config())
    scans = collect(b, ["lidar"])["lidar"]

    class Walker(Node):
        name, rate_hz = "walker", 20.0

        def __init__(self):
            self.ticks = []

        def tick(self, now):
            self.ticks.append((now, len(scans)))
            b.set_mode("robot1", Mode.WALK)
            b.send_twist("robot1", Twist(1.0, 0.0, 0.0))

    node = Walker()
    ex = Executor(b)
    ex.add(node)
    ex.run_until(2.0)
    assert len(node.ticks) == 40
    # When the node runs at t, every scan due by t has been delivered.
    assert all(n == int(np.floor(t * 10 + 1e-9)) for t, n in node.ticks)
    assert b.state("robot1").pose.position[0] > 1.0
