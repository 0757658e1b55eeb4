"""Property-based fuzzing of every parser that takes bytes or text from outside the robot: the operator
protocol, database rows, array containers and translators, Ouster packets and metadata, the ZED
calibration file, HC-05 replies, DARPA report bodies and ``--set`` overrides. Each may refuse input
only with its own documented error (which the callers turn into one clear line); anything else, a
hang or a crash, fails. The database's wire frames are fuzzed against a live server in test_db_net.py
and the mine files in test_worlds_cli.py. Derandomised: the same examples on every run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from minequad.backends.hardware import hc05, ouster, zed
from minequad.backends.hardware.replay import metadata_doc
from minequad.config import parse_override
from minequad.darpa.server import BadRequest, parse_report
from minequad.db.config import DatabaseConfig
from minequad.db.row import DataType, RowError, decode, encode, make_row
from minequad.db.signing import Signer
from minequad.db.translators import DecodeError, Translators, pack_arrays, unpack_arrays
from minequad.errors import UserError
from minequad.operator import protocol as pr
from test_hardware_zed import conf_text

FUZZ = settings(max_examples=200, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])

# JSON values as a hostile peer would send them: nested, odd types, huge and non-finite numbers.
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=20)


def flip(data: bytes, where: list[int], values: list[int]) -> bytes:
    """``data`` with a few bytes overwritten (positions wrap), as damage in transit would."""
    b = bytearray(data)
    for i, v in zip(where, values, strict=False):
        if b:
            b[i % len(b)] = v
    return bytes(b)


damage = st.tuples(st.lists(st.integers(0, 1 << 16), min_size=1, max_size=4),
                   st.lists(st.integers(0, 255), min_size=1, max_size=4))


# ---------------------------------------------------------------- operator link
@FUZZ
@given(st.binary(max_size=300))
def test_operator_frames_of_any_bytes_decode_or_are_refused(line):
    try:
        obj = pr.decode(line)
    except pr.ProtocolError as e:
        assert e.code == "bad_frame"
    else:
        assert isinstance(obj, dict)


@FUZZ
@given(st.sampled_from(pr.COMMANDS), json_values, json_values)
def test_operator_requests_of_any_shape_are_checked_or_refused_by_field(cmd, rid, args):
    frame = {"v": 1, "id": rid, "cmd": cmd, "args": args}
    try:
        line = pr.encode(frame)
    except ValueError:  # NaN or infinity: not JSON on the wire, refused by decode below
        line = json.dumps(frame).encode()
    try:
        obj = pr.decode(line.rstrip(b"\n"))
        rid, cmd, args = pr.check_envelope(obj)
        pr.check_args(cmd, args)
    except pr.ProtocolError as e:
        assert e.code in ("bad_frame", "bad_request", "bad_version", "unknown_command")
        assert e.field is None or isinstance(e.field, str)


# ---------------------------------------------------------------- database rows and translators
VALID_ROW = encode(make_row("robot1", "artifact", "a1", 3, DataType.JSON, 200, 12.5, b'{"type": "survivor"}'))
SIGNED_ROW = encode(make_row("robot1", "artifact", "a1", 3, DataType.JSON, 200, 12.5, b'{"type": "survivor"}',
                             signer=Signer(bytes(range(32))), epoch=220_000_000))


ARRAYS = pack_arrays({"xy": np.arange(6, dtype=np.float64).reshape(3, 2), "ids": np.arange(3)})
# a valid sample to damage, the decoder, the one error it may raise, what a decoded value must satisfy
BLOBS = {
    "row": (VALID_ROW, decode, RowError, lambda raw, row: encode(row) == raw),  # verified = what was sent
    "signed_row": (SIGNED_ROW, decode, RowError, lambda raw, row: encode(row) == raw),
    "arrays": (ARRAYS, unpack_arrays, DecodeError,
               lambda raw, out: all(isinstance(a, np.ndarray) for a in out.values())),
}


@pytest.mark.parametrize("kind", sorted(BLOBS))
@FUZZ
@given(data=st.data())
def test_rows_and_array_containers_of_any_bytes_decode_or_are_refused(kind, data):
    valid, decoder, error, holds = BLOBS[kind]
    raw = data.draw(st.one_of(st.binary(max_size=200), damage.map(lambda d: flip(valid, *d))))
    try:
        out = decoder(raw)
    except error:
        return
    assert holds(raw, out)


TR = Translators(DatabaseConfig().features)


def _payload(dtype: int):
    if dtype == DataType.JSON:
        return json_values.map(lambda v: json.dumps(v).encode())
    if dtype == DataType.ARRAYS:
        names = st.sampled_from(["xy", "ids", "t", "points", "poses", "edges", "cloud", "x"])
        shapes = st.integers(0, 4).flatmap(lambda n: st.sampled_from([
            np.zeros((n, 2)), np.zeros((n, 3)), np.zeros((n, 7)), np.arange(n), np.full((n,), np.nan),
            np.zeros((n, 4, 4))]))
        arrays = st.dictionaries(names, shapes, max_size=5)
        return st.one_of(arrays.map(pack_arrays), damage.map(lambda d: flip(ARRAYS, *d)))
    return st.binary(max_size=200)


@FUZZ
@given(st.sampled_from(sorted(TR.features)).flatmap(
    lambda f: st.tuples(st.just(f), _payload(TR.features[f][0].dtype))))
def test_a_teammates_row_with_any_data_is_read_or_refused(case):
    feature, data = case
    t, prio = TR.features[feature]
    row = make_row("robot2", feature, "", 1, t.dtype, prio, 1.0, data)
    try:
        TR.read(row)
    except DecodeError:
        pass


# ---------------------------------------------------------------- hardware parsers
@FUZZ
@given(st.binary(max_size=64) | st.binary(min_size=ouster.IMU_PACKET_BYTES, max_size=ouster.IMU_PACKET_BYTES),
       st.sampled_from([16, 32, 64]))
def test_ouster_packets_of_any_bytes_decode_or_are_refused(buf, pixels):
    for decoder in (lambda b: ouster.decode_lidar_packet(b, pixels), ouster.decode_imu_packet):
        try:
            decoder(buf)
        except ouster.PacketError:
            pass


META16 = ouster.parse_metadata(metadata_doc(np.deg2rad(np.linspace(16.6, -16.6, 16)), 512, 10), "meta16")
PACKET16 = ouster.packet_bytes(16)


@FUZZ
@given(st.lists(st.binary(min_size=PACKET16, max_size=PACKET16), min_size=1, max_size=6))
def test_sweeps_assembled_from_packets_of_any_content_are_whole_or_dropped(packets):
    asm = ouster.SweepAssembler(META16, lambda ns: np.asarray(ns, float) * 1e-9, min_valid_fraction=0.0)
    scans = []
    for p in packets:
        scans += asm.feed(ouster.decode_lidar_packet(p, 16))
    scans += asm.flush()
    for scan in scans:
        assert np.all(np.isfinite(scan.ranges) | np.isinf(scan.ranges)) and scan.ranges.shape[0] == 16


META = metadata_doc(np.deg2rad(np.linspace(16.6, -16.6, 64)), 1024, 10, np.zeros(64), 12.163)


def _mutate(doc, path, value):
    """``doc`` with the value at ``path`` (keys or indices, wrapping) replaced by ``value``."""
    doc = json.loads(json.dumps(doc))
    node = doc
    for i, p in enumerate(path):
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        if not keys:
            break
        k = keys[p % len(keys)]
        if i == len(path) - 1 or not isinstance(node[k], dict | list):
            node[k] = value
            break
        node = node[k]
    return doc


@FUZZ
@given(st.lists(st.integers(0, 1000), min_size=1, max_size=4), json_values)
def test_ouster_metadata_with_any_field_changed_parses_or_names_the_field(path, value):
    try:
        meta = ouster.parse_metadata(_mutate(META, path, value), "meta.json")
    except UserError as e:
        assert str(e).startswith("meta.json")
        return
    assert meta.beams > 0 and meta.packet_bytes > 0


@FUZZ
@given(st.text(max_size=300))
def test_ouster_metadata_of_any_text_parses_or_is_refused(text):
    try:
        ouster.parse_metadata(text, "meta.json")
    except UserError as e:
        assert str(e).startswith("meta.json")


def _insert(text: str, at: int, piece: str) -> str:
    at %= len(text) + 1
    return text[:at] + piece + text[at:]


@FUZZ
@given(st.one_of(st.text(max_size=200),
                 st.tuples(st.integers(0, 2000), st.text(max_size=12)).map(
                     lambda c: _insert(conf_text(), *c))))
def test_zed_calibration_of_any_text_parses_or_names_the_line(text):
    try:
        cal = zed.parse_zed_calibration(text, "672x376", "SN1.conf")
    except UserError as e:
        assert str(e).startswith("SN1.conf")
        return
    assert cal is not None


INQ = r"\+INQ:[0-9A-Fa-f]{1,6}:[0-9A-Fa-f]{1,3}:[0-9A-Fa-f]{1,7},[0-9A-Fa-f]{1,7},[0-9A-Fa-f]{1,5}\s*"


@FUZZ
@given(st.one_of(st.text(max_size=80), st.from_regex(INQ, fullmatch=True)))
def test_hc05_reply_lines_of_any_text_parse_or_are_ignored(line):
    out = hc05.parse_inq(line)
    if out is not None:
        mac, cls, rssi = out
        assert len(mac) == 17 and cls >= 0 and (rssi is None or -128 <= rssi <= 20)


# ---------------------------------------------------------------- command post, command line
@FUZZ
@given(st.one_of(st.binary(max_size=200), json_values.map(lambda v: json.dumps(v).encode()),
                 st.fixed_dictionaries({"x": json_values, "y": json_values, "z": json_values,
                                        "type": json_values}).map(lambda v: json.dumps(v).encode())))
def test_darpa_report_bodies_parse_or_name_the_field(body):
    try:
        x, y, z, kind = parse_report(body)
    except BadRequest as e:
        assert e.status in (400, 422) and e.detail
        return
    assert all(math.isfinite(v) for v in (x, y, z)) and isinstance(kind, str)


@FUZZ
@given(st.text(max_size=60))
def test_set_overrides_of_any_text_parse_or_are_refused(item):
    try:
        keys, _ = parse_override(item)
    except UserError as e:
        assert "--set" in str(e)
        return
    assert keys and all(isinstance(k, str) for k in keys)


@pytest.mark.parametrize("depth", [10, 1000, 100_000])
def test_nesting_is_bounded_in_every_json_parser_from_outside(depth):
    deep = b"[" * depth + b"]" * depth
    with pytest.raises(pr.ProtocolError):
        pr.decode(deep)
    with pytest.raises(BadRequest):
        parse_report(deep)
    with pytest.raises(UserError):
        ouster.parse_metadata(deep.decode(), "meta.json")
