"""The robot's devices emulated on loopback: a simulated Vision 60 in a mine behind the real wire protocols.

``minequad hardware emulate --mine DIR`` runs one robot of a :class:`~minequad.backends.sim.SimBackend`
paced to wall time and speaks, on this machine:

- **MBLink** (:class:`MainboardEmulator`): MAVLink 2 on UDP 14999; twists and behaviours drive the
  simulated robot, telemetry (HEARTBEAT, CONTROL_SYSTEM_STATE, SYS_STATUS) goes to
  ``<upstream net>.<_UPST_ADDRESS>:15000`` at 1000/``UPST_LOOP_DELAY`` Hz. It keeps the mainboard's
  rules: STAND takes ``stand_time_s`` to get up, WALK is refused until the robot is up, twists count
  only while walking, and after 1 s without a command the robot stops;
- an **OS-1-64 with firmware 1.x** (:class:`Os1Emulator`): the TCP 7501 text commands the driver asks
  for its metadata, and lidar (UDP 7502) and IMU (UDP 7503) packets made from the simulated LiDAR and
  IMU (:func:`~minequad.backends.hardware.replay.scan_to_packets`), each lidar packet sent when its
  last column is one sweep old (a sweep is simulated whole at its end, so the packets of a sweep go
  out over the next one rather than in one 800 kB burst);
- an **HC-05** (:class:`Hc05Emulator`) on a pseudo-terminal: the AT dialogue, with each inquiry
  answered from the simulated Bluetooth scan of the phones in the mine;
- a **ZED Mini** (:class:`ZedEmulator`): the simulated pair as a named pipe of side-by-side JPEG frames,
  which the ZED driver reads as a live stream (there is no loopback V4L2 device here), and its
  calibration file;
- a **FLIR Boson** (:class:`BosonEmulator`): its serial control channel on a pseudo-terminal (FFC, FPA
  temperature) and its video as raw Y16 frames into a named pipe, from the simulated thermal camera.

Nothing here is on the robot's path: :class:`~minequad.backends.hardware.HardwareBackend` and the
stack above it run unchanged against these sockets.
"""

from __future__ import annotations

import json
import logging
import os
import select
import socket
import struct
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from minequad.backends.hardware.boson import (
    FFC,
    FPA_TEMPERATURE,
    FrameReader,
    Packet,
    decode_frame,
    encode_frame,
)
from minequad.backends.hardware.mblink import MAV_PARAM_TYPE_REAL32, MBLinkMap, mav, parse
from minequad.backends.hardware.ouster import OusterMetadata, parse_metadata
from minequad.backends.hardware.replay import imu_packet, metadata_doc, scan_to_packets
from minequad.errors import UserError
from minequad.messages import BluetoothScan, Imu, LidarScan, Mode, ThermalImage, Twist

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------------------- MBLink
@dataclass
class MainboardCounts:
    twists: int = 0  # twists applied (walking)
    twists_ignored: int = 0  # twists while not walking
    modes: Counter = field(default_factory=Counter)  # behaviour requests by name
    refused: int = 0  # WALK while not up
    estops: int = 0
    params: int = 0
    timeouts: int = 0  # 1 s without a command: robot stopped
    telemetry: int = 0
    bad: int = 0  # datagrams that were not MAVLink from our client


