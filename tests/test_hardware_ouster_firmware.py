"""Ouster metadata of real sensors, FW 1.12 .. 3.0, and a real FW 2.0 OS-1-64 capture (ouster-sdk's test
data in tests/data/ouster, see its README): every layout parses to the file's own values or is refused in
one line naming the field."""

from __future__ import annotations

import gzip
import json
import socket
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from minequad.backends.hardware import ouster
from minequad.errors import UserError

DATA = Path(__file__).parent / "data" / "ouster"
OS1_64 = "991913000010"  # the gen-1 OS-1-64 ouster-sdk saved on FW 1.12, 1.13, 2.0 and 2.1

# file, (beams, columns, rate), prod_line, build_rev, beam origin (mm; None: the file has it)
ACCEPTED = [
    ("1_12_os1-991913000010-64.json", (64, 1024, 10), "OS-1-64", "v1.12.0", 12.163),
    ("1_12_os1-991937000062-64_legacy.json", (64, 1024, 10), "OS-1-64", "v1.12.0", 12.163),
    ("1_13_os1-991913000010-64.json", (64, 1024, 10), "OS-1-64", "v1.13.0", 12.163),
    ("1_14_beta_os1-991937000062-64_legacy.json", (64, 1024, 10), "OS-1-64", "v1.14.0-beta.1-87-gde6f92c",
     12.163),
    ("2_0_0_os1-991913000010-64.json", (64, 1024, 10), "OS-1-64", "v2.0.0", None),
    ("2_1_2_os1-991913000010-64_legacy.json", (64, 1024, 10), "OS-1-64", "v2.1.2", None),
    ("2_2_os-992119000444-128.json", (128, 1024, 10), "OS-1-128", "v2.2.0-rc.1", None),
    ("same_ports_legacy.2.json", (64, 1024, 10), "OS-1-64-AH", "v2.5.2", None),
    ("OS-1-64_sensor_config_reduced.json", (64, 1024, 10), "", "", 12.163),
    ("ouster-studio-reduced-config-v1.json", (64, 2048, 10), "", "", 12.163),
]


def raw(name: str) -> dict:
    return json.loads((DATA / name).read_text())


def file_beams(doc: dict) -> dict:
    """The beam section as the file has it: nested or flat."""
    return doc["beam_intrinsics"] if "beam_intrinsics" in doc else doc


def file_mode(doc: dict) -> str:
    return doc["config_params"]["lidar_mode"] if "config_params" in doc else doc["lidar_mode"]


@pytest.mark.parametrize("name, shape, prod_line, firmware, origin", ACCEPTED, ids=[a[0] for a in ACCEPTED])
def test_real_metadata_parses_to_the_files_values(name, shape, prod_line, firmware, origin, tmp_path):
    m = ouster.load_metadata(DATA / name)
    doc = raw(name)
    assert (m.beams, m.columns, m.rate_hz) == shape
    assert file_mode(doc) == f"{m.columns}x{m.rate_hz}"
    assert m.packet_bytes == 16 * (16 + 12 * m.beams + 4)
    assert (m.prod_line, m.firmware) == (prod_line, firmware)
    beam = file_beams(doc)
    np.testing.assert_array_equal(m.altitude_deg, beam["beam_altitude_angles"])
    np.testing.assert_array_equal(m.azimuth_deg, beam["beam_azimuth_angles"])
    assert m.altitude_deg[0] == beam["beam_altitude_angles"][0]
    assert m.azimuth_deg[-1] == beam["beam_azimuth_angles"][-1]
    if origin is None:
        assert m.beam_origin_mm == beam["lidar_origin_to_beam_origin_mm"]
        assert "lidar_origin_to_beam_origin_mm" not in m.defaults
    else:
        assert m.beam_origin_mm == origin and "lidar_origin_to_beam_origin_mm" in m.defaults
    # the same from the dict, and from the file written back out (what `save metadata` would do)
    again = ouster.parse_metadata(doc, name)
    (tmp_path / name).write_text(json.dumps(doc))
    for other in (again, ouster.load_metadata(tmp_path / name)):
        np.testing.assert_array_equal(other.altitude_deg, m.altitude_deg)
        np.testing.assert_array_equal(other.lidar_to_sensor, m.lidar_to_sensor)
        assert (other.columns, other.beam_origin_mm, other.serial, other.defaults) == \
            (m.columns, m.beam_origin_mm, m.serial, m.defaults)
    # rows sorted top first, whatever the beam order in the file
    assert np.all(np.diff(m.geometry.elevations) <= 0)


