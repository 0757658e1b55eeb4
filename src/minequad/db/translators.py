"""Translators: robot messages <-> database rows (paper Fig. 9), chosen by configuration.

``configs/database.yaml`` maps each feature name to a translator and a
priority; the translator fixes the data type, the identity key and the
encoding. Encodings are explicit and safe to decode from the network: JSON
for small records, a PNG with a fixed binary header for keyframes, and a
small typed-array container (``pack_arrays``) for pose graphs. No pickle.
"""

from __future__ import annotations

import base64
import json
import math
import struct
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from minequad.db.config import FeatureConfig
from minequad.db.row import DataType, Row
from minequad.db.store import Database
from minequad.errors import UserError
from minequad.messages import (
    EDGE_KINDS,
    ArtifactReport,
    BluetoothReport,
    FrontierSet,
    Keyframe,
    MissionStatus,
    Mode,
    Pose,
    PoseGraph,
    RobotState,
    Trail,
    Twist,
)


class DecodeError(ValueError):
    """Row data that does not decode into its feature's message."""


# ---------------------------------------------------------------- typed-array container
_ARR_MAGIC = b"MQA1"
_ALLOWED_KINDS = "biuf"


def pack_arrays(arrays: dict[str, np.ndarray]) -> bytes:
    """``MQA1 | u16 n | n * (u8 len, name | u8 len, dtype | u8 ndim, u32 * ndim shape | data)``."""
    out = [_ARR_MAGIC, struct.pack("<H", len(arrays))]
    for name, a in arrays.items():
        a = np.ascontiguousarray(a)
        if a.dtype.kind not in _ALLOWED_KINDS:
            raise ValueError(f"array {name!r}: dtype {a.dtype} not allowed")
        n, d = name.encode(), a.dtype.str.encode()
        out += [struct.pack("<B", len(n)), n, struct.pack("<B", len(d)), d,
                struct.pack(f"<B{a.ndim}I", a.ndim, *a.shape), a.tobytes()]
    return b"".join(out)


def unpack_arrays(data: bytes) -> dict[str, np.ndarray]:
    mv = memoryview(data)
    try:
        if bytes(mv[:4]) != _ARR_MAGIC:
            raise DecodeError("not an array container")
        (count,), o = struct.unpack_from("<H", mv, 4), 6
        out = {}
        for _ in range(count):
            ln = mv[o]
            name = str(mv[o + 1:o + 1 + ln], "utf-8")
            o += 1 + ln
            ld = mv[o]
            dt = np.dtype(str(mv[o + 1:o + 1 + ld], "ascii"))
            o += 1 + ld
            if dt.kind not in _ALLOWED_KINDS:
                raise DecodeError(f"array {name!r}: dtype {dt} not allowed")
            ndim = mv[o]
            shape = struct.unpack_from(f"<{ndim}I", mv, o + 1)
            o += 1 + 4 * ndim
            nbytes = math.prod(shape) * dt.itemsize  # Python ints: a hostile shape cannot wrap to 0
            if o + nbytes > len(mv):
                raise DecodeError(f"array {name!r} runs past the end")
            out[name] = np.frombuffer(mv[o:o + nbytes], dtype=dt).reshape(shape).copy()
            o += nbytes
        if o != len(mv):
            raise DecodeError("trailing bytes after the arrays")
        return out
    except DecodeError:
        raise
    except (struct.error, IndexError, UnicodeDecodeError, TypeError, ValueError) as e:  # ValueError: dtype
        raise DecodeError(f"malformed array container: {e}") from None


def _pose_dict(p: Pose) -> dict[str, list[float]]:
    return {"position": [float(x) for x in p.position], "quaternion": [float(x) for x in p.quaternion]}


def _pose(d: dict[str, Any]) -> Pose:
    return Pose(np.asarray(d["position"], float), np.asarray(d["quaternion"], float))


# ---------------------------------------------------------------- translators
class Translator(ABC):
    name: ClassVar[str]
    dtype: ClassVar[DataType]
    message: ClassVar[type]

    @abstractmethod
    def key(self, msg: Any) -> str:
        """The identity within the feature: a new message with the same key is a new version."""

    @abstractmethod
    def encode(self, msg: Any) -> bytes: ...

    @abstractmethod
    def _decode(self, data: bytes) -> Any: ...

    def decode(self, data: bytes) -> Any:
        try:
            return self._decode(data)
        except DecodeError:
            raise
        except (ValueError, KeyError, TypeError, struct.error) as e:
            raise DecodeError(f"{self.name}: {type(e).__name__}: {e}") from None


