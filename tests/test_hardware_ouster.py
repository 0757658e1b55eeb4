"""Ouster OS-1 legacy protocol: byte layout, sweep assembly, loss, wrap, metadata, UDP on loopback."""

from __future__ import annotations

import http.server
import json
import socket
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from minequad.backends.hardware import ouster
from minequad.backends.hardware.replay import imu_packet, metadata_doc, scan_to_packets
from minequad.errors import UserError
from minequad.messages import LidarScan
from minequad.sensors.lidar import LidarConfig, beam_angles

# OS-1 64 gen-1 style beam intrinsics: four azimuth offsets repeating, ~0.53 deg altitude steps.
ALT = np.linspace(16.611, -16.611, 64)
AZ = np.tile([3.164, 1.055, -1.055, -3.164], 16)


def os1_meta(columns: int = 1024, rate: int = 10, origin_mm: float = 12.163, az=AZ) -> ouster.OusterMetadata:
    return ouster.parse_metadata(metadata_doc(np.deg2rad(ALT), columns, rate, az, origin_mm), "test")


def random_scan(meta: ouster.OusterMetadata, rng: np.random.Generator, t0: float = 100.0) -> LidarScan:
    g = meta.geometry
    h, w = meta.beams, meta.columns
    r = rng.uniform(0.8, 110.0, (h, w))
    r[rng.random((h, w)) < 0.1] = 0.0
    # ranges as the wire carries them (whole mm from the beam origin), so the round trip is exact
    beam = np.rint(rng.uniform(0.8, 110.0, (h, w)) * 1000) / 1000
    r = np.where(r > 0, beam, 0.0)
    ranges = ouster.origin_range(r, g.beam_origin_m, g.cos_origin[np.argsort(g.rows)][:, None])
    ranges[g.seam] = 0  # a real sweep has no pixel there (see test_seam_pixels_are_dropped)
    inten = rng.integers(0, 256, (h, w)).astype(np.float32)
    inten[g.seam] = 0
    stamps = t0 + np.arange(w) * g.column_period_s
    return LidarScan(float(stamps[-1]), "lidar", ranges.astype(np.float32), inten, stamps,
                     g.elevations.copy(), g.azimuths.copy())


def ns(stamps: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(stamps) * 1e9).astype(np.int64)


def test_geometry_matches_the_simulated_lidar():
    el, az = beam_angles(LidarConfig())
    meta = ouster.parse_metadata(metadata_doc(el, 1024, 10, np.zeros(64), 12.163), "test")
    g = meta.geometry
    np.testing.assert_allclose(g.azimuths, az, atol=1e-12)
    np.testing.assert_allclose(g.elevations, el, atol=1e-9)
    assert np.all(g.shift == 0) and np.all(g.rows == np.arange(64))


