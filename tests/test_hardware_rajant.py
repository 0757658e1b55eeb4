"""Rajant link quality: the radio tool's output (fixtures written from the documented format, with
noise and cut groups) into LinkQuality messages, from a subprocess and from a TCP stream."""

from __future__ import annotations

import socket
import sys
import threading
import time

import pytest

from minequad.backends.hardware import HardwareBackend, HardwareConfig, load_hardware_config
from minequad.backends.hardware.rajant import RajantConfig, RajantDriver, RajantParser, link_messages
from minequad.errors import UserError
from minequad.sensors.radio import RadioConfig, bandwidth_bps, link_quality

# Two seconds of the tool: a banner, a group with two peers, a record cut by a restart, a line of
# noise, a group with one peer (one record repeated: the last wins), then a group not yet closed.
FIXTURE = (
    "rajant link monitor v1.4 starting on wlan0\n"
    "Ts:1700000000123,Iface:wlan0,Peer:10.0.0.1,RSSI:-61;\n"
    "Ts:1700000000124,Iface:wlan0,Peer:10.0.0.12,RSSI:-83;\n"
    "END,1700000000125;\n"
    "Ts:1700000001120,Iface:wla\n"
    "!!@@ garbage ## 0xFF\n"
    "Ts:1700000001121,Iface:wlan0,Peer:10.0.0.1,RSSI:-70;\n"
    "Ts:1700000001122,Iface:wlan0,Peer:10.0.0.1,RSSI:-66;\n"
    "Ts:1700000001123,Iface:wlan0,Peer:10.0.0.99,RSSI:-50;\n"
    "Ts:1700000001124,Iface:wlan0,Peer:10.0.0.12,RSSI:-300;\n"
    "END,1700000001125;\n"
    "Ts:1700000002121,Iface:wlan0,Peer:10.0.0.1,RSSI:-60;\n"
)
PEERS = {"10.0.0.1": "basestation", "10.0.0.12": "robot2"}


def test_groups_records_and_noise():
    p = RajantParser()
    groups = p.feed(FIXTURE)
    assert [(g.end_ts, g.rssi) for g in groups] == [
        (1700000000125, {"10.0.0.1": -61, "10.0.0.12": -83}),
        (1700000001125, {"10.0.0.1": -66, "10.0.0.99": -50}),
    ]
    c = p.counters
    # banner, the cut record, the noise line, the impossible RSSI -300
    assert (c.groups, c.records, c.garbage) == (2, 6, 4)
    assert p.feed("END,1700000002125;")[0].rssi == {"10.0.0.1": -60}  # the open group closes later


def test_chunk_boundaries_do_not_matter():
    whole = RajantParser().feed(FIXTURE)
    p = RajantParser()
    bits = [g for i in range(0, len(FIXTURE), 7) for g in p.feed(FIXTURE[i:i + 7])]
    assert bits == whole
    one_line = RajantParser().feed(FIXTURE.replace("\n", ""))
    assert one_line[0].rssi == whole[0].rssi  # records need not be on lines of their own


def test_link_messages_for_every_configured_peer():
    radio = RadioConfig(bandwidth_cap_bps=1e9)  # uncapped here, to see weaker links get less
    groups = RajantParser().feed(FIXTURE)
    p = RajantParser()
    p.feed(FIXTURE)
    first = link_messages(5.0, groups[0], PEERS, radio, p.counters)
    assert [(m.peer, m.connected, m.rssi_dbm) for m in first] == [("basestation", True, -61.0),
                                                                 ("robot2", True, -83.0)]
    assert first[0].bandwidth_bps == bandwidth_bps(-61.0, radio) > first[1].bandwidth_bps > 0
    assert all(m.stamp == 5.0 for m in first)
    second = link_messages(6.0, groups[1], PEERS, radio, p.counters)
    assert [(m.peer, m.connected, m.bandwidth_bps) for m in second][1] == ("robot2", False, 0.0)  # not heard
    assert p.counters.unknown_peers == {"10.0.0.99"}
    weak = link_messages(7.0, RajantParser().feed("Ts:1,Iface:wlan0,Peer:10.0.0.1,RSSI:-95;END,2;")[0],
                         PEERS, radio)
    assert not weak[0].connected and weak[0].rssi_dbm == -95.0  # below the radio's sensitivity