class MainboardEmulator:
    """The mainboard's side of MBLink on one UDP socket, driving ``robot`` of ``backend``."""

    def __init__(self, backend: Any, robot: str, bind: str = "127.0.0.1", port: int = 14999,
                 telemetry_port: int = 15000, upstream_net: str = "127.0.0",
                 messages: MBLinkMap | None = None, stand_time_s: float = 1.0,
                 comms_timeout_s: float = 1.0) -> None:
        """``telemetry_port`` 0: telemetry goes back to the address the commands come from (tests)."""
        self.backend, self.robot = backend, robot
        self.messages = m = messages or MBLinkMap()
        self.telemetry_port, self.upstream_net = telemetry_port, upstream_net
        self.stand_time_s, self.comms_timeout_s = stand_time_s, comms_timeout_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((bind, port))
        except OSError as e:
            self.sock.close()
            raise UserError(f"emulator: mainboard port {bind}:{port}: {e.strerror or e}") from None
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self._rx = mav(m)
        self._tx = mav(m, m.telemetry_system, m.telemetry_component)
        self.params: dict[str, float] = {m.upstream_param: 0.0, m.loop_delay_param: 10.0}
        self.action = m.sit
        self.estop = False
        self.standing_since: float | None = None
        self.last_command: float | None = None
        self.stopped = True  # no twist in force
        self.sender: tuple[str, int] | None = None
        self.next_telemetry = 0.0
        self.counts = MainboardCounts()

    def _set_robot(self, mode: Mode) -> None:
        self.backend.set_mode(self.robot, mode)

    def poll(self, now: float) -> None:
        """Handle every datagram waiting, the stand-up clock and the comms timeout, at time ``now``."""
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            msgs = [x for x in parse(self._rx, data)
                    if (x.get_srcSystem(), x.get_srcComponent()) == (self.messages.system,
                                                                      self.messages.component)]
            if not msgs:
                self.counts.bad += 1
                continue
            self.sender = addr
            self.last_command = now
            for x in msgs:
                self._handle(x, now, addr)
        m = self.messages
        if self.standing_since is not None and now - self.standing_since >= self.stand_time_s:
            self.standing_since = None
            self.action = m.stand
            self._set_robot(Mode.STAND)
        if (not self.stopped and self.last_command is not None
                and now - self.last_command > self.comms_timeout_s):
            self.backend.send_twist(self.robot, Twist())
            self.stopped = True
            self.counts.timeouts += 1

    def _handle(self, x: Any, now: float, addr: tuple[str, int]) -> None:
        m, kind = self.messages, x.get_type()
        if kind == "LANDING_TARGET":
            if self.action == m.walk and not self.estop:
                tw = Twist(float(x.angle_x), float(x.angle_y), float(x.distance))
                self.backend.send_twist(self.robot, tw)
                self.stopped = False
                self.counts.twists += 1
            else:
                self.counts.twists_ignored += 1
        elif kind == "SET_MODE":
            self._behaviour(int(x.base_mode), int(x.custom_mode), now)
        elif kind == "PARAM_SET":
            self.params[x.param_id] = float(x.param_value)
            self.counts.params += 1
        elif kind == "PARAM_REQUEST_READ":
            if x.param_id in self.params:
                names = sorted(self.params)
                msg = self._tx.param_value_encode(x.param_id.encode("ascii"), self.params[x.param_id],
                                                  MAV_PARAM_TYPE_REAL32, len(names), names.index(x.param_id))
                self.sock.sendto(msg.pack(self._tx), self._telemetry_address(addr))

    def _behaviour(self, field_id: int, value: int, now: float) -> None:
        m = self.messages
        if m.estop_field is not None and field_id == m.estop_field:
            if value and not self.estop:
                self.estop, self.action, self.standing_since = True, m.sit, None
                self.counts.estops += 1
                self._set_robot(Mode.ESTOP)
            elif not value and self.estop:
                self.estop = False
                self._set_robot(Mode.SIT)
            return
        if field_id != m.action_field or self.estop:
            self.counts.refused += 1
            return
        name = {m.sit: "sit", m.stand: "stand", m.walk: "walk"}.get(value)
        self.counts.modes[name or f"action {value}"] += 1
        if value == m.sit:
            self.action, self.standing_since = m.sit, None
            self._set_robot(Mode.SIT)
        elif value == m.stand:
            if self.action == m.walk:
                self.action = m.stand
                self._set_robot(Mode.STAND)
            elif self.action == m.sit and self.standing_since is None:
                self.standing_since = now  # getting up
        elif value == m.walk:
            if self.action in (m.stand, m.walk):
                self.action = m.walk
                self._set_robot(Mode.WALK)
            else:
                self.counts.refused += 1

    def _telemetry_address(self, sender: tuple[str, int]) -> tuple[str, int]:
        if self.telemetry_port == 0:
            return sender
        upst = int(self.params.get(self.messages.upstream_param, 0))
        host = f"{self.upstream_net}.{upst}" if 0 < upst < 255 else sender[0]
        return host, self.telemetry_port

    def send_telemetry(self, now: float) -> None:
        """HEARTBEAT, CONTROL_SYSTEM_STATE and SYS_STATUS, at the rate UPST_LOOP_DELAY asks."""
        if self.sender is None or now < self.next_telemetry:
            return
        delay_ms = max(self.params.get(self.messages.loop_delay_param, 10.0), 1.0)
        self.next_telemetry = max(self.next_telemetry + delay_ms / 1000.0, now)
        m, st = self.messages, self.backend.state(self.robot)
        cm = (self.action & m.heartbeat_action_bits) | (int(self.estop) << m.heartbeat_estop_bit)
        tw = st.twist
        q = [float(v) for v in st.pose.quaternion]
        usec = int(now * 1e6)
        pkts = [
            self._tx.heartbeat_encode(10, 0, 0, cm, 4),  # MAV_TYPE_GROUND_ROVER, generic, active
            self._tx.control_system_state_encode(usec, 0.0, 0.0, 0.0, float(tw.vx), float(tw.vy), 0.0,
                                                 0.0, 0.0, 0.0, 0.0, [0.0] * 3, [0.0] * 3, q,
                                                 0.0, 0.0, float(tw.wz)),
            # a battery at 50.4 V losing 0.2 V a minute
            self._tx.sys_status_encode(0, 0, 0, 0, int(50400 - 200 * now / 60), -1, -1, 0, 0, 0, 0, 0, 0),
        ]
        addr = self._telemetry_address(self.sender)
        for p in pkts:
            self.sock.sendto(p.pack(self._tx), addr)
        self.counts.telemetry += 1

    def close(self) -> None:
        self.sock.close()