class _JsonTranslator(Translator):
    dtype = DataType.JSON

    def encode(self, msg: Any) -> bytes:
        return json.dumps(self.to_json(msg), separators=(",", ":")).encode()

    def _decode(self, data: bytes) -> Any:
        return self.from_json(json.loads(data))

    @abstractmethod
    def to_json(self, msg: Any) -> dict[str, Any]: ...

    @abstractmethod
    def from_json(self, d: dict[str, Any]) -> Any: ...


class ArtifactTranslator(_JsonTranslator):
    name, message = "artifact", ArtifactReport

    def key(self, msg: ArtifactReport) -> str:
        return msg.id

    def to_json(self, m: ArtifactReport) -> dict[str, Any]:
        out = {"id": m.id, "type": m.type, "position": [float(x) for x in m.position], "stamp": m.stamp,
               "confidence": m.confidence, "keyframe": m.keyframe}
        if m.evidence:
            out["evidence"] = {k: float(v) for k, v in m.evidence.items()}
        if m.thumbnail:
            out["thumbnail"] = base64.b64encode(m.thumbnail).decode()
        return out

    def from_json(self, d: dict[str, Any]) -> ArtifactReport:
        # rows written before reports carried evidence and thumbnails decode with none
        ev = d.get("evidence", {})
        if not isinstance(ev, dict):
            raise ValueError(f"evidence is a {type(ev).__name__}, not an object")
        ev = {str(k): float(v) for k, v in ev.items()}
        thumb = base64.b64decode(d["thumbnail"], validate=True) if d.get("thumbnail") else b""
        return ArtifactReport(d["id"], d["type"], np.asarray(d["position"], float), float(d["stamp"]),
                              float(d["confidence"]), int(d["keyframe"]), ev, thumb)


class StatusTranslator(_JsonTranslator):
    name, message = "status", RobotState

    def key(self, msg: RobotState) -> str:
        return ""  # one identity: each status is a new version of it

    def to_json(self, m: RobotState) -> dict[str, Any]:
        out = {"stamp": m.stamp, "pose": _pose_dict(m.pose), "mode": m.mode.value, "fallen": m.fallen,
               "twist": [m.twist.vx, m.twist.vy, m.twist.wz]}
        if m.battery_v is not None:  # only where measured: a simulated robot's rows stay as they were
            out["battery_v"] = round(float(m.battery_v), 3)
        return out

    def from_json(self, d: dict[str, Any]) -> RobotState:
        batt = d.get("battery_v")
        return RobotState(float(d["stamp"]), _pose(d["pose"]), Mode(d["mode"]), bool(d["fallen"]),
                          Twist(*map(float, d["twist"])), None if batt is None else float(batt))


class BluetoothTranslator(_JsonTranslator):
    name, message = "bluetooth", BluetoothReport

    def key(self, msg: BluetoothReport) -> str:
        return msg.mac  # a stronger signal from the same phone is a new version

    def to_json(self, m: BluetoothReport) -> dict[str, Any]:
        return {"stamp": m.stamp, "mac": m.mac, "rssi_dbm": m.rssi_dbm, "pose": _pose_dict(m.pose),
                "name": m.name}

    def from_json(self, d: dict[str, Any]) -> BluetoothReport:
        return BluetoothReport(float(d["stamp"]), str(d["mac"]), float(d["rssi_dbm"]), _pose(d["pose"]),
                               str(d["name"]))