def test_fw1_metadata_of_a_unit_equals_its_fw2_metadata():
    """The same OS-1-64 on FW 1.12/1.13 (no beam origin: the default) and FW 2.0 (reports 12.163 mm):
    identical geometry."""
    fw2 = ouster.load_metadata(DATA / "2_0_0_os1-991913000010-64.json")
    assert fw2.serial == OS1_64 and fw2.defaults == ()
    for name in ("1_12_os1-991913000010-64.json", "1_13_os1-991913000010-64.json"):
        fw1 = ouster.load_metadata(DATA / name)
        assert fw1.serial == OS1_64 and fw1.defaults == ("lidar_origin_to_beam_origin_mm",)
        assert fw1.beam_origin_mm == fw2.beam_origin_mm
        np.testing.assert_array_equal(fw1.lidar_to_sensor, fw2.lidar_to_sensor)
        np.testing.assert_array_equal(fw1.imu_to_sensor, fw2.imu_to_sensor)
        np.testing.assert_array_equal(fw1.geometry.shift, fw2.geometry.shift)
        np.testing.assert_array_equal(fw1.geometry.azimuths, fw2.geometry.azimuths)


def test_fw1_nested_file_with_error_replies_and_ports():
    """ouster-sdk's FW 1.12 file keeps the sensor's reply to the commands FW 1.12 lacks."""
    doc = raw("1_12_os1-991913000010-64.json")
    assert doc["lidar_data_format"] == doc["calibration_status"] == "error: Command not recognized."
    m = ouster.parse_metadata(doc, "fw112.json")
    assert m.udp_port_lidar == doc["config_params"]["udp_port_lidar"] == 60823
    assert m.udp_port_imu == doc["config_params"]["udp_port_imu"]


def test_reduced_format_gets_the_sdk_defaults():
    m = ouster.load_metadata(DATA / "OS-1-64_sensor_config_reduced.json")
    assert set(raw("OS-1-64_sensor_config_reduced.json")) == {"beam_altitude_angles", "beam_azimuth_angles",
                                                              "lidar_mode"}
    assert m.defaults == ("lidar_origin_to_beam_origin_mm", "lidar_to_sensor_transform",
                          "imu_to_sensor_transform")
    assert m.beam_origin_mm == 12.163 and m.serial == "" and m.udp_port_lidar is None
    # the defaults are what a real OS-1 reports
    os1 = raw("2_0_0_os1-991913000010-64.json")
    np.testing.assert_array_equal(m.lidar_to_sensor.reshape(-1),
                                  os1["lidar_intrinsics"]["lidar_to_sensor_transform"])
    np.testing.assert_array_equal(m.imu_to_sensor.reshape(-1),
                                  os1["imu_intrinsics"]["imu_to_sensor_transform"])
    assert m.geometry.azimuths[0] == pytest.approx(np.pi)  # column 0 looks backwards, as on every OS-1


@pytest.mark.parametrize("prod_line, firmware, mm", [
    ("OS-1-64", "v1.13.0", 12.163), ("OS-1-64", "v2.0.0", 15.806), ("OS-0-128", "v1.14.0", 27.67),
    ("OS-2-32-U0", "v2.0.0", 13.762), ("", "", 12.163)])
def test_default_beam_origin(prod_line, firmware, mm):
    assert ouster.default_beam_origin_mm(prod_line, firmware) == mm


@pytest.mark.parametrize("name", [
    "1_14_beta_os1-991937000062-64_legacy.json", "2_0_0_os1-991913000010-64.json",
    "2_1_2_os1-991913000010-64_legacy.json", "2_2_os-992119000444-128.json", "same_ports_legacy.2.json"])
