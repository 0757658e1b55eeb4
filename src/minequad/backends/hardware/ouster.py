"""Ouster OS-1 64: legacy UDP lidar/IMU packets, sensor metadata, whole sweeps as ``LidarScan``.

Wire format (Ouster's legacy packet format, as the public ouster_example /
ouster-sdk client parses it; FW 1.x, and FW 2.x with ``udp_profile_lidar:
LEGACY``). All fields little-endian. A lidar packet holds 16 *azimuth blocks*
(columns), each::

    0   u64  timestamp (ns, sensor clock)
    8   u16  measurement id (0 .. W-1: the column's azimuth index)
    10  u16  frame id (increments once per rotation, wraps at 2^16)
    12  u32  encoder count (0 .. 90112)
    16  H x 12-byte channel words:
            u32 range (mm, low 20 bits) | u16 reflectivity | u16 signal | u16 ambient | 2 unused
    16+12H  u32 block status (0xFFFFFFFF = valid)

An IMU packet is 48 bytes: u64 system / accelerometer / gyroscope timestamps
(ns) then f32 acceleration x, y, z (g) and angular velocity x, y, z (deg/s).

Beam geometry comes from the metadata JSON the sensor serves (``GET
/api/v1/sensor/metadata`` on FW 2.x; on FW 1.x the JSON replies to the text
commands ``get_sensor_info``, ``get_beam_intrinsics``, ``get_imu_intrinsics``,
``get_lidar_intrinsics``, ``get_config_param active`` on TCP port 7501, one
section each, as ouster-sdk saves them) or a saved file of any firmware from
1.12 on (:func:`parse_metadata`): ``beam_altitude_angles``, ``beam_azimuth_angles`` (deg),
``lidar_origin_to_beam_origin_mm``, ``lidar_to_sensor_transform``,
``imu_to_sensor_transform`` (row-major 4x4, mm). Following Ouster's
``make_xyz_lut``, beam ``u`` of measurement id ``m`` points at azimuth
``2 pi (1 - m / W) - beam_azimuth[u]`` in the lidar frame; the lidar-to-sensor
rotation (180 deg about z on the OS-1) turns that into the sensor frame, x
forward. That is the simulator's convention exactly (column 0 looks backwards).

Assembly into the ``LidarScan`` the mapper expects (:mod:`minequad.sensors.lidar`):
rows are beams sorted by elevation, highest first; column ``c`` has azimuth
``pi - 2 pi c / W``. Each beam's pixels are shifted by ``round(beam_azimuth *
W / 360)`` columns ("destaggered") so that a column holds the pixels that
point at its azimuth (residual <= half a column); ``column_stamps[c]`` is the
time of measurement id ``c``, within |shift| columns of when its pixels were
measured (the few pixels that would wrap round the sweep's seam are dropped:
``SweepGeometry.seam``). Ranges are measured from the beam origin, ~12 mm
off the lidar axis: they are converted to the distance from the lidar origin,
which is what ``LidarScan.points`` assumes (the few-mm lateral offset of the
beam origin is dropped). Columns that never arrived, or arrived with a bad
status, are no-return (0) in place: the image is never shifted by a loss; their
stamps follow the nominal column period from the received ones.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import selectors
import socket
import struct
import threading
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from minequad.errors import UserError
from minequad.geometry import wrap_angle
from minequad.messages import Imu, LidarScan

log = logging.getLogger(__name__)

COLUMNS_PER_PACKET = 16
PIXEL_BYTES = 12
ENCODER_TICKS_PER_REV = 90112
IMU_PACKET_BYTES = 48
STATUS_VALID = 0xFFFFFFFF
RANGE_MASK = 0x000FFFFF
STANDARD_G = 9.80665
MODES = {(512, 10), (512, 20), (1024, 10), (1024, 20), (2048, 10)}
_IMU = struct.Struct("<QQQ6f")


def column_bytes(pixels: int) -> int:
    return 16 + pixels * PIXEL_BYTES + 4


def packet_bytes(pixels: int) -> int:
    return COLUMNS_PER_PACKET * column_bytes(pixels)


@functools.lru_cache(maxsize=8)
def column_dtype(pixels: int) -> np.dtype:
    """numpy view of one azimuth block: decoding a packet is one ``np.frombuffer``."""
    pixel = np.dtype([("range", "<u4"), ("reflectivity", "<u2"), ("signal", "<u2"), ("ambient", "<u2"),
                      ("unused", "<u2")])
    dt = np.dtype([("timestamp", "<u8"), ("measurement_id", "<u2"), ("frame_id", "<u2"), ("encoder", "<u4"),
                   ("pixels", pixel, (pixels,)), ("status", "<u4")])
    assert dt.itemsize == column_bytes(pixels)
    return dt


class PacketError(ValueError):
    """A datagram that is not a packet of the configured format."""


def decode_lidar_packet(buf: bytes | bytearray | memoryview, pixels: int) -> np.ndarray:
    """The 16 azimuth blocks of one lidar packet as a structured array (a view on ``buf``)."""
    if len(buf) != packet_bytes(pixels):
        raise PacketError(f"lidar packet of {len(buf)} bytes; the legacy format with {pixels} beams has "
                          f"{packet_bytes(pixels)}")
    return np.frombuffer(buf, dtype=column_dtype(pixels))


@dataclass(frozen=True)
class ImuSample:
    sys_ns: int
    accel_ns: int
    gyro_ns: int
    accel_g: np.ndarray  # (3,) in g
    gyro_dps: np.ndarray  # (3,) in deg/s


def decode_imu_packet(buf: bytes | bytearray | memoryview) -> ImuSample:
    if len(buf) != IMU_PACKET_BYTES:
        raise PacketError(f"IMU packet of {len(buf)} bytes, expected {IMU_PACKET_BYTES}")
    s, a, g, ax, ay, az, wx, wy, wz = _IMU.unpack(buf)
    return ImuSample(s, a, g, np.array([ax, ay, az]), np.array([wx, wy, wz]))


# ---------------------------------------------------------------------------------------- metadata
@dataclass(frozen=True)
class OusterMetadata:
    columns: int
    rate_hz: int
    altitude_deg: np.ndarray  # (H,) per beam, in channel order
    azimuth_deg: np.ndarray  # (H,)
    beam_origin_mm: float
    lidar_to_sensor: np.ndarray  # (4, 4), mm
    imu_to_sensor: np.ndarray  # (4, 4), mm
    serial: str = ""
    firmware: str = ""
    udp_port_lidar: int | None = None
    udp_port_imu: int | None = None
    prod_line: str = ""
    defaults: tuple[str, ...] = ()  # fields the metadata lacked, filled with ouster-sdk's defaults

    @property
    def beams(self) -> int:
        return len(self.altitude_deg)

    @property
    def packet_bytes(self) -> int:
        return packet_bytes(self.beams)

    @functools.cached_property
    def geometry(self) -> SweepGeometry:
        return SweepGeometry.of(self)


def _field(d: dict[str, Any], key: str, source: str, where: str) -> Any:
    if key not in d:
        raise UserError(f"{source}: {where}{key}: missing")
    return d[key]


def _matrix(value: Any, source: str, name: str) -> np.ndarray:
    try:
        m = np.asarray(value, dtype=float).reshape(4, 4)
    except (TypeError, ValueError):
        raise UserError(f"{source}: {name}: expected 16 numbers (row-major 4x4)") from None
    if not np.all(np.isfinite(m)) or not np.allclose(m[3], [0, 0, 0, 1]):
        raise UserError(f"{source}: {name}: not a homogeneous transform")
    r = m[:3, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries: inf, and so not orthonormal
        orthonormal = np.allclose(r @ r.T, np.eye(3), atol=1e-3)
    if not orthonormal:
        raise UserError(f"{source}: {name}: rotation part is not orthonormal")
    return m


def _int(value: Any, source: str, name: str) -> int:
    try:
        if isinstance(value, bool) or isinstance(value, float) and not value.is_integer():
            raise ValueError
        return int(value)
    except (TypeError, ValueError, OverflowError):
        raise UserError(f"{source}: {name}: {value!r} is not an integer") from None


# Defaults for fields a metadata file may lack, as ouster-sdk fills them in (ouster_core/src/metadata.cpp,
# sensor_info.cpp at ouster-sdk 46b7bce): its DEFAULT_LIDAR_TO_SENSOR (the OS-1's 180 deg turn about z,
# lidar 36.18 mm above the base) and DEFAULT_IMU_TO_SENSOR, row-major, mm.
DEFAULT_LIDAR_TO_SENSOR = (-1.0, 0, 0, 0, 0, -1.0, 0, 0, 0, 0, 1.0, 36.18, 0, 0, 0, 1.0)
DEFAULT_IMU_TO_SENSOR = (1.0, 0, 0, 6.253, 0, 1.0, 0, -11.775, 0, 0, 1.0, 7.645, 0, 0, 0, 1.0)
GEN1_BEAM_ORIGIN_MM = 12.163
# Sections of the nested layout (FW 2.x; also the FW 1.x command replies as ouster-sdk saves them).
NESTED_SECTIONS = ("sensor_info", "beam_intrinsics", "imu_intrinsics", "lidar_intrinsics", "config_params",
                   "lidar_data_format")
# FW 1.12/1.13 have no lidar_data_format command: a saved file holds the sensor's error reply ("error:
# Command not recognized.") there, which means "absent".
_OPTIONAL_SECTIONS = ("lidar_data_format", "data_format")


def default_beam_origin_mm(prod_line: str, firmware: str) -> float:
    """Beam-origin offset (mm) for metadata without ``lidar_origin_to_beam_origin_mm`` (FW < 2.0, reduced).

    ouster-sdk's ``default_lidar_origin_to_beam_origin``: 27.67 for an OS-0, 13.762 for an OS-2, 15.806 for
    an OS-1 and 12.163 ("default for gen 1") for an unknown product (the reduced format). One exception:
    an OS-1 on FW 1.x is a gen-1 unit, which reports 12.163 once on FW 2.0 (the same OS-1-64, serial
    991913000010, in tests/data/ouster: 1_13_... without the field, 2_0_0_... with 12.163), where the SDK
    would take the gen-2 OS-1's 15.806 from the product line.
    """
    if prod_line.startswith("OS-0-"):
        return 27.67
    if prod_line.startswith("OS-2-"):
        return 13.762
    if prod_line.startswith("OS-1-") and not firmware.startswith("v1."):
        return 15.806
    return GEN1_BEAM_ORIGIN_MM


def _section(doc: dict[str, Any], name: str, source: str) -> dict[str, Any]:
    """``doc[name]`` as an object ({} if absent); a section saved as a JSON string is decoded."""
    sect = doc.get(name, {})
    if isinstance(sect, str):
        text = sect.strip()
        if text.lower().startswith("error") and name in _OPTIONAL_SECTIONS:
            return {}  # the firmware has no such command (FW 1.x): the section is absent
        if text.startswith("{"):
            try:
                sect = json.loads(text)
            except (json.JSONDecodeError, RecursionError):
                raise UserError(f"{source}: {name}: a string that is not a JSON object") from None
        else:
            raise UserError(f"{source}: {name}: expected an object, got the string {text[:40]!r}")
    if not isinstance(sect, dict):
        raise UserError(f"{source}: {name}: expected an object, got {type(sect).__name__}")
    return sect


def _text(d: dict[str, Any], key: str) -> str:
    v = d.get(key, "")
    return v if isinstance(v, str) else str(v)


def parse_metadata(doc: dict[str, Any] | str, source: str = "metadata") -> OusterMetadata:
    """Sensor metadata of any firmware from 1.12 on, in any layout ouster-sdk reads.

    * nested (FW 2.0 .. 3.x ``/api/v1/sensor/metadata``, and FW 1.12/1.13 command replies as ouster-sdk
      saves them): sections ``sensor_info``, ``beam_intrinsics``, ``lidar_intrinsics``,
      ``imu_intrinsics``, ``config_params``, ``lidar_data_format``; a section may be a JSON string, and
      FW 1.x's "error: Command not recognized." for a section it lacks counts as absent;
    * flat (FW 1.12 .. 1.14 files, and the flat "legacy" files ouster-sdk writes for 2.x/3.x): the same
      fields at the top level, ``data_format`` for ``lidar_data_format``;
    * reduced (Ouster Studio / ouster-sdk's ``OS-1-64_sensor_config_reduced.json``): beam angles and
      ``lidar_mode`` only.

    Fields a file lacks take ouster-sdk's defaults: ``lidar_to_sensor_transform`` and
    ``imu_to_sensor_transform`` its DEFAULT_LIDAR_TO_SENSOR / DEFAULT_IMU_TO_SENSOR (an OS-1's),
    ``lidar_origin_to_beam_origin_mm`` :func:`default_beam_origin_mm`; their names are in ``defaults``.
    Only the LEGACY lidar packet profile is decoded: another ``udp_profile_lidar`` is refused.
    """
    if isinstance(doc, str):
        try:
            doc = json.loads(doc)
        except json.JSONDecodeError as e:
            raise UserError(f"{source}:{e.lineno}: invalid JSON: {e.msg}") from None
        except RecursionError:
            raise UserError(f"{source}: invalid JSON: nested too deep") from None
    if not isinstance(doc, dict):
        raise UserError(f"{source}: expected a JSON object")
    nested = any(k in doc for k in NESTED_SECTIONS)
    if nested:
        info, beam, imu_i, lidar_i, cfgp, fmt = (_section(doc, k, source) for k in NESTED_SECTIONS)
    else:
        info = beam = imu_i = lidar_i = cfgp = doc
        fmt = _section(doc, "data_format", source)
    pre = lambda sect: f"{sect}." if nested else ""  # noqa: E731
    fmt_name = "lidar_data_format" if nested else "data_format"
    prod_line, firmware = _text(info, "prod_line"), _text(info, "build_rev")
    defaults: list[str] = []

    mode = cfgp.get("lidar_mode", info.get("mode"))
    if mode is None:
        raise UserError(f"{source}: {pre('config_params')}lidar_mode: missing")
    try:
        w_s, r_s = str(mode).lower().split("x")
        columns, rate = int(w_s), int(r_s)
    except ValueError:
        raise UserError(f"{source}: lidar_mode: {mode!r} is not WIDTHxRATE such as 1024x10") from None
    if (columns, rate) not in MODES:
        raise UserError(f"{source}: lidar_mode: {mode!r} is not an OS-1 mode "
                        f"({', '.join(f'{w}x{r}' for w, r in sorted(MODES))})")
    # FW >= 2.2 states the packet profile in config_params and again in the data format; both must be
    # LEGACY (FW < 2.2 has only the legacy format and says nothing).
    for sect, sname in ((cfgp, pre("config_params")), (fmt, f"{fmt_name}.")):
        profile = sect.get("udp_profile_lidar", "LEGACY")
        if profile != "LEGACY":
            raise UserError(f"{source}: {sname}udp_profile_lidar: {profile!r}; only the LEGACY packet "
                            f"format is implemented (set it on the sensor: udp_profile_lidar LEGACY)")
        cpp = _int(sect.get("columns_per_packet", COLUMNS_PER_PACKET), source, f"{sname}columns_per_packet")
        if cpp != COLUMNS_PER_PACKET:
            raise UserError(f"{source}: {sname}columns_per_packet: {cpp}; the legacy format has 16")
    cpf = fmt.get("columns_per_frame")
    if cpf is not None and _int(cpf, source, f"{fmt_name}.columns_per_frame") != columns:
        raise UserError(f"{source}: {fmt_name}.columns_per_frame: {cpf}, but lidar_mode is {mode!r}")
    window = fmt.get("column_window")
    if window is not None:
        # A sensor with an azimuth window sends only those columns: every sweep would be partial.
        try:
            lo, hi = (_int(v, source, f"{fmt_name}.column_window") for v in window)
        except (TypeError, ValueError):
            raise UserError(f"{source}: {fmt_name}.column_window: {window!r} is not two column numbers") \
                from None
        if (lo, hi) != (0, columns - 1):
            raise UserError(f"{source}: {fmt_name}.column_window: [{lo}, {hi}]; only whole sweeps "
                            f"[0, {columns - 1}] are assembled (set azimuth_window [0, 360000])")

    where = pre("beam_intrinsics")
    try:
        alt = np.asarray(_field(beam, "beam_altitude_angles", source, where), dtype=float).reshape(-1)
        az = np.asarray(_field(beam, "beam_azimuth_angles", source, where), dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise UserError(f"{source}: {where}beam_altitude_angles/beam_azimuth_angles: expected lists of "
                        f"numbers") from None
    if len(alt) < 2 or len(alt) != len(az):
        raise UserError(f"{source}: {where}beam_azimuth_angles: {len(az)} angles for {len(alt)} altitudes")
    if not (np.all(np.isfinite(alt)) and np.all(np.isfinite(az))):
        raise UserError(f"{source}: {where}beam_altitude_angles: NaN or infinite angle")
    if np.any(np.abs(alt) >= 90) or np.any(np.abs(az) >= 30):
        raise UserError(f"{source}: {where}beam angles out of range (|altitude| < 90, |azimuth| < 30 deg)")
    if np.ptp(alt) == 0:
        raise UserError(f"{source}: {where}beam_altitude_angles: all {len(alt)} beams at {alt[0]:g} deg")
    ppc = fmt.get("pixels_per_column")
    if ppc is not None and _int(ppc, source, f"{fmt_name}.pixels_per_column") != len(alt):
        raise UserError(f"{source}: {fmt_name}.pixels_per_column: {ppc}, but {len(alt)} beam angles")
    if "lidar_origin_to_beam_origin_mm" in beam:
        try:
            origin = float(beam["lidar_origin_to_beam_origin_mm"])
        except (TypeError, ValueError):
            raise UserError(f"{source}: {where}lidar_origin_to_beam_origin_mm: not a number") from None
    else:
        origin = default_beam_origin_mm(prod_line, firmware)
        defaults.append("lidar_origin_to_beam_origin_mm")
    if not (0 <= origin < 100):
        raise UserError(f"{source}: {where}lidar_origin_to_beam_origin_mm: {origin} outside [0, 100) mm")

    def _transform(sect: dict[str, Any], key: str, sname: str, default: tuple[float, ...]) -> np.ndarray:
        if key not in sect:
            defaults.append(key)
        return _matrix(sect.get(key, default), source, f"{pre(sname)}{key}")

    l2s = _transform(lidar_i, "lidar_to_sensor_transform", "lidar_intrinsics", DEFAULT_LIDAR_TO_SENSOR)
    if not np.allclose(l2s[:3, 2], [0, 0, 1], atol=1e-3):
        raise UserError(f"{source}: lidar_to_sensor_transform: the lidar's z axis must be the sensor's")
    i2s = _transform(imu_i, "imu_to_sensor_transform", "imu_intrinsics", DEFAULT_IMU_TO_SENSOR)

    def _port(key: str) -> int | None:
        v = cfgp.get(key)
        return _int(v, source, f"{pre('config_params')}{key}") if v not in (None, "") else None

    if defaults:
        log.info("%s: no %s; using ouster-sdk's defaults", source, ", ".join(defaults))
    return OusterMetadata(columns, rate, alt, az, origin, l2s, i2s, serial=_text(info, "prod_sn"),
                          firmware=firmware, udp_port_lidar=_port("udp_port_lidar"),
                          udp_port_imu=_port("udp_port_imu"), prod_line=prod_line, defaults=tuple(defaults))


def load_metadata(path: Path) -> OusterMetadata:
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise UserError(f"{path}: cannot read Ouster metadata: {e.strerror}") from None
    return parse_metadata(text, str(path))


def fetch_metadata(host: str, port: int = 80, timeout_s: float = 5.0) -> OusterMetadata:
    """``GET /api/v1/sensor/metadata`` from a FW 2.x sensor."""
    url = f"http://{host}:{port}/api/v1/sensor/metadata"
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as r:
            body = r.read().decode("utf-8", "replace")
    except (urllib.error.URLError, OSError, TimeoutError) as e:
        reason = getattr(e, "reason", e)
        raise UserError(f"ouster: no metadata from {url} within {timeout_s:g} s ({reason}); check the sensor "
                        f"is powered and on the network, or give ouster.metadata (a saved metadata file)") \
            from None
    return parse_metadata(body, url)


# FW 1.x text commands on TCP port 7501 and the metadata section each reply is saved as (ouster-sdk's FW 1.x
# client; tests/data/ouster/1_12_os1-991913000010-64.json is such a file).
TCP_COMMANDS = ("get_sensor_info", "get_beam_intrinsics", "get_imu_intrinsics", "get_lidar_intrinsics",
                "get_config_param active")
TCP_SECTIONS = ("sensor_info", "beam_intrinsics", "imu_intrinsics", "lidar_intrinsics", "config_params")


def fetch_metadata_tcp(host: str, port: int = 7501, timeout_s: float = 5.0) -> OusterMetadata:
    """Metadata of a FW 1.x sensor from its TCP command port: one text command per line, one JSON reply
    line each; each reply is one section of the nested layout, as ouster-sdk saves them."""
    where = f"tcp://{host}:{port}"
    doc: dict[str, Any] = {}
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            f = sock.makefile("rwb")
            for cmd, section in zip(TCP_COMMANDS, TCP_SECTIONS, strict=True):
                f.write(cmd.encode("ascii") + b"\n")
                f.flush()
                line = f.readline()
                if not line.endswith(b"\n"):
                    raise OSError(f"no reply to {cmd!r}")
                try:
                    reply = json.loads(line)
                except (json.JSONDecodeError, RecursionError):
                    raise UserError(f"ouster {where}: {cmd!r} answered {line[:60]!r}, not JSON") from None
                if not isinstance(reply, dict):
                    raise UserError(f"ouster {where}: {cmd!r} answered {line[:60]!r}, not a JSON object")
                doc[section] = reply
    except (OSError, TimeoutError) as e:
        raise UserError(f"ouster: no metadata from {where} within {timeout_s:g} s ({e}); check the sensor "
                        f"is powered and on the network, or give ouster.metadata (a saved metadata file)") \
            from None
    return parse_metadata(doc, where)


# ---------------------------------------------------------------------------------------- assembly
@dataclass(frozen=True)
class SweepGeometry:
    """Per-beam placement of packet pixels in the range image, from the metadata."""

    rows: np.ndarray  # (H,) output row of each channel (elevation order, highest first)
    shift: np.ndarray  # (H,) column shift of each channel (destagger)
    elevations: np.ndarray  # (H,) rad, output row order
    azimuths: np.ndarray  # (W,) rad, sensor frame
    cos_origin: np.ndarray  # (H,) cos(angle between beam and its origin's radial direction), channel order
    beam_origin_m: float
    column_period_s: float
    gather: np.ndarray  # (H*W,) image pixel (row-major) <- index into the (W, H) block array + 1 zero
    seam: np.ndarray  # (H, W) bool: image pixels left empty at the sweep's seam (see ``of``)

    def image(self, by_block: np.ndarray) -> np.ndarray:
        """(H, W) range image from per-pixel values in packet order (measurement id, channel)."""
        h = len(self.rows)
        flat = np.zeros(by_block.size + 1, by_block.dtype)
        flat[:-1] = by_block.reshape(-1)
        return flat[self.gather].reshape(h, -1)

    @staticmethod
    def of(meta: OusterMetadata) -> SweepGeometry:
        w = meta.columns
        order = np.argsort(-meta.altitude_deg, kind="stable")
        rows = np.empty_like(order)
        rows[order] = np.arange(len(order))
        shift = np.rint(meta.azimuth_deg * w / 360.0).astype(np.int64)
        offset = math.atan2(meta.lidar_to_sensor[1, 0], meta.lidar_to_sensor[0, 0])  # pi on the OS-1
        az = offset + 2 * np.pi * (1.0 - np.arange(w) / w)
        az = wrap_angle(az)
        az[np.isclose(az, -np.pi)] = np.pi  # keep the simulator's +pi for column 0
        el = np.deg2rad(meta.altitude_deg[order])
        cos_o = np.cos(np.deg2rad(meta.altitude_deg)) * np.cos(np.deg2rad(meta.azimuth_deg))
        # Destagger as one gather: image[rows[ch], m + shift[ch]] = block[m, ch]. A pixel whose column
        # falls off either end (m + shift outside [0, W)) points at the next or previous rotation's
        # azimuths and was measured ~a sweep away from that column's stamp: it is dropped, and its
        # image pixel stays empty (|shift| columns per beam at the seam, behind the robot).
        h = len(rows)
        col = np.arange(w)[None, :] + shift[:, None]  # (H ch, W m)
        inside = (col >= 0) & (col < w)
        dest = rows[:, None] * w + col % w
        src = np.arange(w)[None, :] * h + np.arange(h)[:, None]
        gather = np.full(h * w, h * w, np.int64)  # h * w: the appended zero
        gather[dest[inside]] = src[inside]
        seam = (gather == h * w).reshape(h, w)
        return SweepGeometry(rows, shift, el, az, cos_o, meta.beam_origin_mm * 1e-3, 1.0 / (meta.rate_hz * w),
                             gather, seam)


def origin_range(r_beam: np.ndarray, beam_origin_m: float, cos_o: np.ndarray) -> np.ndarray:
    """Distance from the lidar origin of a return ``r_beam`` metres from its beam origin (0 stays 0).

    Ouster's model: point = (r - n) d + n e, e the radial unit vector of the beam origin, so
    |point|^2 = (r - n)^2 + n^2 + 2 n (r - n) (d . e).
    """
    n = np.float32(beam_origin_m)
    r = np.asarray(r_beam, np.float32)
    c = np.asarray(cos_o, np.float32)
    # = (r - n + n c)^2 + n^2 (1 - c^2): a sum of squares, no cancellation
    a = r - n + n * c
    r0 = np.sqrt(a * a + n * n * (1 - c * c))
    r0 *= r > 0
    return r0


class ClockMap:
    """Sensor nanoseconds -> backend seconds: the least-delay offset, leaking up to follow clock drift.

    Each packet gives ``host - sensor`` >= the true offset (plus network delay); the minimum is the
    best estimate. The estimate rises by at most ``drift`` s/s so a slower sensor clock is followed,
    and jumps to a new sample that disagrees by more than ``reset_s`` (sensor reboot, PTP step).
    """

    def __init__(self, drift: float = 2e-4, reset_s: float = 1.0) -> None:
        self.drift, self.reset_s = drift, reset_s
        self.offset: float | None = None
        self._last_host = 0.0

    def update(self, host_s: float, sensor_ns: int) -> None:
        sample = host_s - sensor_ns * 1e-9
        if self.offset is None or abs(sample - self.offset) > self.reset_s:
            self.offset = sample
        else:
            self.offset = min(self.offset + self.drift * max(host_s - self._last_host, 0.0), sample)
        self._last_host = host_s

    def __call__(self, sensor_ns: np.ndarray | int) -> np.ndarray | float:
        if self.offset is None:
            raise RuntimeError("ClockMap used before its first update")
        return np.asarray(sensor_ns, dtype=np.float64) * 1e-9 + self.offset


@dataclass
class AssemblerStats:
    packets: int = 0
    columns: int = 0
    bad_status: int = 0
    bad_measurement_id: int = 0
    stale_columns: int = 0
    sweeps: int = 0
    partial_sweeps: int = 0
    dropped_sweeps: int = 0


@dataclass
class _Frame:
    frame_id: int
    blocks: np.ndarray  # (W,) raw azimuth blocks by measurement id; never received = all zero = no return
    received: np.ndarray  # (W,) bool


class SweepAssembler:
    """Feeds decoded packets in, gets whole ``LidarScan`` sweeps out.

    A sweep is finished when its last measurement id arrives or a newer frame id starts (wrapping at
    2^16); columns of an already finished frame are stale and dropped. ``to_seconds`` maps sensor
    nanoseconds to the backend's clock. Sweeps with fewer than ``min_valid_fraction`` of their
    columns (e.g. the partial one at start-up) are dropped and counted.
    """

    def __init__(self, meta: OusterMetadata, to_seconds: Callable[[np.ndarray], np.ndarray],
                 frame: str = "lidar", min_valid_fraction: float = 0.5) -> None:
        self.meta, self.geo = meta, meta.geometry
        self.to_seconds, self.frame = to_seconds, frame
        self.min_valid_fraction = min_valid_fraction
        self.stats = AssemblerStats()
        self._cur: _Frame | None = None
        self._last_done: int | None = None

    def _new_frame(self, frame_id: int) -> _Frame:
        w = self.meta.columns
        return _Frame(frame_id, np.zeros(w, column_dtype(self.meta.beams)), np.zeros(w, bool))

    @staticmethod
    def _newer(a: int, b: int) -> bool:
        """Frame id ``a`` comes after ``b`` (mod 2^16)."""
        return 0 < (a - b) % 65536 < 32768

    def feed(self, cols: np.ndarray) -> list[LidarScan]:
        """One decoded packet (``decode_lidar_packet``); returns the sweeps it finished (0, 1 or 2)."""
        self.stats.packets += 1
        w = self.meta.columns
        ok = cols["status"] == STATUS_VALID
        mid = cols["measurement_id"]
        fids = cols["frame_id"]
        f0 = int(fids[0])
        if ok.all() and (fids == f0).all() and int(mid.max()) < w:  # the usual packet: one frame, all valid
            return self._feed_frame(f0, cols, mid)
        self.stats.bad_status += int(np.count_nonzero(~ok))
        in_range = mid < w
        self.stats.bad_measurement_id += int(np.count_nonzero(ok & ~in_range))
        ok &= in_range
        out: list[LidarScan] = []
        for fid in dict.fromkeys(int(f) for f in fids[ok]):  # packet order; a frame boundary mid-packet
            sel = ok & (fids == fid)
            out += self._feed_frame(fid, cols[sel], mid[sel])
        return out

    def _feed_frame(self, fid: int, cols: np.ndarray, mid: np.ndarray) -> list[LidarScan]:
        out: list[LidarScan] = []
        if self._cur is not None and fid != self._cur.frame_id:
            if not self._newer(fid, self._cur.frame_id):
                self.stats.stale_columns += len(mid)
                return out
            out += self._finish()
        if self._cur is None:
            if self._last_done is not None and not self._newer(fid, self._last_done):
                self.stats.stale_columns += len(mid)
                return out
            self._cur = self._new_frame(fid)
        # Per packet only a copy of the raw blocks: decoding runs once per sweep, vectorised.
        f = self._cur
        self.stats.columns += len(mid)
        f.blocks[mid] = cols
        f.received[mid] = True
        if f.received[-1]:
            out += self._finish()
        return out

    def flush(self) -> list[LidarScan]:
        """Finish the sweep in progress (no packet came for a while)."""
        return self._finish() if self._cur is not None else []

    def _finish(self) -> list[LidarScan]:
        f, self._cur = self._cur, None
        assert f is not None
        self._last_done = f.frame_id
        n = int(np.count_nonzero(f.received))
        w = self.meta.columns
        if n < self.min_valid_fraction * w:
            self.stats.dropped_sweeps += 1
            return []
        g = self.geo
        px = f.blocks["pixels"]  # (W, H); blocks never received are zero: no return
        r = (px["range"] & RANGE_MASK).astype(np.float32) * np.float32(1e-3)
        ranges = g.image(origin_range(r, g.beam_origin_m, g.cos_origin[None, :]))
        intensity = g.image(px["reflectivity"].astype(np.float32))
        # Stamps of missing columns follow the nominal column period from the received ones.
        stamps = self.to_seconds(f.blocks["timestamp"].astype(np.int64)).astype(np.float64)
        if n < w:
            self.stats.partial_sweeps += 1
            m = np.arange(w)
            base = np.median(stamps[f.received] - m[f.received] * self.geo.column_period_s)
            stamps = np.where(f.received, stamps, base + m * self.geo.column_period_s)
        self.stats.sweeps += 1
        return [LidarScan(stamp=float(stamps[-1]), frame=self.frame, ranges=ranges, intensity=intensity,
                          column_stamps=stamps, elevations=self.geo.elevations.copy(),
                          azimuths=self.geo.azimuths.copy())]


def imu_message(sample: ImuSample, stamp: float, body_from_imu: np.ndarray, frame: str = "imu") -> Imu:
    """An ``Imu`` in SI units with axes rotated by ``body_from_imu`` (3x3).

    Angular velocity is the same anywhere on a rigid body; the specific force is not compensated for
    the lever arm between the Ouster IMU and the body origin.
    """
    gyro = body_from_imu @ np.deg2rad(sample.gyro_dps)
    acc = body_from_imu @ (sample.accel_g * STANDARD_G)
    return Imu(stamp=float(stamp), frame=frame, angular_velocity=gyro, linear_acceleration=acc)


# ---------------------------------------------------------------------------------------- driver
@dataclass
class OusterCounters:
    lidar_packets: int = 0
    imu_packets: int = 0
    bad_packets: int = 0
    last_packet_s: float | None = None
    assembler: AssemblerStats = field(default_factory=AssemblerStats)


class OusterDriver:
    """Thread reading the lidar and IMU UDP ports; emits ``("lidar", LidarScan)`` and ``("imu", Imu)``.

    ``now`` is the backend clock; ``body_from_lidar`` (3x3) the lidar's orientation on the body, used to
    express the IMU in body axes.
    """

    name = "ouster"

    def __init__(self, meta: OusterMetadata, now: Callable[[], float],
                 emit: Callable[[str, Any], None], bind: str = "0.0.0.0", lidar_port: int = 7502,
                 imu_port: int = 7503, body_from_lidar: np.ndarray | None = None,
                 min_valid_fraction: float = 0.5, rcvbuf_bytes: int = 8 << 20, address: str = "") -> None:
        self.meta, self.now, self.emit = meta, now, emit
        self.address = address or bind
        self.clock_map = ClockMap()
        self.assembler = SweepAssembler(meta, self.clock_map, "lidar", min_valid_fraction)
        self.counters = OusterCounters(assembler=self.assembler.stats)
        r_lidar = np.eye(3) if body_from_lidar is None else np.asarray(body_from_lidar, float)
        # The LidarScan frame has the sensor frame's axes (azimuths are rotated lidar -> sensor).
        self.body_from_imu = r_lidar @ meta.imu_to_sensor[:3, :3]
        self._socks: list[socket.socket] = []
        for port in (lidar_port, imu_port):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf_bytes)
            try:
                s.bind((bind, port))
            except OSError as e:
                for t in (*self._socks, s):
                    t.close()
                raise UserError(f"ouster: cannot listen on UDP {bind}:{port}: {e.strerror}") from None
            self._socks.append(s)
        self.lidar_port = self._socks[0].getsockname()[1]
        self.imu_port = self._socks[1].getsockname()[1]
        self._first = threading.Event()
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="ouster", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def wait_ready(self, timeout_s: float) -> None:
        if not self._first.wait(timeout_s):
            raise UserError(f"ouster {self.address}: no lidar packet on UDP port {self.lidar_port} within "
                            f"{timeout_s:g} s; check the sensor's udp_dest is this computer and "
                            f"udp_port_lidar is {self.lidar_port}")

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        lidar_sock, imu_sock = self._socks
        sel.register(lidar_sock, selectors.EVENT_READ, "lidar")
        sel.register(imu_sock, selectors.EVENT_READ, "imu")
        idle_flush_s = 3.0 / self.meta.rate_hz
        try:
            while not self._stop.is_set():
                events = sel.select(timeout=0.05)
                now = self.now()
                if not events:
                    last = self.counters.last_packet_s
                    if last is not None and now - last > idle_flush_s:
                        for scan in self.assembler.flush():
                            self.emit("lidar", scan)
                    continue
                for key, _ in events:
                    data = key.fileobj.recv(65536)  # type: ignore[union-attr]
                    if key.data == "lidar":
                        self._on_lidar(data, now)
                    else:
                        self._on_imu(data, now)
        except BaseException as e:  # noqa: BLE001 - reported by the backend's advance()
            if not self._stop.is_set():
                self.error = e
        finally:
            sel.close()

    def _on_lidar(self, data: bytes, now: float) -> None:
        try:
            cols = decode_lidar_packet(data, self.meta.beams)
        except PacketError as e:
            self.counters.bad_packets += 1
            if self.counters.bad_packets in (1, 100, 10000):
                log.warning("ouster %s: %s (%d bad packets so far)", self.address, e,
                            self.counters.bad_packets)
            return
        valid = cols["status"] == STATUS_VALID
        if valid.any():
            self.clock_map.update(now, int(cols["timestamp"][valid][-1]))
        elif self.clock_map.offset is None:
            return
        self.counters.lidar_packets += 1
        self.counters.last_packet_s = now
        self._first.set()
        for scan in self.assembler.feed(cols):
            self.emit("lidar", scan)

    def _on_imu(self, data: bytes, now: float) -> None:
        try:
            s = decode_imu_packet(data)
        except PacketError:
            self.counters.bad_packets += 1
            return
        self.counters.imu_packets += 1
        self.clock_map.update(now, s.gyro_ns)  # IMU and lidar share the sensor clock
        self.emit("imu", imu_message(s, float(self.clock_map(s.gyro_ns)), self.body_from_imu))

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for s in self._socks:
            s.close()