def test_the_bandwidth_model_is_the_simulators():
    radio = RadioConfig(shadowing_std_db=0.0)
    q = link_quality(0.0, "basestation", 40.0, 1.0, radio, None)
    assert q.connected and q.bandwidth_bps == bandwidth_bps(q.rssi_dbm, radio)


def _tool(text: str, then_sleep: float) -> list[str]:
    """A radio tool: prints ``text`` a line at a time, then stays up (or exits)."""
    prog = ("import sys, time\n"
            f"for line in {text!r}.splitlines(True):\n"
            "    sys.stdout.write(line); sys.stdout.flush(); time.sleep(0.01)\n"
            f"time.sleep({then_sleep})\n")
    return [sys.executable, "-c", prog]


def hw(rajant: RajantConfig) -> HardwareConfig:
    cfg = HardwareConfig()
    for dev in ("ouster", "hc05", "zed", "mainboard"):
        getattr(cfg, dev).enabled = False
    cfg.rajant = rajant
    return cfg


def test_backend_delivers_link_quality_from_a_subprocess():
    be = HardwareBackend(hw(RajantConfig(enabled=True, command=_tool(FIXTURE, 30), peers=PEERS)))
    got = []
    try:
        assert be.available_streams() == ["link"]
        be.subscribe("robot1", "link", got.append)
        deadline = time.monotonic() + 10
        while len(got) < 4 and time.monotonic() < deadline:
            be.advance(be.clock.now() + 0.1)
    finally:
        be.close()
    assert [(m.peer, m.connected) for m in got[:4]] == [("basestation", True), ("robot2", True),
                                                        ("basestation", True), ("robot2", False)]
    assert be.drivers == {}


def test_a_tool_that_exits_stops_the_backend():
    be = HardwareBackend(hw(RajantConfig(enabled=True, command=_tool(FIXTURE, 0), peers=PEERS)))
    try:
        with pytest.raises(UserError, match=r"rajant .*: stopped: the radio tool exited \(status 0\)"):
            for _ in range(100):
                be.advance(be.clock.now() + 0.1)
    finally:
        be.close()
    with pytest.raises(UserError, match="rajant: cannot run /nonexistent/rajant-tool"):
        HardwareBackend(hw(RajantConfig(enabled=True, command=["/nonexistent/rajant-tool"], peers=PEERS)))


def test_driver_reads_a_tcp_stream():
    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]
    done = threading.Event()

    def serve():
        conn, _ = srv.accept()
        with conn:
            for i in range(0, len(FIXTURE), 11):  # the stream cut anywhere
                conn.sendall(FIXTURE[i:i + 11].encode())
            done.wait(5)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    got = []
    d = RajantDriver(RajantConfig(enabled=True, tcp=f"127.0.0.1:{port}", peers=PEERS), time.monotonic,
                     lambda s, m: got.append((s, m)))
    try:
        d.start()
        d.wait_ready(5.0)
        deadline = time.monotonic() + 5
        while len(got) < 4 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        done.set()
        d.close()
        srv.close()
    assert [s for s, _ in got] == ["link"] * 4
    assert [m.rssi_dbm for _, m in got] == [-61.0, -83.0, -66.0, -200.0]
    with pytest.raises(UserError, match=r"rajant: cannot connect to 127.0.0.1:1"):
        RajantDriver(RajantConfig(enabled=True, tcp="127.0.0.1:1", peers=PEERS), time.monotonic, print)


def test_config_and_the_heartbeat_default(tmp_path):
    assert not HardwareConfig().rajant.enabled
    p = tmp_path / "robot.yaml"
    p.write_text("rajant:\n  enabled: true\n  peers: {10.0.0.1: basestation}\n")
    with pytest.raises(UserError, match="rajant: .*set exactly one of command .* or tcp"):
        load_hardware_config(p)
    p.write_text("rajant:\n  enabled: true\n  tcp: radio\n  peers: {10.0.0.1: basestation}\n")
    with pytest.raises(UserError, match="rajant: .*tcp: 'radio' is not host:port"):
        load_hardware_config(p)
    p.write_text("rajant:\n  enabled: true\n  tcp: 127.0.0.1:2301\n")
    with pytest.raises(UserError, match="rajant: .*peers: name at least one peer IP"):
        load_hardware_config(p)
    be = HardwareBackend(hw(RajantConfig()))
    try:
        with pytest.raises(UserError, match=r"'link' comes from the rajant, which is switched off .*"
                                            r"HeartbeatMonitor \(minequad.db.link\) measures each link"):
            be.subscribe("robot1", "link", print)
    finally:
        be.close()
