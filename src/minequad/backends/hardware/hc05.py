"""HC-05 Bluetooth module in command (AT) mode: RSSI inquiries of nearby phones (paper Sec. VII).

The module sits on an FT232RL USB-serial adapter; with its KEY pin high at power-up it runs the AT
command set at 38400 baud, 8N1, commands and replies ending in CR LF. The dialogue (HC-05 AT command
set, firmware 2.0)::

    AT                  -> OK
    AT+ROLE=1           -> OK          master: only a master can inquire
    AT+INIT             -> OK | ERROR:(17)   SPP library up (17: it already was)
    AT+IAC=9E8B33       -> OK          general inquiry access code
    AT+CLASS=0          -> OK          any device class
    AT+INQM=1,N,T       -> OK          RSSI mode, at most N devices, T x 1.28 s
    AT+INQ              -> +INQ:NAP:UAP:LAP,CLASS,RSSI ... OK

e.g. ``+INQ:1234:56:ABCDEF,5A020C,FFC0``: address parts in hex without leading zeros, class in hex,
RSSI as a 16-bit two's complement (FFC0 = -64 dBm; 7FFF = none, in standard mode). A device may be
heard several times in one inquiry: the strongest reading is kept. Lines that are none of these
(noise on the wire, a reset banner) are ignored and counted.
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from minequad.errors import UserError
from minequad.messages import BluetoothDevice, BluetoothScan

log = logging.getLogger(__name__)

INQ_UNIT_S = 1.28
GIAC = "9E8B33"
_INQ = re.compile(r"\+INQ:([0-9A-Fa-f]{1,4}):([0-9A-Fa-f]{1,2}):([0-9A-Fa-f]{1,6}),"
                  r"\s*([0-9A-Fa-f]{1,6}),\s*([0-9A-Fa-f]{1,4})")
_ERR = re.compile(r"ERROR:?\s*\(([0-9A-Fa-f]+)\)")


def format_mac(nap: int, uap: int, lap: int) -> str:
    b = f"{nap:04X}{uap:02X}{lap:06X}"
    return ":".join(b[i:i + 2] for i in range(0, 12, 2))


def parse_inq(line: str) -> tuple[str, int, float | None] | None:
    """``(mac, device class, rssi dBm or None)`` of an ``+INQ:`` reply line, or None if it is not one."""
    m = _INQ.search(line)
    if m is None:
        return None
    nap, uap, lap, cls, raw = (int(g, 16) for g in m.groups())
    rssi: float | None = float(raw - 0x10000 if raw & 0x8000 else raw)
    if raw == 0x7FFF or not -128 <= rssi <= 20:  # 7FFF: no RSSI; others cannot be a received power
        rssi = None
    return format_mac(nap, uap, lap), cls, rssi


def strongest(readings: list[tuple[str, float]]) -> tuple[BluetoothDevice, ...]:
    """One device per MAC with its strongest RSSI, strongest first."""
    best: dict[str, float] = {}
    for mac, rssi in readings:
        if rssi > best.get(mac, -1e9):
            best[mac] = rssi
    return tuple(BluetoothDevice(mac=m, rssi_dbm=r) for m, r in sorted(best.items(), key=lambda kv: -kv[1]))


class Hc05Error(Exception):
    """The module answered with ERROR/FAIL, or not at all."""


@dataclass
class Hc05Counters:
    inquiries: int = 0
    replies: int = 0
    garbage_lines: int = 0
    no_rssi: int = 0


class Hc05:
    """The AT dialogue over an open pyserial port (or anything with ``read``/``write``/``in_waiting``)."""

    def __init__(self, port: Any, name: str = "hc05", abort: threading.Event | None = None) -> None:
        self.port, self.name = port, name
        self.abort = abort or threading.Event()  # set by another thread: stop waiting for a reply
        self._buf = b""
        self.counters = Hc05Counters()

    def _readline(self, deadline: float) -> str | None:
        while b"\n" not in self._buf:
            if time.monotonic() >= deadline or self.abort.is_set():
                return None
            chunk = self.port.read(max(1, getattr(self.port, "in_waiting", 0) or 0))
            if chunk:
                self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode("ascii", "replace").strip("\r\x00 \t")

    def command(self, cmd: str, timeout_s: float = 1.0, reply: str = "",
                ok_errors: tuple[int, ...] = ()) -> list[str]:
        """Send ``cmd``; return the lines starting with ``reply`` (e.g. ``+INQ:``) before ``OK``.

        ``ERROR:(n)`` with n in ``ok_errors`` counts as OK; any other line is noise.
        """
        self._buf = b""
        self.port.reset_input_buffer()
        self.port.write((cmd + "\r\n").encode("ascii"))
        deadline = time.monotonic() + timeout_s
        lines: list[str] = []
        while True:
            line = self._readline(deadline)
            if line is None:
                if self.abort.is_set():
                    raise Hc05Error(f"{cmd}: aborted")
                raise Hc05Error(f"no reply to {cmd} within {timeout_s:g} s")
            if not line:
                continue
            if line == "OK":
                return lines
            if line == "FAIL":
                raise Hc05Error(f"{cmd}: FAIL")
            err = _ERR.fullmatch(line)
            if err:
                code = int(err.group(1), 16)
                if code in ok_errors:
                    return lines
                raise Hc05Error(f"{cmd}: ERROR:({err.group(1)})")
            if reply and line.startswith(reply):
                lines.append(line)
            else:
                self.counters.garbage_lines += 1

    def hello(self, timeout_s: float, tries: int = 3) -> None:
        """``AT`` until ``OK``: the first try also flushes whatever half-line the adapter held."""
        last: Exception | None = None
        for _ in range(tries):
            try:
                self.command("AT", timeout_s / tries)
                return
            except Hc05Error as e:
                last = e
        raise Hc05Error(str(last))

    def configure(self, max_devices: int, inquiry_units: int, timeout_s: float = 1.0) -> None:
        self.hello(timeout_s)
        self.command("AT+ROLE=1", timeout_s)
        self.command("AT+INIT", timeout_s, ok_errors=(0x17,))
        self.command(f"AT+IAC={GIAC}", timeout_s)
        self.command("AT+CLASS=0", timeout_s)
        self.command(f"AT+INQM=1,{max_devices},{inquiry_units}", timeout_s)

    def inquire(self, inquiry_units: int, now: Callable[[], float],
                frame: str = "bluetooth") -> BluetoothScan:
        """One ``AT+INQ``; the scan is stamped when the inquiry ends."""
        lines = self.command("AT+INQ", inquiry_units * INQ_UNIT_S + 3.0, reply="+INQ:")
        readings = []
        for line in lines:
            p = parse_inq(line)
            if p is None:  # an +INQ: line cut short by noise
                self.counters.garbage_lines += 1
                continue
            mac, _, rssi = p
            self.counters.replies += 1
            if rssi is None:
                self.counters.no_rssi += 1
                continue
            readings.append((mac, rssi))
        self.counters.inquiries += 1
        return BluetoothScan(stamp=float(now()), frame=frame, devices=strongest(readings))


def open_serial(device: str, baudrate: int) -> Any:
    import serial

    try:
        return serial.Serial(device, baudrate=baudrate, timeout=0.05, write_timeout=1.0)
    except (serial.SerialException, OSError) as e:
        why = os.strerror(e.errno) if isinstance(e.errno, int) else str(e)
        raise UserError(f"hc05: cannot open serial port {device}: {why}") from None


class Hc05Driver:
    """Thread: configure the module, then inquire back to back; emits ``("bluetooth", BluetoothScan)``."""

    name = "hc05"

    def __init__(self, device: str, now: Callable[[], float], emit: Callable[[str, Any], None],
                 baudrate: int = 38400, max_devices: int = 9, inquiry_units: int = 2,
                 timeout_s: float = 2.0) -> None:
        self.address = device
        self.now, self.emit = now, emit
        self.max_devices, self.inquiry_units, self.timeout_s = max_devices, inquiry_units, timeout_s
        self.port = open_serial(device, baudrate)
        self._stop = threading.Event()
        self.hc = Hc05(self.port, device, abort=self._stop)
        self.version = ""
        self._ready = threading.Event()
        self.error: BaseException | None = None
        self._setup_error: str | None = None
        self._thread = threading.Thread(target=self._run, name="hc05", daemon=True)

    @property
    def counters(self) -> Hc05Counters:
        return self.hc.counters

    def start(self) -> None:
        self._thread.start()

    def wait_ready(self, timeout_s: float) -> None:
        if not self._ready.wait(timeout_s) or self._setup_error:
            why = self._setup_error or f"no answer within {timeout_s:g} s"
            raise UserError(f"hc05 on {self.address}: {why}; is the module in command mode (KEY pin high at "
                            f"power-up, 38400 baud)?")

    def _run(self) -> None:
        try:
            try:
                self.hc.configure(self.max_devices, self.inquiry_units, self.timeout_s)
                try:
                    v = self.hc.command("AT+VERSION?", self.timeout_s, reply="+VERSION:")
                    self.version = v[0].removeprefix("+VERSION:") if v else ""
                except Hc05Error:
                    self.version = ""
            except Hc05Error as e:
                self._setup_error = str(e)
                return
            finally:
                self._ready.set()
            while not self._stop.is_set():
                scan = self.hc.inquire(self.inquiry_units, self.now)
                if not self._stop.is_set():
                    self.emit("bluetooth", scan)
        except BaseException as e:  # noqa: BLE001 - reported by the backend's advance()
            if not self._stop.is_set():
                self.error = e

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self.port.close()