def test_packet_layout_byte_for_byte():
    """Pack one packet field by field at the documented offsets; decode and assemble it."""
    meta = os1_meta(columns=512, az=np.zeros(64), origin_mm=0.0)
    blocks = []
    for i in range(16):
        mid = 496 + i  # the last packet of the sweep
        b = bytearray(ouster.column_bytes(64))
        struct.pack_into("<QHHI", b, 0, 1_000_000_000 + mid * 195_312, mid, 7, mid * 90112 // 512)
        for ch in range(64):
            # range word: 20 bits of mm, upper bits carry flags that must be masked off
            struct.pack_into("<IHHH", b, 16 + 12 * ch, (0xA << 20) | (1000 * ch + mid), ch, 2 * ch, 3 * ch)
        struct.pack_into("<I", b, 16 + 12 * 64, 0xFFFFFFFF if i != 3 else 0)
        blocks.append(bytes(b))
    pkt = b"".join(blocks)
    assert len(pkt) == 12608 * 512 // 512 == ouster.packet_bytes(64)
    cols = ouster.decode_lidar_packet(pkt, 64)
    assert cols["measurement_id"][5] == 501 and cols["frame_id"][0] == 7
    assert cols["encoder"][0] == 496 * 90112 // 512
    assert cols["pixels"]["reflectivity"][2, 10] == 10 and cols["pixels"]["ambient"][2, 10] == 30
    asm = ouster.SweepAssembler(meta, lambda t: np.asarray(t) * 1e-9, min_valid_fraction=0.0)
    scans = asm.feed(cols)  # holds measurement id W-1: the sweep is finished at once
    assert len(scans) == 1
    s = scans[0]
    assert s.ranges.shape == (64, 512)
    assert s.ranges[10, 500] == pytest.approx((1000 * 10 + 500) * 1e-3)
    assert s.intensity[10, 500] == 10
    assert np.all(s.ranges[:, 499] == 0)  # block 3 had a bad status: no return, not shifted
    assert np.all(s.ranges[:, :496] == 0)
    assert s.column_stamps[511] == pytest.approx(1.0 + 511 * 195_312e-9)
    assert s.stamp == s.column_stamps[-1]
    assert asm.stats.bad_status == 1


def test_wrong_size_datagram_is_rejected():
    with pytest.raises(ouster.PacketError, match="12608"):
        ouster.decode_lidar_packet(b"\0" * 100, 64)
    with pytest.raises(ouster.PacketError):
        ouster.decode_imu_packet(b"\0" * 47)


def test_destagger_places_each_beam_at_its_azimuth():
    meta = os1_meta()
    g = meta.geometry
    w = meta.columns
    # beam 0 (azimuth offset +3.164 deg) measured at measurement id m points at 2pi(1-m/W) - 3.164 deg in the
    # lidar frame, i.e. pi - 2 pi m / W - 3.164 deg in the sensor frame; its pixel must sit in the column
    # with the nearest azimuth.
    m = 100
    true_az = np.pi - 2 * np.pi * m / w - np.deg2rad(AZ[0])
    col = (m + g.shift[0]) % w
    assert abs(g.azimuths[col] - true_az) <= np.pi / w + 1e-12


def test_seam_pixels_are_dropped():
    """A beam pointing ahead of its column by +shift: its last pixels would land on the sweep's first
    columns, measured a whole sweep after those columns' stamps; they are dropped, not wrapped."""
    meta = os1_meta()
    g = meta.geometry
    w = meta.columns
    ch = 0  # azimuth offset +3.164 deg: shift +9 at 1024 columns
    assert g.shift[ch] == 9 and g.shift[3] == -9
    assert np.all(g.seam[g.rows[ch], :9]) and not g.seam[g.rows[ch], 9:].any()
    assert np.all(g.seam[g.rows[3], w - 9:]) and not g.seam[g.rows[3], :w - 9].any()
    assert g.seam.sum() == 16 * (9 + 3 + 3 + 9)
    blocks = np.zeros((w, 64), np.float32)
    blocks[w - 2, ch] = 5.0  # lands past the last column: dropped
    blocks[100, ch] = 7.0
    img = g.image(blocks)
    assert img[g.rows[ch], 109] == 7.0 and np.count_nonzero(img) == 1


def test_roundtrip_is_exact():
    meta = os1_meta()
    rng = np.random.default_rng(0)
    a = random_scan(meta, rng)
    asm = ouster.SweepAssembler(meta, lambda t: np.asarray(t) * 1e-9)
    out = []
    for pkt in scan_to_packets(a, meta, 3, ns(a.column_stamps)):
        out += asm.feed(ouster.decode_lidar_packet(pkt, 64))
    assert len(out) == 1
    b = out[0]
    np.testing.assert_allclose(b.ranges, a.ranges, atol=2e-5)
    np.testing.assert_array_equal(b.ranges > 0, a.ranges > 0)
    np.testing.assert_array_equal(b.intensity, a.intensity)
    np.testing.assert_allclose(b.column_stamps, a.column_stamps, atol=2e-9)
    np.testing.assert_array_equal(b.azimuths, a.azimuths)


def test_packet_loss_leaves_columns_empty_in_place():
    meta = os1_meta()
    rng = np.random.default_rng(1)
    a = random_scan(meta, rng)
    pkts = scan_to_packets(a, meta, 9, ns(a.column_stamps))
    asm = ouster.SweepAssembler(meta, lambda t: np.asarray(t) * 1e-9)
    out = []
    for i, pkt in enumerate(pkts):
        if i not in (5, 6):
            out += asm.feed(ouster.decode_lidar_packet(pkt, 64))
    (b,) = out
    g = meta.geometry
    lost = np.zeros(meta.columns, bool)
    lost[80:112] = True
    # pixel (row, c) came from measurement id c - shift: empty exactly where that id was lost
    for ch in range(64):
        row = g.rows[ch]
        src = (np.arange(meta.columns) - g.shift[ch]) % meta.columns
        assert np.all(b.ranges[row, lost[src]] == 0)
        np.testing.assert_allclose(b.ranges[row, ~lost[src]], a.ranges[row, ~lost[src]], atol=2e-5)
    # stamps of the lost columns continue the nominal column period
    np.testing.assert_allclose(b.column_stamps, a.column_stamps, atol=1e-8)
    assert asm.stats.partial_sweeps == 1


def test_frame_id_wrap_and_stale_packets():
    meta = os1_meta(columns=512)
    rng = np.random.default_rng(2)
    asm = ouster.SweepAssembler(meta, lambda t: np.asarray(t) * 1e-9)
    s1 = random_scan(meta, rng, t0=10.0)
    s2 = random_scan(meta, rng, t0=10.1)
    p1 = scan_to_packets(s1, meta, 65535, ns(s1.column_stamps))
    p2 = scan_to_packets(s2, meta, 0, ns(s2.column_stamps))
    out = []
    # the last packet of frame 65535 is lost; frame 0 (after the wrap) finishes it
    for pkt in p1[:-1] + p2[:3]:
        out += asm.feed(ouster.decode_lidar_packet(pkt, 64))
    assert len(out) == 1 and out[0].stamp == pytest.approx(s1.stamp, abs=1e-8)
    out = asm.feed(ouster.decode_lidar_packet(p1[-1], 64))  # late packet of the finished frame: dropped
    assert out == [] and asm.stats.stale_columns == 16
    for pkt in p2[3:]:
        out += asm.feed(ouster.decode_lidar_packet(pkt, 64))
    assert len(out) == 1
    np.testing.assert_allclose(out[0].ranges, s2.ranges, atol=2e-5)


def test_partial_startup_sweep_is_dropped():
    meta = os1_meta(columns=512)
    s = random_scan(meta, np.random.default_rng(3))
    asm = ouster.SweepAssembler(meta, lambda t: np.asarray(t) * 1e-9)
    out = []
    for pkt in scan_to_packets(s, meta, 4, ns(s.column_stamps))[-8:]:  # joined in the last quarter
        out += asm.feed(ouster.decode_lidar_packet(pkt, 64))
    assert out == [] and asm.stats.dropped_sweeps == 1


def test_imu_packet_units_and_axes():
    meta = os1_meta()
    pkt = imu_packet(5_000_000_000, np.array([0.1, -0.2, 0.3]), np.array([0.0, 0.0, 9.80665]))
    s = ouster.decode_imu_packet(pkt)
    assert s.gyro_ns == 5_000_000_000
    np.testing.assert_allclose(s.accel_g, [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(s.gyro_dps, np.rad2deg([0.1, -0.2, 0.3]), rtol=1e-6)
    yaw90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    m = ouster.imu_message(s, 1.5, yaw90)
    np.testing.assert_allclose(m.angular_velocity, [0.2, 0.1, 0.3], rtol=1e-6)
    assert m.stamp == 1.5 and m.frame == "imu"
    assert meta.imu_to_sensor[0, 3] == pytest.approx(6.253)


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["beam_intrinsics"].pop("beam_altitude_angles"),
     "beam_intrinsics.beam_altitude_angles: missing"),
    (lambda d: d["beam_intrinsics"]["beam_azimuth_angles"].pop(), "63 angles for 64 altitudes"),
    (lambda d: d["config_params"].update(udp_profile_lidar="RNG19_RFL8_SIG16_NIR16"), "only the LEGACY"),
    (lambda d: d["config_params"].update(lidar_mode="2048x20"), "not an OS-1 mode"),
    (lambda d: d["config_params"].update(lidar_mode="fast"), "WIDTHxRATE"),
    (lambda d: d["lidar_intrinsics"].update(lidar_to_sensor_transform=[1, 2, 3]), "16 numbers"),
    (lambda d: d["lidar_data_format"].update(pixels_per_column=32), "pixels_per_column: 32"),
])
def test_metadata_errors_name_the_field(edit, match):
    doc = metadata_doc(np.deg2rad(ALT), 1024, 10, AZ, 12.163)
    edit(doc)
    with pytest.raises(UserError, match=match):
        ouster.parse_metadata(doc, "meta.json")


