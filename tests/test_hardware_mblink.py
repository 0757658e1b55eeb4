"""Vision 60 over MBLink: the MAVLink 2 messages, and the driver against the emulated mainboard on loopback
(a real SimBackend robot behind a real UDP socket)."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest

from minequad.backends.hardware import DriverMissing, HardwareBackend, HardwareConfig
from minequad.backends.hardware.emulator import MainboardEmulator
from minequad.backends.hardware.mblink import (
    MainboardConfig,
    MainboardDriver,
    MainboardState,
    MBLinkMap,
    mav,
    mode_packet,
    param_set_packet,
    parse,
    robot_state,
    telemetry_update,
    tilt_deg,
    twist_packet,
)
from minequad.errors import UserError
from minequad.messages import Mode, Twist
from minequad.runconfig import load_run_config
from minequad.stack.robot import sim_backend

MSG = MBLinkMap()
ESTOP_MSG = MBLinkMap(estop_field=17)  # a firmware whose table names an estop field


def test_command_messages_carry_the_documented_fields():
    m = mav(MSG)
    (tw,) = parse(mav(MSG), twist_packet(m, MSG, Twist(0.4, -0.1, 0.3), 123))
    assert tw.get_type() == "LANDING_TARGET" and tw.get_msgId() == 149
    assert (tw.angle_x, tw.angle_y, tw.distance) == pytest.approx((0.4, -0.1, 0.3))
    assert (tw.get_srcSystem(), tw.get_srcComponent()) == (1, 0)
    (sm,) = parse(mav(MSG), mode_packet(m, MSG, MSG.action_field, MSG.walk))
    assert (sm.get_msgId(), sm.target_system, sm.base_mode, sm.custom_mode) == (11, 1, 12, 2)
    (ps,) = parse(mav(MSG), param_set_packet(m, MSG, "_UPST_ADDRESS", 105))
    assert (ps.param_id, ps.param_value) == ("_UPST_ADDRESS", 105.0)
    raw = bytearray(twist_packet(m, MSG, Twist(0.4), 1))
    raw[12] ^= 0xFF  # a flipped payload byte: the CRC catches it
    assert parse(mav(MSG), bytes(raw)) == [] and parse(mav(MSG), b"\x00garbage") == []


def test_telemetry_decodes_mode_estop_attitude_and_battery():
    tx = mav(MSG, 1, 1)
    rx = mav(MSG)
    st = MainboardState()
    hb = tx.heartbeat_encode(10, 0, 0, MSG.walk | 1 << 18, 4).pack(tx)
    q = [np.cos(0.5), np.sin(0.5), 0.0, 0.0]  # 57 deg roll
    css = tx.control_system_state_encode(0, 0, 0, 0, 0.5, 0.1, 0, 0, 0, 0, 0, [0] * 3, [0] * 3, q, 0, 0,
                                         0.2).pack(tx)
    ss = tx.sys_status_encode(0, 0, 0, 0, 48250, -1, -1, 0, 0, 0, 0, 0, 0).pack(tx)
    for pkt in (hb, css, ss):
        for x in parse(rx, pkt):
            st = telemetry_update(st, x, 5.0, MSG)
    assert (st.action, st.estop, st.battery_v, st.messages) == (2, True, 48.25, 3)
    assert tilt_deg(st.quaternion) == pytest.approx(57.2958, abs=1e-3)
    rs = robot_state(st, MSG, 60.0, 5.0)
    assert rs.mode is Mode.ESTOP and not rs.fallen and rs.battery_v == 48.25
    assert (rs.twist.vx, rs.twist.vy, rs.twist.wz) == pytest.approx((0.5, 0.1, 0.2))  # float32 on the wire
    assert robot_state(st, MSG, 45.0, 5.0).fallen  # beyond the tilt limit
    other = mav(MSG, 1, 0)  # a message from our own ids (another client) is not telemetry
    (x,) = parse(rx, other.heartbeat_encode(10, 0, 0, 0, 4).pack(other))
    assert telemetry_update(st, x, 6.0, MSG) is st


class Mainboard(threading.Thread):
    """The emulated mainboard and its simulated robot, stepped to wall time every 5 ms."""

    def __init__(self, messages: MBLinkMap = MSG, stand_time_s: float = 0.5):
        super().__init__(daemon=True)
        cfg = load_run_config("stack", None, [])
        self.be = sim_backend(cfg, ["robot1"], None, "flat", streams=[])
        self.emu = MainboardEmulator(self.be, "robot1", port=0, telemetry_port=0, messages=messages,
                                     stand_time_s=stand_time_s)
        self.halt = threading.Event()
        self.lock = threading.Lock()
        self.twist_times: list[float] = []
        self.log: list[tuple[float, str]] = []

    def run(self) -> None:
        t0 = time.monotonic()
        while not self.halt.wait(0.005):
            t = time.monotonic() - t0
            with self.lock:
                n = self.emu.counts.twists + self.emu.counts.twists_ignored
                self.emu.poll(t)
                if self.emu.counts.twists + self.emu.counts.twists_ignored > n:
                    self.twist_times.append(t)
                self.be.advance(t)
                self.emu.send_telemetry(t)

    def state(self):
        with self.lock:
            return self.be.state("robot1")

    def close(self):
        self.halt.set()
        self.join(timeout=2)
        self.emu.close()


def driver_for(board: Mainboard, messages: MBLinkMap = MSG, **kw) -> MainboardDriver:
    cfg = MainboardConfig(host="127.0.0.1", command_port=board.emu.port, bind="127.0.0.1", telemetry_port=0,
                          upstream_address=1, messages=messages, **kw)
    return MainboardDriver(cfg)


def until(pred, timeout_s: float) -> float:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError("timed out")
        time.sleep(0.005)
    return time.monotonic() - t0


@pytest.fixture
def board():
    b = Mainboard()
    b.start()
    yield b
    b.close()


def test_stand_then_walk_twist_at_rate_and_a_stalled_stack_stops_the_robot(board):
    drv = driver_for(board)
    drv.start()
    try:
        drv.wait_ready(2.0)
        assert board.emu.params["_UPST_ADDRESS"] == 1.0 and board.emu.params["UPST_LOOP_DELAY"] == 10.0
        assert drv.state().mode is Mode.SIT
        drv.set_mode(Mode.WALK)
        until(lambda: drv.state().mode is Mode.WALK, 3.0)
        # the sequence: STAND repeated until up (0.5 s), then WALK; no WALK while sitting
        assert board.emu.counts.modes["stand"] >= 2 and board.emu.counts.modes["walk"] >= 1
        assert board.emu.counts.refused == 0
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:  # the stack's controller at 50 Hz
            drv.command(Twist(0.5, 0.0, 0.0))
            time.sleep(0.02)
        st = board.state()
        assert st.mode is Mode.WALK and st.twist.vx > 0.3
        x_moved = st.pose.position[0]
        assert x_moved > 0.3
        # the stack stalls: no command for longer than twist_timeout_s -> zeros go out, the robot stops
        n_twists = board.emu.counts.twists
        time.sleep(1.0)
        st = board.state()
        assert abs(st.twist.vx) < 0.05 and drv.counters.zero_twists_sent > 0
        gaps = np.diff(board.twist_times[-15:])
        assert board.emu.counts.twists > n_twists and gaps.max() < 0.1  # still >= 10 Hz, as zeros
        assert drv.state().mode is Mode.WALK and not drv.state().fallen
    finally:
        drv.close()
    # the driver gone: silence, and the mainboard's own 1 s timeout stops it
    until(lambda: board.emu.counts.timeouts >= 1 or board.emu.stopped, 2.0)


def test_walk_is_refused_until_the_robot_is_up(board):
    m = mav(MSG)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.sendto(mode_packet(m, MSG, MSG.action_field, MSG.walk), ("127.0.0.1", board.emu.port))
        until(lambda: board.emu.counts.refused == 1, 1.0)
        s.sendto(twist_packet(m, MSG, Twist(0.5), 1), ("127.0.0.1", board.emu.port))
        until(lambda: board.emu.counts.twists_ignored == 1, 1.0)
        assert board.state().mode is not Mode.WALK
    finally:
        s.close()


@pytest.mark.parametrize("messages", [MSG, ESTOP_MSG], ids=["held-by-driver", "mainboard-estop-field"])
def test_estop_sits_within_half_a_second_ignores_twists_and_clears(messages):
    board = Mainboard(messages)
    board.start()
    drv = driver_for(board, messages)
    drv.start()
    try:
        drv.wait_ready(2.0)
        drv.set_mode(Mode.WALK)
        until(lambda: drv.state().mode is Mode.WALK, 3.0)
        drv.command(Twist(0.5))
        time.sleep(0.3)
        drv.set_mode(Mode.ESTOP)
        dt = until(lambda: drv.state().mode is Mode.ESTOP and board.state().mode in (Mode.ESTOP, Mode.SIT),
                   2.0)
        assert dt < 0.5
        if messages.estop_field is not None:
            assert board.emu.counts.estops == 1 and board.state().mode is Mode.ESTOP
        sent = drv.counters.twists_sent
        for _ in range(10):  # the stack keeps commanding: nothing moves
            drv.command(Twist(0.5))
            time.sleep(0.02)
        assert drv.counters.twists_sent == sent
        until(lambda: abs(board.state().twist.vx) < 0.05, 1.0)  # sat down, and stays so
        for _ in range(10):
            drv.command(Twist(0.5))
            time.sleep(0.02)
        assert abs(board.state().twist.vx) < 0.05 and drv.counters.twists_sent == sent
        drv.set_mode(Mode.WALK)  # clearing: estop off, stand up, walk
        until(lambda: drv.state().mode is Mode.WALK, 3.0)
        assert not board.emu.estop
    finally:
        drv.close()
        board.close()


def test_no_mainboard_is_one_line_naming_it():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))  # a port where nobody answers
    port = s.getsockname()[1]
    drv = MainboardDriver(MainboardConfig(host="127.0.0.1", command_port=port, telemetry_port=0,
                                          param_tries=2, param_timeout_s=0.05))
    drv.start()
    try:
        with pytest.raises(UserError, match=r"mainboard udp://127.0.0.1:\d+: parameter _UPST_ADDRESS = 105 "
                                            r"not confirmed after 2 tries"):
            drv.wait_ready(1.0)
    finally:
        drv.close()
        s.close()


def test_backend_actuates_through_the_mainboard(board):
    cfg = HardwareConfig()
    for name in ("ouster", "hc05", "zed"):
        getattr(cfg, name).enabled = False
    cfg.mainboard = MainboardConfig(host="127.0.0.1", command_port=board.emu.port, bind="127.0.0.1",
                                    telemetry_port=0, upstream_address=1)
    be = HardwareBackend(cfg)
    try:
        caps = be.capabilities("robot1")
        assert caps.actuation and caps.actuation_reason == ""
        be.set_mode("robot1", Mode.WALK)
        until(lambda: be.state("robot1").mode is Mode.WALK, 3.0)
        be.send_twist("robot1", Twist(0.0, 0.0, 0.5))
        until(lambda: board.state().twist.wz > 0.2, 1.0)
    finally:
        be.close()
    cfg.mainboard.enabled = False
    be = HardwareBackend(cfg)
    try:
        assert not be.capabilities("robot1").actuation
        with pytest.raises(DriverMissing, match=r"send_twist: .*mainboard.enabled: false"):
            be.send_twist("robot1", Twist())
    finally:
        be.close()