def test_destagger_agrees_with_the_sensors_pixel_shift(name):
    """Our shifts come from the beam azimuths; the firmware's ``pixel_shift_by_row`` is the same up to a
    constant (exactly on FW 2.x; FW 1.14 rounds nominal angles: within 2 columns)."""
    doc = raw(name)
    fmt = doc.get("lidar_data_format", doc.get("data_format"))
    m = ouster.parse_metadata(doc, name)
    diff = np.asarray(fmt["pixel_shift_by_row"]) - m.geometry.shift
    assert np.ptp(diff) <= (2 if m.firmware.startswith("v1.") else 0)


@pytest.mark.parametrize("name, message", [
    ("2_4_0_os-992146000760-128.json",
     "config_params.udp_profile_lidar: 'RNG19_RFL8_SIG16_NIR16'; only the LEGACY packet format"),
    ("3_0_1_os-122246000293-128_legacy.json",
     "data_format.udp_profile_lidar: 'RNG19_RFL8_SIG16_NIR16_DUAL'; only the LEGACY packet format"),
    ("2_0_0_os1-992008000494-128_col_win_legacy.json",
     "data_format.column_window: [2014, 2036]; only whole sweeps [0, 2047] are assembled"),
    ("malformed_complete_but_all_zeros_legacy.json", "beam_altitude_angles: all 128 beams at 0 deg"),
    ("malformed_garbled_legacy_and_nonlegacy.json", "config_params.lidar_mode: missing"),
    ("malformed_incorrect_nbeam_angles_legacy_113.json", "beam_azimuth_angles: 64 angles for 63 altitudes"),
])
def test_real_files_we_cannot_use_are_refused_in_one_line(name, message):
    with pytest.raises(UserError) as e:
        ouster.load_metadata(DATA / name)
    text = str(e.value)
    assert text.startswith(f"{DATA / name}: ") and message in text and "\n" not in text


def _set(path: tuple, value):
    def edit(doc):
        node = doc
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return edit


BAD = [
    (_set(("beam_intrinsics",), [1, 2]), "beam_intrinsics: expected an object, got list"),
    (_set(("config_params",), 7), "config_params: expected an object, got int"),
    (_set(("sensor_info",), "error: Command not recognized."),
     "sensor_info: expected an object, got the string 'error: Command not recognized.'"),
    (_set(("lidar_intrinsics",), '{"lidar_to_sensor_transform": [1, 0'),
     "lidar_intrinsics: a string that is not a JSON object"),
    (_set(("lidar_data_format",), ["x"]), "lidar_data_format: expected an object, got list"),
    (_set(("lidar_data_format", "udp_profile_lidar"), "RNG15_RFL8_NIR8"),
     "lidar_data_format.udp_profile_lidar: 'RNG15_RFL8_NIR8'; only the LEGACY"),
    (_set(("config_params", "udp_profile_lidar"), ["LEGACY"]), "config_params.udp_profile_lidar: ['LEGACY']"),
    (_set(("config_params", "lidar_mode"), 1024), "lidar_mode: 1024 is not WIDTHxRATE"),
    (_set(("config_params", "columns_per_packet"), 8), "config_params.columns_per_packet: 8; the legacy"),
    (_set(("lidar_data_format", "columns_per_frame"), 2048),
     "lidar_data_format.columns_per_frame: 2048, but lidar_mode is '1024x10'"),
    (_set(("lidar_data_format", "column_window"), 5), "lidar_data_format.column_window: 5 is not two"),
    (_set(("lidar_data_format", "pixels_per_column"), "sixty-four"),
     "lidar_data_format.pixels_per_column: 'sixty-four' is not an integer"),
    (_set(("beam_intrinsics", "beam_altitude_angles"), {"a": 1}), "beam_intrinsics.beam_altitude_angles/"),
    (_set(("beam_intrinsics", "lidar_origin_to_beam_origin_mm"), "12"), None),  # a numeric string is a number
    (_set(("beam_intrinsics", "lidar_origin_to_beam_origin_mm"), [12.163]),
     "beam_intrinsics.lidar_origin_to_beam_origin_mm: not a number"),
    (_set(("imu_intrinsics", "imu_to_sensor_transform"), "identity"),
     "imu_intrinsics.imu_to_sensor_transform: expected 16 numbers"),
]