def test_metadata_flat_legacy_file_and_bad_json(tmp_path):
    p = tmp_path / "os1.json"
    p.write_text(json.dumps(metadata_doc(np.deg2rad(ALT), 2048, 10, AZ, 12.163, nested=False)))
    m = ouster.load_metadata(p)
    assert (m.columns, m.rate_hz, m.beams) == (2048, 10, 64)
    assert m.packet_bytes == 12608
    p.write_text('{\n  "lidar_mode": "1024x10",\n  oops\n}')
    with pytest.raises(UserError, match=r"os1.json:3: invalid JSON"):
        ouster.load_metadata(p)
    with pytest.raises(UserError, match="cannot read"):
        ouster.load_metadata(tmp_path / "missing.json")


class _MetaHandler(http.server.BaseHTTPRequestHandler):
    body = b""

    def do_GET(self):  # noqa: N802 - http.server's name
        if self.path != "/api/v1/sensor/metadata":
            self.send_error(404)
            return
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(self.body)))
        self.end_headers()
        self.wfile.write(self.body)

    def log_message(self, *args):
        pass


@pytest.fixture
def metadata_server():
    _MetaHandler.body = json.dumps(metadata_doc(np.deg2rad(ALT), 1024, 10, AZ, 12.163)).encode()
    srv = http.server.HTTPServer(("127.0.0.1", 0), _MetaHandler)
    th = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    th.start()
    yield srv.server_address[1]
    srv.shutdown()
    srv.server_close()


