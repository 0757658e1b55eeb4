"""RealSense T265: its pose data in our axes, and a clear refusal without pyrealsense2 <= 2.53.1."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

from minequad.backends.hardware import HardwareBackend, HardwareConfig
from minequad.backends.hardware.t265 import (
    OURS_FROM_T265,
    T265DeviceConfig,
    import_pyrealsense2,
    odom_from_t265,
)
from minequad.errors import UserError
from minequad.geometry import quat_to_matrix


def xyzw(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return (*(np.sin(angle / 2) * a), np.cos(angle / 2))


def test_axes():
    c = OURS_FROM_T265
    assert np.allclose(c @ c.T, np.eye(3)) and np.isclose(np.linalg.det(c), 1.0)
    # the T265 looks along its -z: a step that way is forward for us; +x (right) is our -y; +y is up
    np.testing.assert_allclose(c @ [0, 0, -1], [1, 0, 0])
    np.testing.assert_allclose(c @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_allclose(c @ [0, 1, 0], [0, 0, 1])


def test_walking_forward_while_turning_left():
    # 2 m ahead (T265 -z), 0.5 m up (+y); turned 90 degrees left: about the T265's +y (up)
    m = odom_from_t265(3.0, (0.0, 0.5, -2.0), (0.0, 0.0, -1.0), (0.0, 0.3, 0.0), xyzw([0, 1, 0], np.pi / 2),
                       3)
    np.testing.assert_allclose(m.pose.position, [2.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(m.pose.yaw, np.pi / 2, atol=1e-12)
    r = quat_to_matrix(m.pose.quaternion)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # looking along our +y now
    np.testing.assert_allclose(m.linear_velocity, [1.0, 0.0, 0.0], atol=1e-12)  # in the odom frame
    np.testing.assert_allclose(m.angular_velocity, [0.0, 0.0, 0.3], atol=1e-12)  # yaw rate, sensor frame
    assert (m.frame, m.stamp, m.confidence) == ("t265_odom", 3.0, 3)


def test_roll_and_pitch_map_to_our_axes():
    # nose down: the T265 turns about its x (right) axis by -20 degrees (z, its back, swings up)
    m = odom_from_t265(0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0), xyzw([1, 0, 0], -np.deg2rad(20)), 2)
    r = quat_to_matrix(m.pose.quaternion)
    fwd = r @ [1, 0, 0]
    assert fwd[2] < 0 and np.isclose(np.degrees(np.arcsin(-fwd[2])), 20.0)  # our pitch, nose down
    # sensor-frame angular velocity of a pure roll (about the look axis) is about our x
    m = odom_from_t265(0.0, (0, 0, 0), (0, 0, 0), (0, 0, -0.2), xyzw([1, 0, 0], 0.4), 1)
    np.testing.assert_allclose(np.linalg.norm(m.angular_velocity), 0.2)
    r = quat_to_matrix(m.pose.quaternion)
    np.testing.assert_allclose(r @ m.angular_velocity, [0.2, 0.0, 0.0], atol=1e-12)


def test_bad_pose_data_is_named():
    with pytest.raises(ValueError, match=r"is not a unit quaternion \(norm 2.0000\)"):
        odom_from_t265(0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0, 2.0), 3)
    with pytest.raises(ValueError, match="tracker_confidence 4 is not 0..3"):
        odom_from_t265(0.0, (0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0, 1.0), 4)
    with pytest.raises(ValueError, match="not finite"):
        odom_from_t265(0.0, (np.nan, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0, 1.0), 3)


def test_refused_by_name_without_pyrealsense2(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails, whatever is installed
    with pytest.raises(UserError, match=r"^t265: pyrealsense2 is not installed \(pip install 'minequad\["):
        import_pyrealsense2()
    cfg = HardwareConfig()
    for dev in ("ouster", "hc05", "zed", "mainboard"):
        getattr(cfg, dev).enabled = False
    cfg.t265 = T265DeviceConfig(enabled=True)
    with pytest.raises(UserError, match="t265: pyrealsense2 is not installed"):
        HardwareBackend(cfg)
    fake = types.ModuleType("pyrealsense2")
    fake.__version__ = "2.54.1"
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake)
    with pytest.raises(UserError, match=r"t265: pyrealsense2 2.54.1 has no T265 support .*<=2.53.1"):
        import_pyrealsense2()
    fake.__version__ = "2.53.1"
    assert import_pyrealsense2() is fake


def test_off_by_default():
    cfg = HardwareConfig()
    assert not cfg.t265.enabled
    for dev in ("ouster", "hc05", "zed", "mainboard"):
        getattr(cfg, dev).enabled = False
    be = HardwareBackend(cfg)
    try:
        with pytest.raises(UserError, match=r"'odom' comes from the t265, which is switched off"):
            be.subscribe("robot1", "odom", print)
    finally:
        be.close()
