"""One database message (paper Table I) and its explicit binary encoding.

A row is identified by ``(table, feature, key)`` and carries a ``version``:
overwriting a message writes a new version, and every version is kept and
synchronised. The 48-bit hash is a BLAKE2b digest truncated to 6 bytes over
the whole encoded content, identity and version included, so two versions
are two rows with two hashes. It is verified on every decode.

Wire / disk layout (little endian), format 2::

    u8 format | u8 dtype | u8 priority | u8 flags | f64 stamp | u32 epoch | u32 version
    | u8 len(table) | u8 len(feature) | u16 len(key) | u32 len(data)
    | table | feature | key | data | [signature[64]] | hash[6]

``flags``: bit 0 the Ack, bit 1 a signature follows the data: the owner's
Ed25519 signature over everything before it (:mod:`minequad.db.signing`).
``epoch`` names the incarnation of the owner's store that wrote the row (its
creation time, :mod:`minequad.db.store`): versions are ordered by
``rank = epoch << 32 | version``, so a robot whose disk was wiped writes new
versions above everything it wrote before instead of clashing with the copies
its teammates hold. The hash covers the signature too, so bit rot anywhere in
a stored row is caught when it loads. Format 1 (before epochs and signatures:
``u8 ack`` for the flags, no epoch, no signature) still reads, and is what an
unsigned row of epoch 0 is written as.

The Ack of Table I: only the basestation may set it, and a robot may write
only its own table. So an ack is a row of the basestation's own table
(feature :data:`ACK_FEATURE`, ``ack=True``, data = the acknowledged row's
hash). Every row stays authored by its table's owner, and the ack travels back
to the robot by the ordinary sync of the basestation's table.
"""

from __future__ import annotations

import enum
import hashlib
import math
import struct
from dataclasses import dataclass

import numpy as np

from minequad.db.signing import SIGNATURE_BYTES, Signer

HASH_BYTES = 6
ACK_FEATURE = "ack"
MAX_EPOCH = 2**31 - 1  # rank = epoch << 32 | version stays a signed 64-bit integer (SQLite)
_PERSON = b"minequad.db.v1"
_HEADERS = {1: struct.Struct("<BBBBdIBBHI"), 2: struct.Struct("<BBBBdIIBBHI")}
HEADER_BYTES = _HEADERS[1].size  # the shortest
_ACK, _SIGNED = 1, 2


class DataType(enum.IntEnum):
    """How ``data`` is encoded (Table I, uint8)."""

    BINARY = 0
    JSON = 1
    PNG = 2
    ARRAYS = 3  # minequad.db.translators array container
    ACK = 4


class RowError(ValueError):
    """A row that is malformed, fails its hash, or breaks a table rule."""


def digest(body: bytes | memoryview) -> bytes:
    """The 48-bit content hash."""
    return hashlib.blake2b(body, digest_size=HASH_BYTES, person=_PERSON).digest()


@dataclass(frozen=True)
class Row:
    table: str
    feature: str
    key: str
    version: int
    dtype: int
    priority: int
    stamp: float
    ack: bool
    data: bytes
    hash: bytes
    signature: bytes = b""  # the owner's Ed25519 signature; empty: an unsigned row
    epoch: int = 0  # the incarnation of the owner's store that wrote it

    @property
    def rank(self) -> int:
        """The version's place among all versions of its identity, across incarnations."""
        return self.epoch << 32 | self.version

    @property
    def identity(self) -> tuple[str, str, str]:
        return (self.table, self.feature, self.key)

    @property
    def hex(self) -> str:
        return self.hash.hex()

    def signed_body(self) -> bytes:
        """What the signature signs: the encoded row up to its signature."""
        return _body(self.table, self.feature, self.key, self.version, self.dtype, self.priority, self.stamp,
                     self.ack, self.data, self.epoch, True)


def _body(table: str, feature: str, key: str, version: int, dtype: int, priority: int, stamp: float,
          ack: bool, data: bytes, epoch: int, signed: bool) -> bytes:
    t, f, k = table.encode(), feature.encode(), key.encode()
    if not t or len(t) > 255:
        raise RowError(f"table name must be 1..255 bytes, got {len(t)}")
    if not f or len(f) > 255:
        raise RowError(f"feature name must be 1..255 bytes, got {len(f)}")
    if len(k) > 65535:
        raise RowError("key longer than 65535 bytes")
    if not 0 <= dtype <= 255 or not 0 <= priority <= 255:
        raise RowError("dtype and priority are uint8")
    if not 1 <= version < 2**32:
        raise RowError(f"version must be 1..2^32-1, got {version}")
    if not 0 <= epoch <= MAX_EPOCH:
        raise RowError(f"epoch must be 0..2^31-1, got {epoch}")
    if not math.isfinite(stamp):
        raise RowError("stamp must be finite")
    if signed or epoch:
        head = _HEADERS[2].pack(2, dtype, priority, (_ACK if ack else 0) | (_SIGNED if signed else 0),
                                float(stamp), epoch, version, len(t), len(f), len(k), len(data))
    else:
        head = _HEADERS[1].pack(1, dtype, priority, int(bool(ack)), float(stamp), version,
                                len(t), len(f), len(k), len(data))
    return b"".join((head, t, f, k, data))