@pytest.mark.parametrize("edit, message", BAD)
def test_broken_variants_of_a_real_file_name_the_field(edit, message):
    doc = raw("2_2_os-992119000444-128.json")
    edit(doc)
    if message is None:
        assert ouster.parse_metadata(doc, "os1.json").beam_origin_mm == 12.0
        return
    with pytest.raises(UserError) as e:
        ouster.parse_metadata(doc, "os1.json")
    text = str(e.value)
    assert text.startswith("os1.json: ") and message in text and "\n" not in text


def test_sections_saved_as_json_strings_or_with_extra_sub_objects_parse():
    doc = raw("2_2_os-992119000444-128.json")
    ref = ouster.parse_metadata(doc, "ref")
    for k in ("beam_intrinsics", "config_params", "lidar_data_format", "sensor_info"):
        doc[k] = json.dumps(doc[k])
    doc["ouster-sdk"] = {"extrinsic": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "client_version": "x"}
    m = ouster.parse_metadata(json.dumps(doc), "strings")
    np.testing.assert_array_equal(m.azimuth_deg, ref.azimuth_deg)
    assert (m.columns, m.prod_line, m.udp_port_lidar, m.beam_origin_mm) == \
        (ref.columns, ref.prod_line, ref.udp_port_lidar, ref.beam_origin_mm)


# ---------------------------------------------------------------------------------- real packets
def read_pcap(path: Path) -> list[tuple[int, bytes]]:
    """(UDP destination port, payload) of each record of a gzipped classic pcap of Ethernet/IPv4/UDP."""
    buf = gzip.decompress(path.read_bytes())
    magic, _, _, _, _, _, link = struct.unpack_from("<IHHiIII", buf, 0)
    assert magic == 0xA1B2C3D4 and link == 1  # little-endian microsecond pcap, Ethernet
    out, off = [], 24
    while off < len(buf):
        _, _, incl, _ = struct.unpack_from("<IIII", buf, off)
        frame = buf[off + 16:off + 16 + incl]
        off += 16 + incl
        ip = frame[14:]
        ihl = (ip[0] & 15) * 4
        assert struct.unpack_from(">H", frame, 12)[0] == 0x0800 and ip[9] == 17  # IPv4, UDP, unfragmented
        _, dport, ulen = struct.unpack_from(">HHH", ip, ihl)
        out.append((dport, ip[ihl + 8:ihl + ulen]))
    return out


PCAP = DATA / "OS-1-64_1024x10_fw20.pcap.gz"


@pytest.fixture(scope="module")
def capture():
    meta = ouster.load_metadata(DATA / "OS-1-64_sensor_config_reduced.json")  # ouster-sdk pairs the two
    pkts = read_pcap(PCAP)
    lidar = [p for port, p in pkts if port == 7502]
    imu = [p for port, p in pkts if port == 7503]
    assert len(lidar) + len(imu) == len(pkts)
    return meta, lidar, imu


def _roughness(img: np.ndarray) -> float:
    """Median range step between vertically adjacent pixels that both have a return."""
    a, b = img[:-1], img[1:]
    ok = (a > 0) & (b > 0)
    return float(np.median(np.abs(a - b)[ok]))