# --------------------------------------------------------------------------------------------- OS-1
class Os1Emulator:
    """An OS-1-64 on firmware 1.x: TCP text commands, and lidar/IMU UDP packets of a simulated robot."""

    def __init__(self, doc: dict[str, Any], bind: str = "127.0.0.1", tcp_port: int = 7501,
                 dest: str = "127.0.0.1", lidar_port: int = 7502, imu_port: int = 7503) -> None:
        """``doc``: flat 1.x metadata (:func:`~minequad.backends.hardware.replay.metadata_doc`)."""
        self.doc = doc
        self.meta: OusterMetadata = parse_metadata(doc, "emulated OS-1")
        self.dest, self.lidar_port, self.imu_port = dest, lidar_port, imu_port
        self.replies = {
            "get_sensor_info": {"prod_sn": doc["prod_sn"], "build_rev": "v1.13.0", "status": "RUNNING",
                                "prod_line": "OS-1-64"},
            "get_beam_intrinsics": {k: doc[k] for k in ("beam_altitude_angles", "beam_azimuth_angles",
                                                        "lidar_origin_to_beam_origin_mm")},
            "get_imu_intrinsics": {"imu_to_sensor_transform": doc["imu_to_sensor_transform"]},
            "get_lidar_intrinsics": {"lidar_to_sensor_transform": doc["lidar_to_sensor_transform"]},
        }
        try:
            self.server = socket.create_server((bind, tcp_port))
        except OSError as e:
            raise UserError(f"emulator: OS-1 TCP port {bind}:{tcp_port}: {e.strerror or e}") from None
        self.server.settimeout(0.1)
        self.tcp_port = self.server.getsockname()[1]
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._pending: deque[tuple[float, bytes]] = deque()  # (due sim time, lidar packet)
        self.frame_id = 0
        self.counts: Counter[str] = Counter()
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="os1-tcp", daemon=True)
        self._thread.start()

    def _config(self) -> dict[str, Any]:
        return {"lidar_mode": f"{self.meta.columns}x{self.meta.rate_hz}", "udp_ip": self.dest,
                "udp_port_lidar": self.lidar_port, "udp_port_imu": self.imu_port}

    def reply(self, cmd: str) -> str:
        """The sensor's answer line to one text command."""
        self.counts[f"tcp {cmd.split(' ')[0]}"] += 1
        if cmd in self.replies:
            return json.dumps(self.replies[cmd])
        if cmd == "get_config_param active":
            return json.dumps(self._config())
        parts = cmd.split()
        if len(parts) == 3 and parts[0] == "set_config_param":
            key, val = parts[1], parts[2]
            if key == "udp_ip":
                self.dest = val
            elif key in ("udp_port_lidar", "udp_port_imu") and val.isdigit():
                setattr(self, key.removeprefix("udp_").replace("port_", "") + "_port", int(val))
            else:
                return "error: unknown config param"
            return "set_config_param"
        if cmd == "reinitialize":
            return "reinitialize"
        return "error: unknown command"

    def _serve(self) -> None:
        while not self._halt.is_set():
            try:
                conn, _ = self.server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(target=self._client, args=(conn,), daemon=True).start()

    def _client(self, conn: socket.socket) -> None:
        with conn, conn.makefile("rwb") as f:
            try:
                for raw in f:
                    f.write(self.reply(raw.decode("ascii", "replace").strip()).encode() + b"\n")
                    f.flush()
            except OSError:
                pass

    def on_scan(self, scan: LidarScan) -> None:
        stamps = np.rint(np.asarray(scan.column_stamps, float) * 1e9).astype(np.int64)
        period = 1.0 / self.meta.rate_hz
        for i, pkt in enumerate(scan_to_packets(scan, self.meta, self.frame_id, stamps)):
            last = float(scan.column_stamps[min(16 * i + 15, self.meta.columns - 1)])
            self._pending.append((last + period, pkt))
        self.frame_id += 1

    def on_imu(self, msg: Imu) -> None:
        pkt = imu_packet(int(round(msg.stamp * 1e9)), msg.angular_velocity, msg.linear_acceleration)
        self.udp.sendto(pkt, (self.dest, self.imu_port))
        self.counts["imu packets"] += 1

    def flush(self, t: float) -> None:
        """Send the lidar packets due by simulated time ``t``."""
        while self._pending and self._pending[0][0] <= t:
            self.udp.sendto(self._pending.popleft()[1], (self.dest, self.lidar_port))
            self.counts["lidar packets"] += 1

    def close(self) -> None:
        self._halt.set()
        self.server.close()
        self._thread.join(timeout=1.0)
        self.udp.close()