class KeyframeTranslator(Translator):
    """``u64 id | f64 stamp | 7 f64 pose (xyz, wxyz) | u16 row_step | u16 col_step | beams | PNG bytes``
    with ``beams`` = ``b"BG" | u16 rows | u32 columns | u8 uniform | rows f64 elevations |`` then
    ``f64 first, f64 step`` (uniform azimuths, as the mapper's keyframes have) or ``columns f64``.

    Older rows still read: without ``beams`` (no beam geometry), and without the steps (the PNG right
    after the pose; steps 0: unknown). A PNG starts with 0x89 0x50, which no step below 256 encodes to.
    """

    name, message, dtype = "keyframe", Keyframe, DataType.PNG
    _HEAD = struct.Struct("<Qd7d")
    _STEPS = struct.Struct("<HH")
    _BEAMS = struct.Struct("<2sHIB")
    _PNG = b"\x89PNG\r\n\x1a\n"

    def key(self, msg: Keyframe) -> str:
        return str(msg.id)

    def encode(self, m: Keyframe) -> bytes:
        if not m.png.startswith(self._PNG):
            raise ValueError("Keyframe.png is not a PNG")
        if not (0 <= m.row_step < 256 and 0 <= m.col_step < 256):
            raise ValueError(f"Keyframe steps must be 0..255, got {m.row_step}, {m.col_step}")
        head = self._HEAD.pack(m.id, m.stamp, *m.pose.position, *m.pose.quaternion)
        return head + self._STEPS.pack(m.row_step, m.col_step) + self._beams(m) + m.png

    def _beams(self, m: Keyframe) -> bytes:
        if m.elevations is None and m.azimuths is None:
            return b""
        if m.elevations is None or m.azimuths is None:
            raise ValueError("Keyframe: give both elevations and azimuths, or neither")
        el = np.asarray(m.elevations, np.float64).ravel()
        az = np.asarray(m.azimuths, np.float64).ravel()
        if not (1 <= len(el) < 65536 and 2 <= len(az) < 2**32) or not np.all(np.isfinite(el)) \
                or not np.all(np.isfinite(az)):
            raise ValueError(f"Keyframe: bad beam geometry ({len(el)} elevations, {len(az)} azimuths)")
        step = (az[-1] - az[0]) / (len(az) - 1)
        uniform = bool(np.max(np.abs(az - (az[0] + step * np.arange(len(az)))), initial=0.0) <= 1e-12)
        tail = struct.pack("<2d", az[0], step) if uniform else az.tobytes()
        return self._BEAMS.pack(b"BG", len(el), len(az), uniform) + el.tobytes() + tail

    def _decode(self, data: bytes) -> Keyframe:
        i, stamp, *p = self._HEAD.unpack_from(data)
        o, steps = self._HEAD.size, (0, 0)
        el = az = None
        if bytes(data[o:o + len(self._PNG)]) != self._PNG:  # the format with steps
            steps = self._STEPS.unpack_from(data, o)
            o += self._STEPS.size
        if bytes(data[o:o + 2]) == b"BG":  # and beam geometry
            try:
                _, rows, cols, uniform = self._BEAMS.unpack_from(data, o)
                o += self._BEAMS.size
                el = np.frombuffer(data, np.float64, rows, o).copy()
                o += 8 * rows
                if uniform:
                    a0, step = struct.unpack_from("<2d", data, o)
                    az, o = a0 + step * np.arange(cols), o + 16
                else:
                    az, o = np.frombuffer(data, np.float64, cols, o).copy(), o + 8 * cols
            except (struct.error, ValueError) as e:
                raise DecodeError(f"keyframe: truncated beam geometry ({e})") from None
        png = bytes(data[o:])
        if not png.startswith(self._PNG):
            raise DecodeError("keyframe: data after the header is not a PNG")
        return Keyframe(i, stamp, Pose(np.array(p[:3]), np.array(p[3:])), png, *steps, el, az)


class PoseGraphTranslator(Translator):
    """Arrays ``stamp``, ``node_ids``, ``poses`` (N,7), ``edges`` (M,2) and ``kinds`` (M,) uint8 indices
    into :data:`EDGE_KINDS` (absent in rows written before kinds were kept: read as no kinds)."""

    name, message, dtype = "pose_graph", PoseGraph, DataType.ARRAYS

    def key(self, msg: PoseGraph) -> str:
        return ""  # the graph grows: each one is a new version of the same identity

    def encode(self, m: PoseGraph) -> bytes:
        edges = np.asarray(m.edges, np.int64).reshape(-1, 2)
        arrays = {"stamp": np.array([m.stamp]), "node_ids": np.asarray(m.node_ids, np.int64),
                  "poses": np.asarray(m.poses, np.float64), "edges": edges}
        if m.kinds:
            if len(m.kinds) != len(edges):
                raise ValueError(f"pose_graph: {len(m.kinds)} kinds for {len(edges)} edges")
            unknown = set(m.kinds) - set(EDGE_KINDS)
            if unknown:
                raise ValueError(f"pose_graph: unknown edge kinds {sorted(unknown)}; one of {EDGE_KINDS}")
            arrays["kinds"] = np.array([EDGE_KINDS.index(k) for k in m.kinds], np.uint8)
        return pack_arrays(arrays)

    def _decode(self, data: bytes) -> PoseGraph:
        a = unpack_arrays(data)
        poses, edges = a["poses"], a["edges"]
        if poses.ndim != 2 or poses.shape[1] != 7 or edges.ndim != 2 or edges.shape[1] != 2:
            raise DecodeError("pose_graph: poses must be (N,7) and edges (M,2)")
        kinds: tuple[str, ...] = ()
        if "kinds" in a:
            k = a["kinds"]
            if k.shape != (len(edges),) or np.any(k >= len(EDGE_KINDS)):
                raise DecodeError("pose_graph: kinds must be (M,) indices into the edge kinds")
            kinds = tuple(EDGE_KINDS[int(i)] for i in k)
        return PoseGraph(float(a["stamp"][0]), a["node_ids"], poses, edges, kinds)