def test_fetch_metadata_over_http(metadata_server):
    m = ouster.fetch_metadata("127.0.0.1", metadata_server, timeout_s=2.0)
    assert m.columns == 1024 and m.beams == 64 and m.udp_port_lidar == 7502
    np.testing.assert_allclose(m.azimuth_deg, AZ)


def test_fetch_metadata_nobody_there():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now: connection refused
    with pytest.raises(UserError, match=rf"ouster: no metadata from http://127.0.0.1:{port}/api/v1/sensor/metadata"):
        ouster.fetch_metadata("127.0.0.1", port, timeout_s=1.0)


def send_paced(tx: socket.socket, pkts: list[bytes], drv: ouster.OusterDriver) -> None:
    """Send without overrunning the loopback socket buffer: at most 8 packets in flight."""
    for pkt in pkts:
        target = drv.counters.lidar_packets + drv.counters.bad_packets + 1
        tx.sendto(pkt, ("127.0.0.1", drv.lidar_port))
        deadline = time.monotonic() + 2.0
        while (drv.counters.lidar_packets + drv.counters.bad_packets < target - 8
               and time.monotonic() < deadline):
            time.sleep(0.0002)


def test_driver_over_udp_loopback():
    meta = os1_meta()
    rng = np.random.default_rng(4)
    got: list[tuple[str, object]] = []
    done = threading.Event()

    def emit(stream, msg):
        got.append((stream, msg))
        if sum(s == "lidar" for s, _ in got) == 2:
            done.set()

    t0 = time.monotonic()
    drv = ouster.OusterDriver(meta, lambda: time.monotonic() - t0, emit, bind="127.0.0.1", lidar_port=0,
                              imu_port=0, address="127.0.0.1")
    drv.start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        scans = [random_scan(meta, rng, t0=1000.0 + 0.1 * k) for k in range(2)]
        for k, s in enumerate(scans):
            tx.sendto(imu_packet(ns(s.stamp - 0.05), np.zeros(3), np.array([0, 0, 9.80665])),
                      ("127.0.0.1", drv.imu_port))
            send_paced(tx, scan_to_packets(s, meta, 40 + k, ns(s.column_stamps)), drv)
        drv.wait_ready(2.0)
        assert done.wait(5.0), f"got {[s for s, _ in got]}, counters {drv.counters}"
    finally:
        tx.close()
        drv.close()
    lidar = [m for s, m in got if s == "lidar"]
    imu = [m for s, m in got if s == "imu"]
    for a, b in zip(scans, lidar, strict=True):
        np.testing.assert_allclose(b.ranges, a.ranges, atol=2e-5)
        # stamps are on the host clock: the sensor's column spacing is kept exactly
        np.testing.assert_allclose(np.diff(b.column_stamps), np.diff(a.column_stamps), atol=1e-8)
    assert lidar[1].stamp > lidar[0].stamp  # sent faster than real time: the clock map keeps the order
    assert lidar[0].stamp <= time.monotonic() - t0
    assert len(imu) == 2 and imu[0].linear_acceleration[2] == pytest.approx(9.80665, rel=1e-6)