def split_rank(rank: int) -> tuple[int, int]:
    """``(epoch, version)`` of a rank (version 0 does not exist: the first version of that epoch)."""
    epoch, version = divmod(rank, 2**32)
    return epoch, max(version, 1)


def make_row(table: str, feature: str, key: str, version: int, dtype: int, priority: int, stamp: float,
             data: bytes, ack: bool = False, signer: Signer | None = None, epoch: int = 0) -> Row:
    """Build a row of incarnation ``epoch``, signed by ``signer`` (the table owner's key) when given, and
    compute its hash."""
    data = bytes(data)
    body = _body(table, feature, key, version, int(dtype), int(priority), stamp, ack, data, epoch,
                 signer is not None)
    sig = b"" if signer is None else signer.sign(body)
    return Row(table, feature, key, version, int(dtype), int(priority), float(stamp), bool(ack), data,
               digest(body + sig), sig, epoch)


def encode(row: Row) -> bytes:
    body = _body(row.table, row.feature, row.key, row.version, row.dtype, row.priority, row.stamp,
                 row.ack, row.data, row.epoch, bool(row.signature))
    return body + row.signature + row.hash


def decode(raw: bytes | memoryview, max_bytes: int | None = None) -> Row:
    """Parse and verify one encoded row; any defect raises :class:`RowError`."""
    raw = memoryview(raw)
    n = len(raw)
    if max_bytes is not None and n > max_bytes:
        raise RowError(f"row of {n} bytes exceeds the limit of {max_bytes}")
    if n < HEADER_BYTES + HASH_BYTES:
        raise RowError(f"row of {n} bytes is shorter than a header")
    fmt = raw[0]
    header = _HEADERS.get(fmt)
    if header is None:
        raise RowError(f"unknown row format {fmt}")
    if n < header.size + HASH_BYTES:
        raise RowError(f"row of {n} bytes is shorter than a header")
    if fmt == 1:
        _, dtype, prio, flags, stamp, version, lt, lf, lk, ld = header.unpack_from(raw)
        epoch = 0
    else:
        _, dtype, prio, flags, stamp, epoch, version, lt, lf, lk, ld = header.unpack_from(raw)
    if flags & ~(_ACK | (_SIGNED if fmt == 2 else 0)):
        raise RowError(f"unknown flags {flags:#04x}")
    end = header.size + lt + lf + lk + ld
    signed = end + (SIGNATURE_BYTES if flags & _SIGNED else 0)
    if signed + HASH_BYTES != n:
        raise RowError(f"row lengths add up to {signed + HASH_BYTES} bytes, frame has {n}")
    if digest(raw[:signed]) != raw[signed:]:
        raise RowError("hash mismatch")
    if not math.isfinite(stamp) or version == 0 or lt == 0 or lf == 0 or epoch > MAX_EPOCH:
        raise RowError("invalid stamp, version, epoch or empty name")
    o = header.size
    try:
        table = str(raw[o:o + lt], "utf-8")
        feature = str(raw[o + lt:o + lt + lf], "utf-8")
        key = str(raw[o + lt + lf:o + lt + lf + lk], "utf-8")
    except UnicodeDecodeError:
        raise RowError("names are not UTF-8") from None
    data = bytes(raw[o + lt + lf + lk:end])
    return Row(table, feature, key, version, dtype, prio, stamp, bool(flags & _ACK), data,
               bytes(raw[signed:]), bytes(raw[end:signed]), epoch)


def check_rules(row: Row, basestation: str) -> None:
    """Table rules that hold for every row wherever it is: the Ack belongs to the basestation."""
    is_ack_row = row.table == basestation and row.feature == ACK_FEATURE
    if row.ack and not is_ack_row:
        raise RowError(f"only the basestation may set Ack (row of table {row.table!r})")
    if is_ack_row:
        if (not row.ack or row.dtype != DataType.ACK or len(row.data) != HASH_BYTES
                or row.key != row.data.hex()):
            raise RowError("malformed ack record")


def collision_probability(n_messages: int, hash_bits: int = 8 * HASH_BYTES) -> float:
    """Probability that any two of ``n_messages`` share a hash (birthday problem, exact form).

    ``1 - prod_{i<n} (1 - i / 2^b) = 1 - exp(sum log1p(-i / 2^b))``; bounded above by n(n-1)/2^(b+1).
    """
    space = 2.0 ** hash_bits
    s = float(np.log1p(-np.arange(n_messages, dtype=np.float64) / space).sum())
    return -math.expm1(s)