# ------------------------------------------------------------------------------------- serial ports
class Pty:
    """A serial device's emulated port: a pseudo-terminal (``master`` is the device's end, ``path`` the
    one a driver opens), with an optional symlink at a fixed path for the driver's config."""

    def __init__(self, link: Path | None = None) -> None:
        self.master, self.slave = os.openpty()
        self.path = os.ttyname(self.slave)
        self.link = link
        if link is not None:
            link.parent.mkdir(parents=True, exist_ok=True)
            link.unlink(missing_ok=True)
            link.symlink_to(self.path)

    def close(self) -> None:
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


# -------------------------------------------------------------------------------------------- HC-05
class Hc05Emulator:
    """An HC-05 in AT mode on a pseudo-terminal, answering inquiries with the latest simulated scan."""

    def __init__(self, link: Path | None = None) -> None:
        self.pty = Pty(link)
        self.master, self.path, self.link = self.pty.master, self.pty.path, link
        self.scan: BluetoothScan | None = None
        self.role, self.inqm = 0, (1, 9, 2)
        self.counts: Counter[str] = Counter()
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hc05", daemon=True)
        self._thread.start()

    def on_scan(self, scan: BluetoothScan) -> None:
        self.scan = scan

    def _send(self, text: str) -> None:
        os.write(self.master, text.encode("ascii"))

    def _run(self) -> None:
        buf = b""
        while not self._halt.is_set():
            r, _, _ = select.select([self.master], [], [], 0.05)
            if not r:
                continue
            try:
                buf += os.read(self.master, 1024)
            except OSError:
                return
            while b"\r\n" in buf:
                line, buf = buf.split(b"\r\n", 1)
                self.handle(line.decode("ascii", "replace"))

    def handle(self, cmd: str) -> None:
        self.counts[cmd.split("=")[0]] += 1
        if cmd in ("AT", "AT+INIT", "AT+IAC=9E8B33", "AT+CLASS=0"):
            self._send("OK\r\n")
        elif cmd == "AT+ROLE=1":
            self.role = 1
            self._send("OK\r\n")
        elif cmd.startswith("AT+INQM="):
            try:
                self.inqm = tuple(int(x) for x in cmd.split("=")[1].split(","))  # type: ignore[assignment]
            except ValueError:
                self._send("ERROR:(1C)\r\n")
                return
            self._send("OK\r\n")
        elif cmd == "AT+VERSION?":
            self._send("+VERSION:2.0-20100601\r\nOK\r\n")
        elif cmd == "AT+INQ":
            if self.role != 1:
                self._send("ERROR:(16)\r\n")
                return
            if self._halt.wait(1.28 * self.inqm[2]):  # the inquiry takes its length
                return
            devices = self.scan.devices if self.scan is not None else ()
            for d in devices[: self.inqm[1]]:
                h = d.mac.replace(":", "")
                raw = int(round(d.rssi_dbm)) & 0xFFFF  # 16-bit two's complement
                addr = f"{int(h[:4], 16):X}:{int(h[4:6], 16):X}:{int(h[6:], 16):X}"
                self._send(f"+INQ:{addr},5A020C,{raw:X}\r\n")
            self._send("OK\r\n")
        else:
            self._send("ERROR:(0)\r\n")

    def close(self) -> None:
        self._halt.set()
        self._thread.join(timeout=2.0)
        self.pty.close()