def test_driver_reports_silence():
    meta = os1_meta()
    drv = ouster.OusterDriver(meta, time.monotonic, lambda s, m: None, bind="127.0.0.1", lidar_port=0,
                              imu_port=0, address="os1-992000000123.local")
    drv.start()
    try:
        with pytest.raises(UserError, match=r"os1-9920.*: no lidar packet on UDP port \d+ within 0.2 s"):
            drv.wait_ready(0.2)
    finally:
        drv.close()


def test_clock_map_least_delay_drift_and_reset():
    rng = np.random.default_rng(5)
    cm = ouster.ClockMap(drift=2e-4, reset_s=1.0)
    true_offset = 50.0
    for k in range(2000):  # 10 s of packets, 1..20 ms of delay; the sensor clock is 100 ppm slow
        sensor = 1.0 + 0.005 * k
        host = sensor * (1 + 1e-4) + true_offset + rng.uniform(0.001, 0.02)
        cm.update(host, int(round(sensor * 1e9)))
    sensor_last = 1.0 + 0.005 * 1999
    est = cm(int(round(sensor_last * 1e9)))
    assert abs(est - (sensor_last * (1 + 1e-4) + true_offset)) < 0.003
    cm.update(1000.0, int(5e9))  # the sensor rebooted: its clock restarted
    assert cm(int(5e9)) == pytest.approx(1000.0)


