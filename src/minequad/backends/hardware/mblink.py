"""The Vision 60 mainboard over MBLink: MAVLink 2 over UDP (Ghost Robotics' protocol, ``HARDWARE.md``).

What goes to the mainboard (UDP 14999), each a MAVLink 2 message from system 1 / component 0:

- the body twist ``[vx, vy, wz]`` in LANDING_TARGET (``angle_x``, ``angle_y``, ``distance``), which the
  mainboard needs at >= 10 Hz: after about 1 s of silence it stops the robot;
- behaviours in SET_MODE (``base_mode`` = field id, ``custom_mode`` = value): field 12 is the action,
  0 sit, 1 stand, 2 walk; a robot stands up on STAND sent every ~300 ms until it is up, then walks;
- parameters in PARAM_SET, read back with PARAM_REQUEST_READ until the PARAM_VALUE agrees
  (``_UPST_ADDRESS``: the last octet of the computer telemetry goes to; ``UPST_LOOP_DELAY`` n:
  telemetry at about 1000/n Hz).

What comes back (UDP 15000, from system 1 / component 1): HEARTBEAT (``custom_mode``: the action in
bits 0-1, ESTOP in bit 18), CONTROL_SYSTEM_STATE (attitude quaternion, body velocity, rates) and
SYS_STATUS (battery voltage). :func:`telemetry_update` folds them into a :class:`MainboardState`.

Firmware differs between robots (the facts above are Ghost's 2021 MBLink), so every id, value and bit
lives in one table, :class:`MBLinkMap`, that a robot's hardware config can override.

:class:`MainboardDriver` is the thin node: one UDP socket (commands out, telemetry and parameter
replies in), a thread that keeps the twist going at ``twist_rate_hz`` and runs the behaviour sequence
(stand until up, then walk; ESTOP held until cleared), and ``state()`` for the backend. A twist older
than ``twist_timeout_s`` is replaced by zero: a stalled stack must not leave the robot walking on its
last command, and a dead process falls silent, which the mainboard's own 1 s timeout then stops.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pydantic
from pymavlink.dialects.v20 import common as mavlink2

from minequad.config import BaseConfig
from minequad.errors import UserError
from minequad.messages import Mode, Pose, RobotState, Twist

log = logging.getLogger(__name__)

MAV_PARAM_TYPE_REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32


class MBLinkMap(BaseConfig):
    """Every id, value and bit of the MBLink protocol the driver uses (Ghost's 2021 MBLink)."""

    system: int = pydantic.Field(1, ge=0, le=255)  # who we are (Ghost's client sends as 1 / 0)
    component: int = pydantic.Field(0, ge=0, le=255)
    target_system: int = pydantic.Field(1, ge=0, le=255)  # SET_MODE / PARAM_SET target
    target_component: int = pydantic.Field(0, ge=0, le=255)
    telemetry_system: int = pydantic.Field(1, ge=0, le=255)  # telemetry is accepted from 1 / 1 only
    telemetry_component: int = pydantic.Field(1, ge=0, le=255)
    action_field: int = pydantic.Field(12, ge=0, le=255)  # SET_MODE base_mode of the behaviour
    sit: int = 0
    stand: int = 1
    walk: int = 2
    # SET_MODE field that sets (1) and clears (0) the mainboard's ESTOP. Ghost's public sources name an
    # estop field without its id; unset, ESTOP is driven from here: SIT, twists refused until cleared.
    estop_field: int | None = pydantic.Field(None, ge=0, le=255)
    heartbeat_action_bits: int = pydantic.Field(0b11, ge=1)  # mask of the action in HEARTBEAT custom_mode
    heartbeat_estop_bit: int = pydantic.Field(18, ge=0, le=31)
    upstream_param: str = pydantic.Field("_UPST_ADDRESS", min_length=1, max_length=16)
    loop_delay_param: str = pydantic.Field("UPST_LOOP_DELAY", min_length=1, max_length=16)
    # LANDING_TARGET q: body height / roll / pitch offsets; zeros are the nominal posture
    twist_q: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def action_value(self, mode: Mode) -> int:
        return {Mode.SIT: self.sit, Mode.STAND: self.stand, Mode.WALK: self.walk}[mode]

    def action_mode(self, value: int) -> Mode | None:
        return {self.sit: Mode.SIT, self.stand: Mode.STAND, self.walk: Mode.WALK}.get(value)


class MainboardConfig(BaseConfig):
    enabled: bool = True
    host: str = "192.168.168.5"  # the mainboard
    command_port: int = pydantic.Field(14999, ge=1, le=65535)
    bind: str = "0.0.0.0"  # where telemetry arrives (the mainboard sends to 192.168.168.<upstream_address>)
    telemetry_port: int = pydantic.Field(15000, ge=0, le=65535)  # 0: any free port (tests)
    upstream_address: int = pydantic.Field(105, ge=1, le=254)  # this computer's last octet (the Xavier)
    loop_delay: int = pydantic.Field(10, ge=1, le=1000)  # telemetry at about 1000/n Hz
    twist_rate_hz: float = pydantic.Field(20.0, ge=10.0, le=200.0)  # the mainboard needs >= 10 Hz
    twist_timeout_s: float = pydantic.Field(0.3, gt=0, lt=1.0)  # an older twist is sent as zero
    stand_period_s: float = pydantic.Field(0.3, gt=0)  # STAND repeated this often until up
    param_tries: int = pydantic.Field(10, ge=1)
    param_timeout_s: float = pydantic.Field(0.3, gt=0)  # per try
    max_tilt_deg: float = pydantic.Field(60.0, gt=0, lt=180)  # roll or pitch beyond: fallen
    timeout_s: float = pydantic.Field(3.0, gt=0)  # first telemetry at start-up; longest silence after
    messages: MBLinkMap = MBLinkMap()


# ----------------------------------------------------------------------------------------- encoding
def mav(messages: MBLinkMap, system: int | None = None, component: int | None = None) -> Any:
    """A MAVLink 2 packer/parser speaking as ``system``/``component`` (default: our client's ids)."""
    m = mavlink2.MAVLink(None, system if system is not None else messages.system,
                         component if component is not None else messages.component)
    m.robust_parsing = True  # a bad datagram is skipped, not raised
    return m


def twist_packet(m: Any, messages: MBLinkMap, twist: Twist, time_usec: int) -> bytes:
    return m.landing_target_encode(time_usec, 0, 0, float(twist.vx), float(twist.vy), float(twist.wz),
                                   0.0, 0.0, q=messages.twist_q).pack(m)


def mode_packet(m: Any, messages: MBLinkMap, field_id: int, value: int) -> bytes:
    return m.set_mode_encode(messages.target_system, field_id, value).pack(m)


def param_set_packet(m: Any, messages: MBLinkMap, name: str, value: float) -> bytes:
    return m.param_set_encode(messages.target_system, messages.target_component, name.encode("ascii"),
                              float(value), MAV_PARAM_TYPE_REAL32).pack(m)


def param_read_packet(m: Any, messages: MBLinkMap, name: str) -> bytes:
    return m.param_request_read_encode(messages.target_system, messages.target_component,
                                       name.encode("ascii"), -1).pack(m)


def parse(m: Any, data: bytes) -> list[Any]:
    """The MAVLink messages in one datagram; CRC failures and garbage are dropped."""
    try:
        msgs = m.parse_buffer(data) or []
    except mavlink2.MAVError:
        return []
    return [x for x in msgs if x.get_type() != "BAD_DATA"]


# ----------------------------------------------------------------------------------------- telemetry
@dataclass(frozen=True)
class MainboardState:
    """What the mainboard last said of itself (``None``: not heard yet)."""

    stamp: float | None = None  # host time of the last telemetry message
    action: int | None = None
    estop: bool = False
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # w, x, y, z: attitude
    body_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rates: tuple[float, float, float] = (0.0, 0.0, 0.0)  # roll, pitch, yaw rate
    battery_v: float | None = None
    messages: int = 0


def telemetry_update(st: MainboardState, msg: Any, now: float, messages: MBLinkMap) -> MainboardState:
    """``st`` with one telemetry message folded in; a message from another system/component is ignored."""
    if (msg.get_srcSystem(), msg.get_srcComponent()) != (messages.telemetry_system,
                                                          messages.telemetry_component):
        return st
    kind = msg.get_type()
    if kind == "HEARTBEAT":
        cm = int(msg.custom_mode)
        return replace(st, stamp=now, messages=st.messages + 1, action=cm & messages.heartbeat_action_bits,
                       estop=bool(cm >> messages.heartbeat_estop_bit & 1))
    if kind == "CONTROL_SYSTEM_STATE":
        q = np.asarray(msg.q, float)
        n = float(np.linalg.norm(q))
        quat = tuple(float(v) for v in q / n) if np.isfinite(n) and n > 1e-6 else st.quaternion
        return replace(st, stamp=now, messages=st.messages + 1, quaternion=quat,  # type: ignore[arg-type]
                       body_velocity=(float(msg.x_vel), float(msg.y_vel), float(msg.z_vel)),
                       rates=(float(msg.roll_rate), float(msg.pitch_rate), float(msg.yaw_rate)))
    if kind == "SYS_STATUS":
        return replace(st, stamp=now, messages=st.messages + 1, battery_v=float(msg.voltage_battery) / 1000.0)
    return st


def tilt_deg(quaternion: tuple[float, float, float, float]) -> float:
    """Angle between the body's up axis and the world's: roll and pitch together."""
    w, x, y, z = quaternion
    up_z = 1.0 - 2.0 * (x * x + y * y)  # z component of the body z axis in the world
    return float(np.degrees(np.arccos(np.clip(up_z, -1.0, 1.0))))


def robot_state(st: MainboardState, messages: MBLinkMap, max_tilt_deg: float, stamp: float) -> RobotState:
    """The backend's RobotState: the mainboard knows its attitude, not where it is (position zero)."""
    mode = Mode.ESTOP if st.estop else (messages.action_mode(st.action) if st.action is not None else None)
    vx, vy, _ = st.body_velocity
    return RobotState(stamp, Pose(np.zeros(3), np.asarray(st.quaternion, float)), mode or Mode.SIT,
                      tilt_deg(st.quaternion) > max_tilt_deg, Twist(vx, vy, st.rates[2]), st.battery_v)


# ----------------------------------------------------------------------------------------- the driver
@dataclass
class MainboardCounters:
    twists_sent: int = 0
    zero_twists_sent: int = 0  # stale or not walking: zero sent instead
    modes_sent: int = 0
    params_sent: int = 0
    telemetry: int = 0
    bad_datagrams: int = 0
    last_telemetry_s: float | None = None
    sent_modes: list[tuple[float, int, int]] = field(default_factory=list)  # (time, field, value), last 50


class MainboardDriver:
    """One Vision 60 mainboard: twist and behaviours out, telemetry in (see the module docstring)."""

    def __init__(self, cfg: MainboardConfig, now: Callable[[], float] = time.monotonic) -> None:
        self.cfg, self.now = cfg, now
        self.messages = cfg.messages
        self.address = f"udp://{cfg.host}:{cfg.command_port}"
        self.error: str | None = None
        self.counters = MainboardCounters()
        self._mav = mav(cfg.messages)
        self._tx_lock = threading.Lock()
        self._rx_mav = mav(cfg.messages)
        self._lock = threading.Lock()
        self._state = MainboardState()
        self._twist, self._twist_at = Twist(), -np.inf
        self._desired = Mode.SIT
        self._desired_at = -np.inf
        self._last_action_send = -np.inf
        self._params: dict[str, float] = {}
        self._param_event = threading.Condition(self._lock)
        self._halt = threading.Event()
        self._ready = threading.Event()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((cfg.bind, cfg.telemetry_port))
        except OSError as e:
            self.sock.close()
            raise UserError(f"mainboard: cannot listen for telemetry on {cfg.bind}:{cfg.telemetry_port} "
                            f"({e.strerror or e})") from None
        self.sock.settimeout(0.05)
        self.telemetry_port = self.sock.getsockname()[1]
        self._threads = [threading.Thread(target=self._rx, name="mblink-rx", daemon=True),
                         threading.Thread(target=self._tx, name="mblink-tx", daemon=True)]

    # ------------------------------------------------------------------ life cycle
    def start(self) -> None:
        for t in self._threads:
            t.start()

    def wait_ready(self, timeout_s: float) -> None:
        """Set the upstream address and telemetry rate (each read back), then wait for telemetry."""
        self.set_param(self.messages.upstream_param, self.cfg.upstream_address)
        self.set_param(self.messages.loop_delay_param, self.cfg.loop_delay)
        deadline = self.now() + timeout_s
        while self._state.stamp is None:
            if self.error is not None:
                raise UserError(f"mainboard {self.address}: {self.error}")
            if self.now() > deadline:
                raise UserError(f"mainboard {self.address}: no telemetry on UDP {self.telemetry_port} within "
                                f"{timeout_s:g} s; check the robot is on, its RC remote is in MAVLink mode, "
                                f"Ghost's own 'ghost' service is stopped and upstream_address is this "
                                f"computer's last octet")
            time.sleep(0.01)
        self._ready.set()

    def close(self) -> None:
        self._halt.set()
        for t in self._threads:
            if t.is_alive() and t is not threading.current_thread():
                t.join(timeout=1.0)
        if self._ready.is_set():  # leave it standing still rather than walking on a stale twist
            try:
                self._send(lambda m: twist_packet(m, self.messages, Twist(), self._usec()))
            except OSError:
                pass
        self.sock.close()

    # ------------------------------------------------------------------ commands (any thread)
    def command(self, twist: Twist) -> None:
        """The twist to hold; sent at once when walking (no wait for the next tick), then at rate. Every
        call sends, not only a changed twist: with the tx thread sending what it read a moment before,
        a send on change only can leave an old twist the last one out for a tick (measured: p99 13-36 ms
        against 2 ms)."""
        with self._lock:
            self._twist, self._twist_at = twist, self.now()
            walking = self._walking()
        if walking and self._ready.is_set():
            self._send_twist(twist)

    def set_mode(self, mode: Mode) -> None:
        """Ask for a behaviour; the tx thread sequences it (stand until up, then walk; ESTOP first)."""
        with self._lock:
            if mode != self._desired:
                self._desired, self._desired_at = mode, self.now()
                self._last_action_send = -np.inf
        if mode is Mode.ESTOP and self._ready.is_set():
            self._step()  # at once: do not wait for the tick

    def state(self) -> RobotState:
        with self._lock:
            st, want = self._state, self._desired
        stamp = self.now() if st.stamp is None else st.stamp
        rs = robot_state(st, self.messages, self.cfg.max_tilt_deg, stamp)
        if want is Mode.ESTOP and rs.mode is Mode.SIT:  # held here (no estop field): sat, twists refused
            rs = replace(rs, mode=Mode.ESTOP)
        return rs

    @property
    def mainboard(self) -> MainboardState:
        return self._state

    def set_param(self, name: str, value: float) -> None:
        """PARAM_SET, then PARAM_REQUEST_READ until the mainboard's PARAM_VALUE equals ``value``."""
        for _ in range(self.cfg.param_tries):
            self._send(lambda m: param_set_packet(m, self.messages, name, value))
            self._send(lambda m: param_read_packet(m, self.messages, name))
            self.counters.params_sent += 1
            deadline = self.now() + self.cfg.param_timeout_s
            with self._lock:
                while self._params.get(name) != float(value) and self.now() < deadline:
                    self._param_event.wait(timeout=max(deadline - self.now(), 0.0))
                if self._params.get(name) == float(value):
                    return
        raise UserError(f"mainboard {self.address}: parameter {name} = {value:g} not confirmed after "
                        f"{self.cfg.param_tries} tries (no PARAM_VALUE reply): is the mainboard on this "
                        f"network?")

    # ------------------------------------------------------------------ threads
    def _usec(self) -> int:
        return int(time.monotonic() * 1e6)

    def _send(self, make: Callable[[Any], bytes]) -> None:
        """Pack with ``make(mav)`` and send; one thread at a time: pymavlink's packer (its sequence
        number and buffers) is not thread-safe, and the caller's and the tx thread's sends interleave."""
        with self._tx_lock:
            self.sock.sendto(make(self._mav), (self.cfg.host, self.cfg.command_port))

    def _send_twist(self, twist: Twist) -> None:
        self._send(lambda m: twist_packet(m, self.messages, twist, self._usec()))
        if twist == Twist():
            self.counters.zero_twists_sent += 1
        else:
            self.counters.twists_sent += 1

    def _send_mode(self, field_id: int, value: int) -> None:
        self._send(lambda m: mode_packet(m, self.messages, field_id, value))
        self.counters.modes_sent += 1
        self.counters.sent_modes = [*self.counters.sent_modes[-49:], (self.now(), field_id, value)]

    def _walking(self) -> bool:
        st = self._state
        return (self._desired is Mode.WALK and not st.estop
                and st.action == self.messages.walk)

    def _rx(self) -> None:
        while not self._halt.is_set():
            try:
                data, _ = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError as e:
                if not self._halt.is_set():
                    self.error = f"telemetry socket failed: {e}"
                return
            msgs = parse(self._rx_mav, data)
            if not msgs:
                self.counters.bad_datagrams += 1
            now = self.now()
            with self._lock:
                for m in msgs:
                    if m.get_type() == "PARAM_VALUE":
                        self._params[m.param_id] = float(m.param_value)
                        self._param_event.notify_all()
                        continue
                    st = telemetry_update(self._state, m, now, self.messages)
                    if st is not self._state:
                        self.counters.telemetry += 1
                        self.counters.last_telemetry_s = now
                    self._state = st

    def _tx(self) -> None:
        period = 1.0 / self.cfg.twist_rate_hz
        nxt = time.monotonic()
        while not self._halt.wait(max(0.0, nxt - time.monotonic())):
            nxt += period
            if not self._ready.is_set():
                continue
            try:
                self._step()
            except OSError as e:
                self.error = f"command socket failed: {e}"
                return

    def _step(self) -> None:
        """One tick: the behaviour sequence, then the twist (zero unless walking on a fresh command)."""
        now = self.now()
        with self._lock:
            st, want = self._state, self._desired
            twist = self._twist if now - self._twist_at <= self.cfg.twist_timeout_s else Twist()
            due = now - self._last_action_send >= self.cfg.stand_period_s
            if due:
                self._last_action_send = now
        m = self.messages
        if want is Mode.ESTOP:
            if m.estop_field is not None:
                if not st.estop and due:
                    self._send_mode(m.estop_field, 1)
            elif st.action != m.sit and due:
                self._send_mode(m.action_field, m.sit)
            self._send_twist(Twist())
            return
        if st.estop and m.estop_field is not None:  # clear it first
            if due:
                self._send_mode(m.estop_field, 0)
            self._send_twist(Twist())
            return
        if due:
            if want is Mode.SIT and st.action != m.sit:
                self._send_mode(m.action_field, m.sit)
            elif want in (Mode.STAND, Mode.WALK) and st.action not in (m.stand, m.walk):
                self._send_mode(m.action_field, m.stand)  # stand first, repeated until up
            elif want is Mode.STAND and st.action == m.walk:
                self._send_mode(m.action_field, m.stand)
            elif want is Mode.WALK and st.action == m.stand:
                self._send_mode(m.action_field, m.walk)
        with self._lock:
            walking = self._walking()
        self._send_twist(twist if walking else Twist())