def test_real_capture_assembles_into_a_plausible_sweep(capture):
    meta, lidar, imu = capture
    assert len(lidar) == 64 and len(imu) == 11
    asm = ouster.SweepAssembler(meta, lambda t: np.asarray(t) * 1e-9)
    cols = [ouster.decode_lidar_packet(p, meta.beams) for p in lidar]
    scans = [s for c in cols for s in asm.feed(c)]
    assert len(scans) == 1 and asm.stats.partial_sweeps == asm.stats.bad_status == 0
    s = scans[0]
    blocks = np.concatenate(cols)
    mid = blocks["measurement_id"].astype(np.int64)
    np.testing.assert_array_equal(mid, np.arange(meta.columns))
    # encoder and time advance as the metadata's 1024 columns at 10 Hz say
    np.testing.assert_array_equal(blocks["encoder"], mid * ouster.ENCODER_TICKS_PER_REV // meta.columns)
    period = np.diff(s.column_stamps)
    assert abs(np.mean(period) / meta.geometry.column_period_s - 1) < 0.01 and np.all(period > 0)
    # an indoor scene: a quarter of the pixels return (sky, windows and the near floor do not), 0.8 .. 15 m
    valid = s.ranges > 0
    frac = valid[~meta.geometry.seam].mean()
    assert 0.15 < frac < 0.95, frac
    assert 0.5 < np.percentile(s.ranges[valid], 1) and np.percentile(s.ranges[valid], 99) < 120
    assert np.all(valid.any(axis=1)[:-4])  # every beam but the lowest few sees something
    # Geometry: destaggered with the metadata's azimuths, neighbouring beams see the same surfaces; without
    # the shift, or with the opposite sign, they do not.
    raw_img = (blocks["pixels"]["range"] & ouster.RANGE_MASK).astype(np.float32).T * 1e-3
    raw_img = raw_img[np.argsort(-meta.altitude_deg, kind="stable")]
    g = meta.geometry
    flipped = np.zeros_like(raw_img)
    for ch in range(meta.beams):
        flipped[g.rows[ch]] = np.roll(raw_img[g.rows[ch]], -g.shift[ch])
    ours = _roughness(s.ranges)
    assert ours < 0.03 and ours < _roughness(raw_img) / 3 and ours < _roughness(flipped) / 3
    # IMU: at rest, 1 g straight up in the sensor frame (the default imu_to_sensor is a pure offset)
    for p in imu:
        sample = ouster.decode_imu_packet(p)
        acc = ouster.imu_message(sample, 0.0, meta.imu_to_sensor[:3, :3]).linear_acceleration
        assert abs(np.linalg.norm(acc) - ouster.STANDARD_G) < 0.05 * ouster.STANDARD_G and acc[2] > 9.5


def test_real_capture_through_the_driver_over_udp(capture):
    meta, lidar, imu = capture
    got: list[tuple[str, object]] = []
    done = threading.Event()

    def emit(stream, msg):
        got.append((stream, msg))
        if stream == "lidar":
            done.set()

    t0 = time.monotonic()
    drv = ouster.OusterDriver(meta, lambda: time.monotonic() - t0, emit, bind="127.0.0.1", lidar_port=0,
                              imu_port=0, address="127.0.0.1")
    drv.start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for p in imu[:1] + lidar:
            port = drv.imu_port if len(p) == ouster.IMU_PACKET_BYTES else drv.lidar_port
            tx.sendto(p, ("127.0.0.1", port))
            time.sleep(0.002)  # about the sensor's own pace (1.6 ms a packet): no loopback overrun
        assert done.wait(5.0), f"counters {drv.counters}"
    finally:
        tx.close()
        drv.close()
    (scan,) = [m for s, m in got if s == "lidar"]
    asm = ouster.SweepAssembler(meta, lambda t: np.asarray(t) * 1e-9)
    (ref,) = [s for p in lidar for s in asm.feed(ouster.decode_lidar_packet(p, meta.beams))]
    np.testing.assert_array_equal(scan.ranges, ref.ranges)
    np.testing.assert_allclose(np.diff(scan.column_stamps), np.diff(ref.column_stamps), atol=1e-8)
    assert drv.counters.bad_packets == 0 and drv.counters.imu_packets == 1


@pytest.mark.parametrize("name", sorted(p.name for p in DATA.glob("*.json")))
def test_every_field_of_every_real_file_of_any_type_parses_or_is_one_line(name):
    """Each key of the file and of its sections, replaced by a value of each JSON type: never a traceback."""
    doc = raw(name)
    paths = [(k,) for k in doc] + [(k, j) for k, v in doc.items() if isinstance(v, dict) for j in v]
    for path in paths:
        for value in (None, True, -1, 0.5, "", "x", "error: Command not recognized.", "{", [], [1.0], {}):
            bad = json.loads(json.dumps(doc))
            _set(path, value)(bad)
            try:
                m = ouster.parse_metadata(bad, name)
            except UserError as e:
                assert str(e).startswith(f"{name}: ") and "\n" not in str(e), (path, value)
                continue
            assert m.beams >= 2 and m.columns in (512, 1024, 2048), (path, value)