# ------------------------------------------------------------------------------- cameras via pipes
class FrameFifo:
    """Frames into a named pipe, for a camera driver reading the other end (there is no loopback V4L2
    device here). A writer thread sends the newest ``keep`` frames whenever the pipe has a reader;
    older ones are dropped, as a camera drops the frames nobody grabs, so the simulation never waits
    for the robot's side. A reader that leaves mid-frame makes the next one start at a frame boundary.
    ``counts`` (the emulator's) gets ``frames``, ``frames_dropped``, ``frames_written``, ``readers``."""

    def __init__(self, path: Path, counts: Counter[str], keep: int = 2, device: str = "camera") -> None:
        self.path, self.counts = path, counts
        make_fifo(path, device)
        self._frames: deque[bytes] = deque(maxlen=keep)
        self._ready = threading.Condition()
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._write_frames, name=f"{device} video", daemon=True)
        self._thread.start()

    def put(self, frame: bytes) -> None:
        with self._ready:
            if len(self._frames) == self._frames.maxlen:
                self.counts["frames_dropped"] += 1
            self._frames.append(frame)
            self.counts["frames"] += 1
            self._ready.notify()

    def _next_frame(self) -> bytes | None:
        with self._ready:
            if not self._frames:
                self._ready.wait(0.1)
            return self._frames.popleft() if self._frames else None

    def _write_frames(self) -> None:
        fd = None
        try:
            while not self._halt.is_set():
                if fd is None:
                    fd = open_fifo_writer(self.path)
                    if fd is None:  # no reader yet: frames pile up in the queue, the oldest dropped
                        self._halt.wait(0.05)
                        continue
                    self.counts["readers"] += 1
                frame = self._next_frame()
                if frame is None:
                    continue
                if write_all(fd, frame, self._halt):
                    self.counts["frames_written"] += 1
                else:  # the reader left: the next one starts at a frame boundary
                    os.close(fd)
                    fd = None
        finally:
            if fd is not None:
                os.close(fd)  # the reader sees the end of the stream: the camera stopped

    def close(self) -> None:
        self._halt.set()
        self._thread.join(timeout=2.0)
        if self.path.is_fifo():
            self.path.unlink()


