"""Time parametrisation at fixed speeds and the proportional controller toward tau(t)."""

import numpy as np
import pytest

from minequad.planning.config import PlannerConfig
from minequad.planning.control import p_control, time_parametrise, track

CFG = PlannerConfig()


def test_segments_take_the_slower_of_translation_and_rotation():
    wp = np.array([[0.0, 0.0, 0.0], [1.2, 0.0, 0.0], [1.2, 0.0, np.pi / 2], [1.2, 0.6, np.pi / 2]])
    tau = time_parametrise(wp, CFG)
    assert np.allclose(np.diff(tau.times), [1.2 / CFG.v_lin, (np.pi / 2) / CFG.v_ang, 0.6 / CFG.v_lin])
    assert np.allclose(tau.at(0.5 * 1.2 / CFG.v_lin), [0.6, 0.0, 0.0])
    assert np.allclose(tau.at(1e9), wp[-1]) and np.allclose(tau.at(-1.0), wp[0])
    turn_mid = tau.times[1] + 0.5 * (tau.times[2] - tau.times[1])
    assert tau.at(turn_mid)[2] == pytest.approx(np.pi / 4)


def test_heading_interpolates_the_short_way_round():
    tau = time_parametrise(np.array([[0, 0, 3.0], [0, 0, -3.0]]), CFG)
    assert tau.duration == pytest.approx((2 * np.pi - 6.0) / CFG.v_ang)
    assert abs(tau.at(tau.duration / 2)[2]) == pytest.approx(np.pi, abs=1e-9)


def test_p_controller_commands_the_error_in_the_body_frame_and_respects_the_limits():
    tw = p_control(np.array([0.1, 0.0, 0.0]), np.zeros(3), CFG)
    assert (tw.vx, tw.vy, tw.wz) == pytest.approx((CFG.K_xy * 0.1, 0.0, 0.0))
    # robot facing +y: a reference ahead in +y is straight ahead in the body frame
    tw = p_control(np.array([0.0, 0.2, np.pi / 2 + 0.1]), np.array([0.0, 0.0, np.pi / 2]), CFG)
    assert (tw.vx, tw.vy, tw.wz) == pytest.approx((CFG.K_xy * 0.2, 0.0, CFG.K_theta * 0.1), abs=1e-12)
    big = p_control(np.array([10.0, -10.0, 3.0]), np.zeros(3), CFG)
    assert (big.vx, big.vy, big.wz) == (1.5, -0.5, 1.0)
    back = p_control(np.array([-10.0, 10.0, -3.0]), np.zeros(3), CFG)
    assert (back.vx, back.vy, back.wz) == (CFG.vx_min, 0.5, -1.0)


def test_tracking_with_lookahead_reaches_the_parametrised_speed():
    tau = time_parametrise(np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]), CFG)
    # replanned every cycle from the robot: the command at t = 0 already moves at ~v_lin
    tw = track(tau, 0.0, np.zeros(3), CFG)
    assert tw.vx == pytest.approx(CFG.K_xy * CFG.lookahead * CFG.v_lin)
    assert tw.vx == pytest.approx(CFG.v_lin, rel=0.01)
    x = np.zeros(3)
    for step in range(400):  # integrate the kinematics at 50 Hz against one plan (8 s > 5 s)
        tw = track(tau, step * 0.02, x, CFG)
        x = x + 0.02 * np.array([tw.vx, tw.vy, tw.wz])
    assert x == pytest.approx([3.0, 0.0, 0.0], abs=0.05)
