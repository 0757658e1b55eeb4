"""HC-05 AT dialogue over a real pseudo-terminal, the device side playing the documented replies."""

from __future__ import annotations

import os
import select
import threading
import time

import pytest

from minequad.backends.hardware import hc05
from minequad.errors import UserError


class Hc05Device(threading.Thread):
    """The module's side of the serial line (pty master): AT command set, firmware 2.0 replies."""

    def __init__(self, devices=(), garbage=False, spp_initialised=True, mute=False, repeat=2):
        super().__init__(daemon=True)
        self.master, self.slave = os.openpty()
        self.path = os.ttyname(self.slave)
        self.devices = list(devices)  # (inq line body, e.g. "1234:56:ABCDEF,5A020C,FFC0")
        self.garbage, self.spp_initialised, self.mute, self.repeat = garbage, spp_initialised, mute, repeat
        self.role = 0
        self.inqm = None
        self.log: list[str] = []
        self._halt = threading.Event()

    def send(self, text: str) -> None:
        os.write(self.master, text.encode())

    def run(self) -> None:
        buf = b""
        while not self._halt.is_set():
            r, _, _ = select.select([self.master], [], [], 0.02)
            if not r:
                continue
            try:
                buf += os.read(self.master, 1024)
            except OSError:
                return
            while b"\r\n" in buf:
                line, buf = buf.split(b"\r\n", 1)
                self.handle(line.decode())

    def handle(self, cmd: str) -> None:
        self.log.append(cmd)
        if self.mute:
            return
        if self.garbage:
            self.send("\xff\xfe@@\r\n+ERR garbage\r\nOKAY?\r\n")
        if cmd == "AT":
            self.send("OK\r\n")
        elif cmd == "AT+ROLE=1":
            self.role = 1
            self.send("OK\r\n")
        elif cmd == "AT+INIT":
            self.send("ERROR:(17)\r\n" if self.spp_initialised else "OK\r\n")
            self.spp_initialised = True
        elif cmd in ("AT+IAC=9E8B33", "AT+CLASS=0"):
            self.send("OK\r\n")
        elif cmd.startswith("AT+INQM="):
            self.inqm = tuple(int(x) for x in cmd.split("=")[1].split(","))
            self.send("OK\r\n")
        elif cmd == "AT+VERSION?":
            self.send("+VERSION:2.0-20100601\r\nOK\r\n")
        elif cmd == "AT+INQ":
            if self.role != 1 or self.inqm is None:
                self.send("ERROR:(16)\r\n")
                return
            for k in range(self.repeat):  # RSSI mode reports a device each time it answers
                for i, d in enumerate(self.devices):
                    if self.garbage and i == 1:
                        self.send("+INQ:12")  # a line cut by noise, then a proper line
                        self.send("\r\n")
                    mac, cls, rssi = d.split(",")
                    weaker = (int(rssi, 16) - 3 * k) & 0xFFFF  # weaker the second time
                    rssi_k = rssi if rssi == "7FFF" else f"{weaker:04X}"
                    self.send(f"+INQ:{mac},{cls},{rssi_k}\r\n")
            self.send("OK\r\n")
        else:
            self.send("ERROR:(0)\r\n")

    def close(self) -> None:
        self._halt.set()
        self.join(timeout=2)
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
def device(request):
    dev = Hc05Device(**getattr(request, "param", {}))
    dev.start()
    yield dev
    dev.close()


PHONES = ["1234:56:ABCDEF,5A020C,FFC0", "A0:B:C,7A020C,FFB5", "2:72:D2224,3E0104,7FFF"]


def test_parse_inq_lines():
    assert hc05.parse_inq("+INQ:1234:56:ABCDEF,5A020C,FFC0") == ("12:34:56:AB:CD:EF", 0x5A020C, -64.0)
    assert hc05.parse_inq("+INQ:A0:B:C,7A020C,FFB5") == ("00:A0:0B:00:00:0C", 0x7A020C, -75.0)
    assert hc05.parse_inq("+INQ:2:72:D2224,3E0104,7FFF") == ("00:02:72:0D:22:24", 0x3E0104, None)
    assert hc05.parse_inq("+INQ:2:72:D2224,3E0104,0100")[2] is None  # +256 dBm: not a power
    assert hc05.parse_inq("OK") is None and hc05.parse_inq("+INQ:zz:1:2,3,4") is None


def test_strongest_reading_per_device():
    devs = hc05.strongest([("AA", -70.0), ("BB", -60.0), ("AA", -65.0)])
    assert [(d.mac, d.rssi_dbm) for d in devs] == [("BB", -60.0), ("AA", -65.0)]


@pytest.mark.parametrize("device", [{"devices": PHONES, "garbage": True}], indirect=True)
def test_dialogue_and_inquiry_with_garbage(device):
    got = []
    drv = hc05.Hc05Driver(device.path, time.monotonic, lambda s, m: got.append((s, m)), max_devices=5,
                          inquiry_units=3, timeout_s=1.0)
    drv.start()
    try:
        drv.wait_ready(3.0)
        deadline = time.monotonic() + 5.0
        while not got and time.monotonic() < deadline:
            time.sleep(0.005)
    finally:
        drv.close()
    assert device.log[:6] == ["AT", "AT+ROLE=1", "AT+INIT", "AT+IAC=9E8B33", "AT+CLASS=0", "AT+INQM=1,5,3"]
    assert drv.version == "2.0-20100601"
    stream, scan = got[0]
    assert stream == "bluetooth" and scan.frame == "bluetooth"
    # strongest reading per phone; the phone without RSSI (7FFF) is not reported
    assert [(d.mac, d.rssi_dbm) for d in scan.devices] == [("12:34:56:AB:CD:EF", -64.0),
                                                           ("00:A0:0B:00:00:0C", -75.0)]
    assert drv.counters.garbage_lines > 0 and drv.counters.no_rssi >= 1


@pytest.mark.parametrize("device", [{"spp_initialised": False}], indirect=True)
def test_init_ok_on_fresh_module(device):
    import serial

    port = serial.Serial(device.path, 38400, timeout=0.05)
    try:
        h = hc05.Hc05(port)
        h.configure(9, 2, timeout_s=1.0)
        scan = h.inquire(2, lambda: 12.5)
        assert scan.devices == () and scan.stamp == 12.5
        with pytest.raises(hc05.Hc05Error, match=r"AT\+BOGUS: ERROR:\(0\)"):
            h.command("AT+BOGUS")
    finally:
        port.close()


@pytest.mark.parametrize("device", [{"mute": True}], indirect=True)
def test_silent_module_is_a_clear_error(device):
    drv = hc05.Hc05Driver(device.path, time.monotonic, lambda s, m: None, timeout_s=0.3)
    drv.start()
    try:
        with pytest.raises(UserError, match=rf"hc05 on {device.path}: no reply to AT within 0.1 s; "
                                            r"is the module in command mode"):
            drv.wait_ready(2.0)
    finally:
        drv.close()


def test_missing_serial_port():
    with pytest.raises(UserError, match="hc05: cannot open serial port /dev/nonexistent-hc05"):
        hc05.Hc05Driver("/dev/nonexistent-hc05", time.monotonic, lambda s, m: None)
