"""The sensor registry and what a backend says about itself: capabilities, extrinsics, beams, start pose."""

from __future__ import annotations

import numpy as np
import pytest

from minequad.backend import SENSOR_SITES, SENSORS, STREAMS, Backend, NoDriver
from minequad.backends.sim import SimBackend, SimBackendConfig
from minequad.messages import BeamGeometry, Mode, Twist


def test_registry_order_is_the_random_stream_order():
    # Each robot's random streams are spawned in this order: reordering changes every simulated stream.
    assert list(STREAMS) == ["lidar", "imu", "tof_left", "tof_right", "odom", "stereo", "thermal",
                             "segmentation", "bluetooth", "link"]
    assert all(STREAMS[n] is s.message for n, s in SENSORS.items())


def test_every_sensor_resolves_and_its_section_holds_its_config():
    fields = SimBackendConfig.model_fields
    for name, s in SENSORS.items():
        model = s.config_model()
        assert fields[s.section].annotation is model, name
        assert isinstance(SimBackendConfig().stream_config(name), model)
        assert callable(s.sim_model()), name
        assert s.default_rate_hz == model().rate_hz > 0
        assert isinstance(s.hardware, str | NoDriver)
    assert [n for n, s in SENSORS.items() if s.ground_truth] == ["segmentation"]
    assert [n for n, s in SENSORS.items() if s.tick != "own"] == ["imu", "link"]


def test_hardware_tables_come_from_the_registry():
    from minequad.backends.hardware.backend import NO_DRIVER, STREAM_DEVICE, ExtrinsicsConfig

    assert set(NO_DRIVER) | set(STREAM_DEVICE) == set(STREAMS) and not set(NO_DRIVER) & set(STREAM_DEVICE)
    assert STREAM_DEVICE == {"lidar": "ouster", "imu": "ouster", "odom": "t265", "stereo": "zed",
                             "thermal": "boson", "bluetooth": "hc05", "link": "rajant"}
    assert set(NO_DRIVER) == {"tof_left", "tof_right", "segmentation"}
    from minequad.backends.hardware.backend import HardwareConfig

    for dev in set(STREAM_DEVICE.values()):  # each device: a config section the backend can switch
        assert {"enabled", "timeout_s"} <= set(type(getattr(HardwareConfig(), dev)).model_fields), dev
    assert NO_DRIVER["tof_left"] == NO_DRIVER["tof_right"] == SENSORS["tof_left"].hardware.reason
    assert tuple(ExtrinsicsConfig.model_fields) == SENSOR_SITES


def test_only_switches_sections_and_refuses_unknown_streams():
    cfg = SimBackendConfig().only(["tof_right", "imu"])
    assert cfg.enabled_streams() == ["imu", "tof_left", "tof_right"]  # one section for both ToF cameras
    assert SimBackendConfig().enabled_streams() == list(STREAMS)
    assert SimBackendConfig().only([]).enabled_streams() == []
    with pytest.raises(ValueError, match="unknown stream 'sonar'"):
        SimBackendConfig().only(["sonar"])
    with pytest.raises(ValueError, match="unknown stream 'sonar'"):
        SimBackendConfig().stream_config("sonar")