def make_fifo(path: Path, device: str) -> None:
    """A fresh FIFO at ``path``, replacing a stale one (an emulator that was killed); anything else
    there is left alone (``device`` names the emulator in the error)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.is_fifo():
        path.unlink()
    elif path.exists() or path.is_symlink():
        raise UserError(f"{device} emulator: {path} exists and is not a FIFO; not replacing it")
    os.mkfifo(path)


def open_fifo_writer(path: Path) -> int | None:
    """The FIFO's write end, non-blocking; None while nobody reads it (ENXIO) or it is gone."""
    try:
        return os.open(path, os.O_WRONLY | os.O_NONBLOCK)
    except OSError:
        return None


def write_all(fd: int, data: bytes, halt: threading.Event) -> bool:
    """The whole of ``data`` (a frame is larger than the pipe's buffer); False if the reader left or
    ``halt`` was set."""
    view = memoryview(data)
    while view:
        if halt.is_set():
            return False
        _, w, _ = select.select([], [fd], [], 0.1)
        if not w:
            continue
        try:
            view = view[os.write(fd, view):]
        except BlockingIOError:
            continue
        except BrokenPipeError:
            return False
    return True


# --------------------------------------------------------------------------------------------- ZED
def zed_conf(k: Any, baseline_m: float) -> str:
    """A Stereolabs ``SN<serial>.conf`` of an ideal ZED Mini at VGA: both cameras ``k``, no distortion,
    the right one ``baseline_m`` along x (what the simulated pair is)."""
    cam = f"fx={k.fx}\nfy={k.fy}\ncx={k.cx}\ncy={k.cy}\nk1=0\nk2=0\n"
    return (f"[LEFT_CAM_VGA]\n{cam}\n[RIGHT_CAM_VGA]\n{cam}\n"
            f"[STEREO]\nBaseline={1000.0 * baseline_m}\nTY=0\nTZ=0\nCV_VGA=0\nRX_VGA=0\nRZ_VGA=0\n")


