"""Rajant radio link quality from the radio tool's text output, as ``LinkQuality`` messages.

Rajant's BCAPI library is not public; what is (KumarRobotics/MOCHA's ``interface_rajant``) is a tool
printing, once a second, one record per peer heard and a closing record::

    Ts:<ms>,Iface:wlan0,Peer:<ip>,RSSI:<int>;
    ...
    END,<ts>;

A group (the records up to ``END``) is a snapshot of the peers heard: every configured peer gets a
``LinkQuality`` per group, connected with its RSSI if heard (and above the radio's sensitivity),
disconnected if not. Bandwidth is the radio model's estimate from the RSSI
(:func:`minequad.sensors.radio.bandwidth_bps`), what the database's link monitor gates syncs on.
Records that do not parse (noise, a tool's banner, a record cut by a restart) are skipped and counted.
The text comes from a subprocess's stdout (``command``) or a TCP stream (``tcp``: host:port).
Without a Rajant configured, the database's HeartbeatMonitor measures each link (the default).
"""

from __future__ import annotations

import logging
import re
import socket
import subprocess
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pydantic

from minequad.backends.hardware.device import DeviceThread
from minequad.config import BaseConfig
from minequad.errors import UserError
from minequad.messages import LinkQuality
from minequad.sensors.radio import RadioConfig, bandwidth_bps

log = logging.getLogger(__name__)

# Anchored at the end of what precedes a ';': noise glued before a record does not lose it.
_RECORD = re.compile(r"Ts:(\d+),Iface:([^,;\s]+),Peer:([0-9A-Fa-f.:]+),RSSI:(-?\d+)$")
_END = re.compile(r"END,(\d+)$")


class RajantConfig(BaseConfig):
    enabled: bool = False  # off: the database's heartbeats measure each link
    command: list[str] | None = None  # the radio tool's argv, its stdout parsed
    tcp: str | None = None  # host:port of a TCP stream of the same text
    peers: dict[str, str] = {}  # peer IP -> node name (basestation, robot2, ...): the LinkQuality peer
    radio: RadioConfig = RadioConfig()  # sensitivity and the RSSI -> bandwidth model
    timeout_s: float = pydantic.Field(5.0, gt=0)  # first group at start-up

    @pydantic.model_validator(mode="after")
    def _one_source(self) -> RajantConfig:
        if self.enabled and (self.command is None) == (self.tcp is None):
            raise ValueError("set exactly one of command (the radio tool's argv) or tcp (host:port)")
        if self.tcp is not None:
            host, sep, port = self.tcp.rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ValueError(f"tcp: {self.tcp!r} is not host:port")
        if self.enabled and not self.peers:
            raise ValueError("peers: name at least one peer IP (e.g. {10.0.0.1: basestation})")
        return self


@dataclass(frozen=True)
class Group:
    end_ts: int  # the tool's END timestamp (the radio's clock, ms)
    rssi: dict[str, int]  # peer IP -> dBm (the last record of a peer in the group wins)


@dataclass
class RajantCounters:
    groups: int = 0
    records: int = 0
    garbage: int = 0
    unknown_peers: set[str] = field(default_factory=set)


class RajantParser:
    """Incremental: feed text as it arrives, get the groups it completes."""

    def __init__(self) -> None:
        self._buf = ""
        self._rssi: dict[str, int] = {}
        self.counters = RajantCounters()

    def feed(self, text: str) -> list[Group]:
        self._buf += text
        *done, self._buf = self._buf.split(";")
        if len(self._buf) > 4096:  # no ';' in a long while: noise, not a record
            self.counters.garbage += 1
            self._buf = ""
        groups = []
        for raw in done:
            *noise, rec = raw.split("\n")  # a record ends with ';' on its own line: before it, noise
            self.counters.garbage += sum(1 for line in noise if line.strip())
            rec = rec.strip()
            if not rec:
                continue
            m = _RECORD.search(rec)
            e = _END.search(rec) if m is None else None
            if (m or e) is None or (m is not None and not -128 <= int(m.group(4)) <= 20):
                self.counters.garbage += 1
                continue
            if (m or e).start() > 0:  # noise before the record
                self.counters.garbage += 1
            if m is not None:
                self._rssi[m.group(3)] = int(m.group(4))
                self.counters.records += 1
            else:
                groups.append(Group(int(e.group(1)), self._rssi))
                self._rssi = {}
                self.counters.groups += 1
        return groups


def link_messages(stamp: float, group: Group, peers: dict[str, str], radio: RadioConfig,
                  counters: RajantCounters | None = None) -> list[LinkQuality]:
    """One ``LinkQuality`` per configured peer, heard or not; unconfigured IPs are counted."""
    if counters is not None:
        counters.unknown_peers.update(ip for ip in group.rssi if ip not in peers)
    out = []
    for ip, name in peers.items():
        rssi = group.rssi.get(ip)
        connected = rssi is not None and rssi >= radio.sensitivity_dbm
        out.append(LinkQuality(stamp=float(stamp), peer=name, connected=connected,
                               rssi_dbm=float(rssi) if rssi is not None else -200.0,
                               bandwidth_bps=bandwidth_bps(float(rssi), radio) if connected else 0.0))
    return out


def _lines(proc: subprocess.Popen[str]) -> Iterator[str]:
    assert proc.stdout is not None
    yield from proc.stdout
    raise RuntimeError(f"the radio tool exited (status {proc.wait()})")


def _received(sock: socket.socket, address: str, stop: threading.Event) -> Iterator[str]:
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            data = sock.recv(4096)
        except TimeoutError:
            continue
        if not data:
            raise RuntimeError(f"{address} closed the stream")
        yield data.decode("ascii", "replace")


class RajantDriver(DeviceThread):
    """Thread reading the tool's output; each group becomes ``("link", LinkQuality)`` per peer."""

    name = "rajant"
    first = "complete group (END,<ts>;)"

    def __init__(self, cfg: RajantConfig, now: Callable[[], float], emit: Callable[[str, Any], None]) -> None:
        super().__init__()
        self.cfg, self.now, self.emit = cfg, now, emit
        self.address = cfg.tcp or (cfg.command or ["?"])[0]
        self.parser = RajantParser()
        self.proc: subprocess.Popen[str] | None = None
        self.sock: socket.socket | None = None
        if cfg.tcp is not None:
            host, _, port = cfg.tcp.rpartition(":")
            try:
                self.sock = socket.create_connection((host, int(port)), timeout=cfg.timeout_s)
            except OSError as e:
                raise UserError(f"rajant: cannot connect to {cfg.tcp}: {e.strerror or e}") from None
        else:
            argv = list(cfg.command or [])
            try:
                self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                             text=True, bufsize=1)
            except OSError as e:
                raise UserError(f"rajant: cannot run {argv[0]}: {e.strerror}") from None

    @property
    def counters(self) -> RajantCounters:
        return self.parser.counters

    def _chunks(self) -> Iterator[str]:
        if self.sock is not None:
            return _received(self.sock, self.address, self._stop)
        assert self.proc is not None
        return _lines(self.proc)

    def _loop(self) -> None:
        for chunk in self._chunks():
            for g in self.parser.feed(chunk):
                for msg in link_messages(self.now(), g, self.cfg.peers, self.cfg.radio, self.counters):
                    self.emit("link", msg)
                self._ready.set()

    def close(self) -> None:
        self._stop.set()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()  # also ends the thread's blocking read of its stdout
            try:
                self.proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._thread.is_alive():
            self._thread.join(timeout=3.0)
        if self.sock is not None:
            self.sock.close()
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()