def test_beam_geometry_message():
    g = BeamGeometry(np.linspace(0.3, -0.3, 4), np.array([np.pi, 0.0, -np.pi / 2]))
    assert g.shape == (4, 3)
    back = BeamGeometry.from_dict(g.to_dict())
    np.testing.assert_array_equal(back.elevations, g.elevations)
    np.testing.assert_array_equal(back.azimuths, g.azimuths)
    assert all(isinstance(v, list) for v in g.to_dict().values())
    with pytest.raises(ValueError, match="BeamGeometry.elevations: expected 1-D"):
        BeamGeometry(np.zeros((2, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="BeamGeometry.azimuths: dtype float32 must be float64"):
        BeamGeometry(np.zeros(2), np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="BeamGeometry.azimuths: NaN"):
        BeamGeometry(np.zeros(2), np.array([0.0, np.nan]))
    with pytest.raises(TypeError, match="BeamGeometry.elevations: expected a numpy array"):
        BeamGeometry([0.0], np.zeros(1))


def test_sim_backend_says_what_it_is():
    from minequad.backends.hardware.backend import ExtrinsicsConfig

    cfg = SimBackendConfig().only(["lidar", "imu", "link"])
    cfg.lidar = cfg.lidar.model_copy(update={"columns": 512, "beams": 32, "vertical_fov_deg": 45.0})
    b = SimBackend.from_terrain("flat", n_robots=2, fidelity="kinematic", config=cfg)
    assert isinstance(b, Backend)
    caps = b.capabilities("robot2")
    assert caps.actuation and caps.actuation_reason == "" and caps.ground_truth
    assert caps.streams == {"lidar", "imu", "link"}
    robot = b.world.robot("robot2")
    start = robot.body_pose()
    ext = b.extrinsics("robot2")
    assert tuple(ext) == SENSOR_SITES
    inv_body = np.linalg.inv(start.matrix())  # computed here, not by the code under test
    hw = ExtrinsicsConfig()
    for s in SENSOR_SITES:
        np.testing.assert_allclose(ext[s].matrix(), inv_body @ robot.site_pose(s).matrix(), atol=1e-12,
                                   err_msg=s)
        # the hardware config's defaults are these sites (its quaternions to 4 decimals)
        np.testing.assert_allclose(ext[s].matrix(), getattr(hw, s).pose().matrix(), atol=2e-4, err_msg=s)
    scans: list = []
    b.subscribe("robot2", "lidar", scans.append)
    b.set_mode("robot2", Mode.WALK)
    b.send_twist("robot2", Twist(0.8, 0.0, 0.6))
    b.advance(1.0)
    # The mounts stay put as the robot walks; the start pose is where it stood when the backend was made.
    body = b.world.robot("robot2").body_pose()
    assert np.linalg.norm(body.position - start.position) > 0.3
    for s in SENSOR_SITES:
        np.testing.assert_allclose(body.matrix() @ ext[s].matrix(), robot.site_pose(s).matrix(), atol=1e-9)
    np.testing.assert_array_equal(b.initial_pose("robot2").matrix(), start.matrix())
    assert not np.allclose(b.initial_pose("robot1").position, start.position)  # each robot its own
    geo = b.beam_geometry("robot2")
    assert geo.shape == (32, 512) == scans[0].shape
    np.testing.assert_array_equal(geo.elevations, scans[0].elevations)
    np.testing.assert_array_equal(geo.azimuths, scans[0].azimuths)
    ext["lidar"] = None  # a copy: the backend's own stays
    assert b.extrinsics("robot2")["lidar"] is not None
    for call in (b.capabilities, b.extrinsics, b.beam_geometry, b.initial_pose):
        with pytest.raises(KeyError, match="no robot 'robot9'"):
            call("robot9")
    b.close()


def test_mapping_node_takes_mounts_and_start_from_the_backend():
    from minequad.backends.hardware import HardwareBackend, HardwareConfig
    from minequad.mapping.node import MappingNode
    from minequad.runtime import Bus

    b = SimBackend.from_terrain("flat", n_robots=2, fidelity="kinematic",
                                config=SimBackendConfig().only(["lidar", "imu", "odom"]))
    node = MappingNode(b, "robot2", Bus())
    want = b.initial_pose("robot2").matrix() @ b.extrinsics("robot2")["lidar"].matrix()
    np.testing.assert_allclose(node.mapper.initial_pose, want)
    np.testing.assert_allclose(want, b.world.robot("robot2").site_pose("lidar").matrix(), atol=1e-9)
    b.close()
    cfg = HardwareConfig(missing_streams="warn")
    for dev in ("ouster", "hc05", "zed", "mainboard"):
        getattr(cfg, dev).enabled = False
    cfg.extrinsics.lidar = cfg.extrinsics.lidar.model_copy(update={"position": (0.1, 0.0, 0.3)})
    hw = HardwareBackend(cfg)
    try:  # no start pose known: the world is the body frame at the start
        start = MappingNode(hw, "robot1", Bus()).mapper.initial_pose
        np.testing.assert_allclose(start[:3, 3], [0.1, 0.0, 0.3])
        cfg.initial_pose = cfg.extrinsics.imu.model_copy(update={"position": (5.0, 1.0, 0.0)})
        start = MappingNode(hw, "robot1", Bus()).mapper.initial_pose
        np.testing.assert_allclose(start[:3, 3], [5.1, 1.0, 0.3])
    finally:
        hw.close()


def test_mapper_rig_from_extrinsics():
    from minequad.mapping.mapper import rig_transforms, synthetic_rig
    from minequad.messages import Pose

    r, t = rig_transforms(synthetic_rig())
    np.testing.assert_array_equal(r, np.eye(3))
    want = [[1, 0, 0, -0.393], [0, 1, 0, 0], [0, 0, 1, 0.2615], [0, 0, 0, 1]]
    np.testing.assert_allclose(t, want, atol=1e-12)
    # An IMU mounted yawed by 90 degrees: its x axis is the LiDAR's y; a T265 turned the same way.
    yaw90 = np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])
    ext = {"lidar": Pose(np.array([0.0, 0.0, 0.2])), "imu": Pose(np.zeros(3), yaw90),
           "t265": Pose(np.array([0.4, 0.0, 0.0]), yaw90)}
    r, t = rig_transforms(ext)
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(t[:3, 3], [0.0, 0.4, 0.2], atol=1e-12)  # the LiDAR seen from the T265
    with pytest.raises(ValueError, match="extrinsics missing for t265"):
        rig_transforms({"lidar": ext["lidar"], "imu": ext["imu"]})