class ZedEmulator:
    """A ZED Mini as a named pipe of side-by-side JPEG frames (what the ZED driver reads from a pipe), and
    its calibration file, from the simulated stereo pair."""

    def __init__(self, pipe: Path, conf: Path, k: Any, baseline_m: float, quality: int = 90) -> None:
        self.pipe, self.conf, self.quality = pipe, conf, quality
        self.counts: Counter[str] = Counter()
        # the newest view only, as the driver grabs it
        self.fifo = FrameFifo(pipe, self.counts, keep=1, device="zed")
        conf.write_text(zed_conf(k, baseline_m))

    def on_stereo(self, msg: Any) -> None:
        import cv2

        sbs = cv2.cvtColor(np.hstack([msg.left, msg.right]), cv2.COLOR_RGB2BGR)
        ok, buf = cv2.imencode(".jpg", sbs, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        self.fifo.put(buf.tobytes())

    def close(self) -> None:
        self.fifo.close()
        self.conf.unlink(missing_ok=True)


# -------------------------------------------------------------------------------------- the robot
@dataclass
class EmulatorPorts:
    bind: str = "127.0.0.1"
    mainboard: int = 14999
    telemetry: int = 15000  # 0: back to the command's sender
    upstream_net: str = "127.0.0"
    os1_tcp: int = 7501
    os1_lidar: int = 7502
    os1_imu: int = 7503


class Emulator:
    """One simulated robot behind its devices, stepped to wall time by :meth:`run`."""

    def __init__(self, backend: Any, robot: str, ports: EmulatorPorts | None = None,
                 hc05_link: Path | None = None, messages: MBLinkMap | None = None,
                 zed_dir: Path | None = None) -> None:
        """``zed_dir``: where the ZED's pipe (``zed.mjpeg``) and calibration (``zed.conf``) go, when the
        backend streams ``stereo``, and the Boson's pipe (``boson.y16``) and control port
        (``boson-serial``) when it streams ``thermal``; None: no cameras."""
        p = self.ports = ports or EmulatorPorts()
        self.backend, self.robot = backend, robot
        geo = backend.beam_geometry(robot)
        lidar = backend.cfg.lidar
        # the simulated beams fire together (no per-beam azimuth offset) from the lidar origin
        doc = metadata_doc(geo.elevations, lidar.columns, int(round(lidar.rate_hz)), None, 0.0, nested=False)
        doc["prod_sn"] = f"emulated-{robot}"
        self.mainboard = self.os1 = self.hc05 = self.zed = self.boson = None
        try:
            self.mainboard = MainboardEmulator(backend, robot, p.bind, p.mainboard, p.telemetry,
                                               p.upstream_net, messages)
            self.os1 = Os1Emulator(doc, p.bind, p.os1_tcp, p.bind, p.os1_lidar, p.os1_imu)
            self.hc05 = Hc05Emulator(hc05_link)
            if zed_dir is not None and "stereo" in backend.capabilities(robot).streams:
                from minequad.sensors.camera import camera_intrinsics

                body = backend.world.robot(robot)
                k = camera_intrinsics(backend.world.model, body.camera_name("zed_left"),
                                      *backend.cfg.stereo.size)
                base = float(np.linalg.norm(body.site_pose("zed_left").position
                                            - body.site_pose("zed_right").position))
                self.zed = ZedEmulator(zed_dir / "zed.mjpeg", zed_dir / "zed.conf", k, base)
            if zed_dir is not None and "thermal" in backend.capabilities(robot).streams:
                self.boson = BosonEmulator(zed_dir / "boson.y16", zed_dir / "boson-serial",
                                           backend.cfg.thermal.size)
        except BaseException:
            self.close()
            raise
        backend.subscribe(robot, "lidar", self.os1.on_scan)
        backend.subscribe(robot, "imu", self.os1.on_imu)
        backend.subscribe(robot, "bluetooth", self.hc05.on_scan)
        if self.zed is not None:
            backend.subscribe(robot, "stereo", self.zed.on_stereo)
        if self.boson is not None:
            backend.subscribe(robot, "thermal", self.boson.on_thermal)
        self.t0 = backend.clock.now()
        self._last_pose = backend.state(robot).pose.position.copy()
        self.distance_m = 0.0
        self.falls = 0
        self._fallen = False
        self.wall_s = 0.0

    def step(self, t: float) -> None:
        """Commands in, the world to simulated time ``t``, packets and telemetry out."""
        self.mainboard.poll(t)
        self.backend.advance(t)
        self.os1.flush(t)
        self.mainboard.send_telemetry(t)
        st = self.backend.state(self.robot)
        self.distance_m += float(np.linalg.norm(st.pose.position[:2] - self._last_pose[:2]))
        self._last_pose = st.pose.position.copy()
        if st.fallen and not self._fallen:
            self.falls += 1
        self._fallen = bool(st.fallen)

    def run(self, duration_s: float | None = None, stop: threading.Event | None = None,
            tick_s: float = 0.005) -> None:
        """Step in ``tick_s`` ticks of wall time until ``duration_s`` or ``stop``."""
        stop = stop or threading.Event()
        wall0, sim0 = time.monotonic(), self.backend.clock.now()
        k = 0
        while not stop.is_set():
            k += 1
            t_wall = k * tick_s
            if duration_s is not None and t_wall > duration_s + 1e-9:
                break
            stop.wait(max(0.0, wall0 + t_wall - time.monotonic()))
            self.step(sim0 + t_wall)
        self.wall_s = time.monotonic() - wall0

    def summary(self) -> dict[str, Any]:
        mb = self.mainboard.counts
        t = self.backend.clock.now() - self.t0
        return {
            "robot": self.robot, "t": round(t, 3), "wall_s": round(self.wall_s, 3),
            "rtf": round(t / self.wall_s, 3) if self.wall_s > 0 else None,
            "distance_m": round(self.distance_m, 3), "falls": self.falls,
            "twists": mb.twists, "twists_ignored": mb.twists_ignored, "modes": dict(mb.modes),
            "refused": mb.refused, "estops": mb.estops, "params": mb.params, "timeouts": mb.timeouts,
            "telemetry": mb.telemetry, "bad_datagrams": mb.bad,
            "os1": dict(self.os1.counts), "hc05": dict(self.hc05.counts),
            "zed": dict(self.zed.counts) if self.zed is not None else None,
            "boson": dict(self.boson.counts) if self.boson is not None else None,
        }

    def close(self) -> None:
        for dev in (self.mainboard, self.os1, self.hc05, self.zed, self.boson):
            if dev is not None:
                dev.close()


# -------------------------------------------------------------------------------------------- Boson
def y16_frame(counts: np.ndarray) -> bytes:
    """One raw Y16 frame: the counts rounded and clipped to uint16, little-endian, row after row (the
    simulator's counts are float, through the default calibration: 0.01 K a count)."""
    return np.clip(np.rint(counts), 0, 0xFFFF).astype("<u2").tobytes()


class BosonEmulator:
    """A FLIR Boson: the control channel on a pseudo-terminal (FFC, FPA temperature) and the video as
    raw Y16 frames into a FIFO, one per simulated ThermalImage (:meth:`on_thermal`), which the driver
    reads with ``boson.device`` set to ``fifo`` and ``boson.serial`` to :attr:`path` (or ``link``).

    The newest ``queue_frames`` frames go out whenever the FIFO has a reader (:class:`FrameFifo`).
    ``preamble`` is sent before each reply (line noise, for tests of the driver's resynchronisation)."""

    def __init__(self, fifo: Path, link: Path | None = None, size: tuple[int, int] | None = None,
                 fpa_c: float = 17.4, queue_frames: int = 2, preamble: bytes = b"") -> None:
        self.fifo, self.link, self.size = fifo, link, size
        self.fpa_decic = int(round(fpa_c * 10))  # the camera's unit: int16 tenths of a degree C
        self.preamble, self.mute = preamble, False  # mute: the camera stops answering (tests)
        self.ffcs = 0
        self.requests: deque[Packet] = deque(maxlen=100)
        self.counts: Counter[str] = Counter()
        self._halt = threading.Event()
        self.video = FrameFifo(fifo, self.counts, keep=queue_frames, device="boson")
        self.pty = Pty(link)
        self.master, self.path = self.pty.master, self.pty.path
        self._control = threading.Thread(target=self._serve, name="boson-control", daemon=True)
        self._control.start()

    # ------------------------------------------------------------------ control
    def _serve(self) -> None:
        reader = FrameReader()
        while not self._halt.is_set():
            r, _, _ = select.select([self.master], [], [], 0.05)
            if not r:
                continue
            try:
                chunk = os.read(self.master, 1024)
            except OSError:
                return
            for raw in reader.feed(chunk):
                try:
                    p = decode_frame(raw)
                except ValueError:
                    self.counts["bad_frames"] += 1
                    continue
                self.requests.append(p)
                reply = None if self.mute else self.reply(p)
                if reply is not None:
                    os.write(self.master, self.preamble + reply)

    def reply(self, p: Packet) -> bytes:
        """The camera's answer to one command."""
        if p.function_id == FFC:
            self.ffcs += 1
            self.counts["ffc"] += 1
            return encode_frame(p.sequence, FFC, status=0, channel=p.channel)
        if p.function_id == FPA_TEMPERATURE:
            self.counts["fpa_temperature"] += 1
            data = struct.pack(">h", self.fpa_decic)
            return encode_frame(p.sequence, FPA_TEMPERATURE, data, status=0, channel=p.channel)
        self.counts["unknown"] += 1
        return encode_frame(p.sequence, p.function_id, status=NOT_EMULATED, channel=p.channel)

    # ------------------------------------------------------------------ video
    def on_thermal(self, msg: ThermalImage) -> None:
        h, w = msg.counts.shape
        if self.size is not None and (w, h) != tuple(self.size):
            raise ValueError(f"BosonEmulator: ThermalImage is {w}x{h}, the emulated Boson "
                             f"{self.size[0]}x{self.size[1]} (thermal.resolution vs boson.resolution)")
        self.video.put(y16_frame(msg.counts))

    def close(self) -> None:
        self._halt.set()
        self.video.close()
        self._control.join(timeout=2.0)
        self.pty.close()


NOT_EMULATED = 0x00000203  # the error result for a function this emulator does not implement