class MissionTranslator(_JsonTranslator):
    name, message = "mission", MissionStatus

    def key(self, msg: MissionStatus) -> str:
        return ""  # one identity per robot: each status is a new version

    def to_json(self, m: MissionStatus) -> dict[str, Any]:
        return {"stamp": m.stamp, "state": m.state, "label": m.label, "elapsed_s": m.elapsed_s,
                "time_limit_s": m.time_limit_s, "turns_left": list(m.turns_left),
                "turns_taken": list(m.turns_taken), "keyframes": m.keyframes}

    def from_json(self, d: dict[str, Any]) -> MissionStatus:
        return MissionStatus(float(d["stamp"]), str(d["state"]), str(d["label"]), float(d["elapsed_s"]),
                             float(d["time_limit_s"]), [str(t) for t in d["turns_left"]],
                             [str(t) for t in d["turns_taken"]], int(d["keyframes"]))


class FrontierTranslator(_JsonTranslator):
    name, message = "frontier", FrontierSet

    def key(self, msg: FrontierSet) -> str:
        return ""  # one identity per robot: each change is a new version

    def to_json(self, m: FrontierSet) -> dict[str, Any]:
        return {"stamp": m.stamp, "ids": m.ids.tolist(), "xy": np.round(m.xy, 2).tolist(),
                "bearing": np.round(m.bearing, 3).tolist(), "status": list(m.status), "claim": m.claim}

    def from_json(self, d: dict[str, Any]) -> FrontierSet:
        return FrontierSet(float(d["stamp"]), np.asarray(d["ids"], np.int64).reshape(-1),
                           np.asarray(d["xy"], float).reshape(-1, 2),
                           np.asarray(d["bearing"], float).reshape(-1), tuple(str(s) for s in d["status"]),
                           int(d["claim"]))


class TrailTranslator(_JsonTranslator):
    name, message = "trail", Trail

    def key(self, msg: Trail) -> str:
        return str(msg.index)  # one identity per stretch: rewritten until full

    def to_json(self, m: Trail) -> dict[str, Any]:
        return {"stamp": m.stamp, "index": m.index, "points": np.round(m.points, 1).tolist()}

    def from_json(self, d: dict[str, Any]) -> Trail:
        return Trail(float(d["stamp"]), int(d["index"]), np.asarray(d["points"], float).reshape(-1, 2))


TRANSLATORS: dict[str, type[Translator]] = {t.name: t for t in (
    ArtifactTranslator, StatusTranslator, BluetoothTranslator, KeyframeTranslator, PoseGraphTranslator,
    MissionTranslator, FrontierTranslator, TrailTranslator)}


class Translators:
    """The features of one node, from ``DatabaseConfig.features``."""

    def __init__(self, features: dict[str, FeatureConfig]) -> None:
        self.features: dict[str, tuple[Translator, int]] = {}
        for name, fc in features.items():
            if fc.translator not in TRANSLATORS:
                raise UserError(f"features.{name}.translator: unknown {fc.translator!r}; "
                                f"one of {sorted(TRANSLATORS)}")
            self.features[name] = (TRANSLATORS[fc.translator](), fc.priority)
        self._by_type = {}
        for name, (t, _) in self.features.items():
            self._by_type.setdefault(t.message, name)

    def feature_for(self, msg: Any) -> str:
        try:
            return self._by_type[type(msg)]
        except KeyError:
            raise TypeError(f"no feature configured for {type(msg).__name__}") from None

    def write(self, db: Database, msg: Any, feature: str | None = None, stamp: float | None = None) -> Row:
        """Store ``msg`` in this node's table as a new version of its identity."""
        feature = feature or self.feature_for(msg)
        if feature not in self.features:
            raise UserError(f"features.{feature}: not configured (configs/database.yaml); "
                            f"configured: {sorted(self.features)}")
        t, prio = self.features[feature]
        if stamp is None:
            stamp = getattr(msg, "stamp", None)
        return db.put(feature, t.encode(msg), key=t.key(msg), dtype=t.dtype, priority=prio, stamp=stamp)

    def read(self, row: Row) -> Any:
        """The message a row carries (raises DecodeError, KeyError for unknown features)."""
        t, _ = self.features[row.feature]
        if row.dtype != t.dtype:
            raise DecodeError(f"row {row.hex}: data type {row.dtype}, "
                              f"feature {row.feature!r} expects {t.dtype}")
        try:
            return t.decode(row.data)
        except DecodeError:
            raise
        except (ValueError, KeyError, TypeError, AttributeError, IndexError, OverflowError,
                RecursionError) as e:
            # the data came from another node: whatever shape it has, it is refused, never a crash
            raise DecodeError(f"row {row.hex} ({row.table}/{row.feature}): {type(e).__name__}: {e}") from None