class Fw1Sensor(threading.Thread):
    """The TCP command port (7501) of a FW 1.x OS-1: one text command per line, one reply line each."""

    def __init__(self, garbage: bool = False, replies: dict | None = None):
        super().__init__(daemon=True)
        doc = metadata_doc(np.deg2rad(ALT), 2048, 10, AZ, 12.163, nested=False)
        self.replies = replies or {
            "get_sensor_info": {"prod_sn": "991900123456", "build_rev": "v1.13.0", "status": "RUNNING",
                                "prod_line": "OS-1-64"},
            "get_beam_intrinsics": {k: doc[k] for k in ("beam_altitude_angles", "beam_azimuth_angles",
                                                        "lidar_origin_to_beam_origin_mm")},
            "get_imu_intrinsics": {"imu_to_sensor_transform": doc["imu_to_sensor_transform"]},
            "get_lidar_intrinsics": {"lidar_to_sensor_transform": doc["lidar_to_sensor_transform"]},
            "get_config_param active": {"lidar_mode": "2048x10", "udp_ip": "192.168.50.1",
                                        "udp_port_lidar": 7502, "udp_port_imu": 7503},
        }
        self.garbage = garbage
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.seen: list[str] = []

    def run(self) -> None:
        conn, _ = self.server.accept()
        with conn, conn.makefile("rwb") as f:
            for raw in f:
                cmd = raw.decode().strip()
                self.seen.append(cmd)
                if self.garbage and cmd == "get_imu_intrinsics":
                    f.write(b"error: unknown command\n")
                elif cmd in self.replies:
                    f.write(json.dumps(self.replies[cmd]).encode() + b"\n")
                else:
                    f.write(b"error: unknown command\n")
                f.flush()

    def close(self) -> None:
        self.server.close()


def test_fetch_metadata_from_fw1_tcp_commands():
    dev = Fw1Sensor()
    dev.start()
    try:
        m = ouster.fetch_metadata_tcp("127.0.0.1", dev.port, timeout_s=2.0)
    finally:
        dev.join(timeout=2)
        dev.close()
    assert dev.seen == list(ouster.TCP_COMMANDS)
    assert (m.columns, m.rate_hz, m.beams) == (2048, 10, 64)
    assert m.serial == "991900123456" and m.firmware == "v1.13.0" and m.udp_port_lidar == 7502
    np.testing.assert_allclose(m.azimuth_deg, AZ)


def test_fetch_metadata_of_a_real_fw112_sensor_over_tcp():
    """The replies of the real FW 1.12 OS-1-64 that ouster-sdk saved (one section per command)."""
    path = Path(__file__).parent / "data" / "ouster" / "1_12_os1-991913000010-64.json"
    doc = json.loads(path.read_text())
    replies = {cmd: doc[k] for cmd, k in zip(ouster.TCP_COMMANDS, ouster.TCP_SECTIONS, strict=True)}
    dev = Fw1Sensor(replies=replies)
    dev.start()
    try:
        m = ouster.fetch_metadata_tcp("127.0.0.1", dev.port, timeout_s=2.0)
    finally:
        dev.join(timeout=2)
        dev.close()
    assert dev.seen == list(ouster.TCP_COMMANDS)
    assert (m.columns, m.rate_hz, m.beams, m.firmware, m.prod_line) == (1024, 10, 64, "v1.12.0", "OS-1-64")
    assert m.serial == "991913000010" and m.udp_port_lidar == 60823
    assert m.beam_origin_mm == 12.163 and m.defaults == ("lidar_origin_to_beam_origin_mm",)
    np.testing.assert_array_equal(m.altitude_deg, doc["beam_intrinsics"]["beam_altitude_angles"])
    np.testing.assert_array_equal(m.lidar_to_sensor.reshape(-1),
                                  doc["lidar_intrinsics"]["lidar_to_sensor_transform"])
    assert m.geometry.azimuths[0] == pytest.approx(np.pi)


def test_fetch_metadata_tcp_errors():
    dev = Fw1Sensor(garbage=True)
    dev.start()
    try:
        with pytest.raises(UserError, match=r"'get_imu_intrinsics' answered b'error: unknown.*not JSON"):
            ouster.fetch_metadata_tcp("127.0.0.1", dev.port, timeout_s=2.0)
    finally:
        dev.join(timeout=2)
        dev.close()
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with pytest.raises(UserError, match=rf"no metadata from tcp://127.0.0.1:{port}"):
        ouster.fetch_metadata_tcp("127.0.0.1", port, timeout_s=1.0)
