"""The database server's store: every row in memory, persisted in SQLite (WAL).

Writes commit before they return, so a node killed or rebooted loses nothing
it reported as stored. Each node writes only its own table (``put``); rows of
other tables arrive through :meth:`Database.insert` from a sync channel and
are verified first. Rows are never erased; a new version of an identity is a
new row.

Each store is one incarnation of its node, named by its ``epoch`` (its creation time in seconds
since 2020, kept in ``meta``): the node's versions are allocated above ``epoch << 32`` (rank, see
:mod:`minequad.db.row`) and so are its ``seq`` numbers. A robot whose disk was wiped starts a new
store with a later epoch: its new rows never clash with the versions its teammates and the
basestation hold, and their sync cursors (below the new numbering) list everything it writes. Its
own rows signed before the wipe come back from any peer that holds them. A store made before
epochs has epoch 0 and numbers as it always did.

``seq`` is this node's local insertion counter. Peers page through our rows by
``(priority descending, seq ascending)`` and remember the ``seq`` they have
fully pulled, so a sync only lists what is new.

Rows carry their owner's Ed25519 signature when the owner has a signing key (``signer``). A row
that arrives from a peer is stored only if it is its owner's: signed by the table's owner (the
``verifier`` holds their public keys), or unsigned but sent by the owner itself over its
authenticated channel (a node from before signatures). So a malicious but authenticated peer can no
longer relay rows it invented for a third node's table, acks included. A node whose keyring holds no
signing keys at all trusts each channel as before.

A stored row that fails verification at start-up (bit rot) is moved, bytes intact, to the
``quarantine`` table; its ``seq`` and its identity's version stay taken (never reused: peers'
cursors and copies name them), and every peer is listed from the start at the next sync, so the
row comes back from whichever peer holds it.
"""

from __future__ import annotations

import bisect
import fcntl
import hashlib
import logging
import sqlite3
import threading
import time
from collections.abc import Iterable
from pathlib import Path

from minequad.db.row import (
    ACK_FEATURE,
    HASH_BYTES,
    MAX_EPOCH,
    DataType,
    Row,
    RowError,
    check_rules,
    decode,
    encode,
    make_row,
    split_rank,
)
from minequad.db.signing import Signer, Verifier
from minequad.errors import UserError

log = logging.getLogger(__name__)

EPOCH_BASE = 1577836800  # 2020-01-01 UTC: epochs are seconds since then


def new_epoch() -> int:
    """The epoch of a store created now (the wall clock; a robot's clock must not run backwards)."""
    return min(max(int(time.time()) - EPOCH_BASE, 1), MAX_EPOCH)

_SCHEMA = """
CREATE TABLE IF NOT EXISTS rows (
    seq INTEGER PRIMARY KEY,
    hash BLOB NOT NULL UNIQUE,
    tbl TEXT NOT NULL, feature TEXT NOT NULL, key TEXT NOT NULL, version INTEGER NOT NULL,
    priority INTEGER NOT NULL,
    raw BLOB NOT NULL,
    UNIQUE (tbl, feature, key, version)
);
CREATE TABLE IF NOT EXISTS peers (peer TEXT PRIMARY KEY, since_seq INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS meta (k TEXT PRIMARY KEY, v TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS quarantine (
    seq INTEGER PRIMARY KEY, hash BLOB, tbl TEXT, feature TEXT, key TEXT, version INTEGER,
    raw BLOB NOT NULL, reason TEXT NOT NULL
);
"""


class Rejected(RowError):
    """A row refused by a table rule, a hash check or a version conflict."""


class Database:
    """A node's copy of every table.

    ``path=None`` keeps it in memory only (tests of the rules); a path makes it
    durable. ``node_id`` names the table this node owns; ``basestation`` the
    node allowed to acknowledge rows.

    A store has one writer: opening a file that another process (or another Database) holds for
    writing is a UserError, because each holds the rows and the next ``seq`` in memory and two would
    clash. ``read_only`` opens an existing store to read it (``db get``/``db list`` beside a running
    server); it never creates or changes the file.

    ``signer`` signs the rows this node writes; ``verifier`` checks those that arrive (see the module
    docstring). ``epoch`` is the incarnation a new store starts (default: :func:`new_epoch` for a file,
    0 in memory); an existing store keeps its own.
    """

    def __init__(self, path: str | Path | None, node_id: str, basestation: str = "basestation",
                 synchronous: str = "FULL", read_only: bool = False, signer: Signer | None = None,
                 verifier: Verifier | None = None, epoch: int | None = None) -> None:
        if synchronous not in ("OFF", "NORMAL", "FULL", "EXTRA"):
            raise UserError(f"database.synchronous: expected OFF/NORMAL/FULL/EXTRA, got {synchronous!r}")
        self.node_id = node_id
        self.basestation = basestation
        self.signer = signer
        self.verifier = verifier if verifier is not None else Verifier()
        self.path = Path(path) if path is not None else None
        self.read_only = read_only and self.path is not None
        self._lock = threading.RLock()
        self._holder = None
        self._sql = None
        self.epoch = 0
        try:
            self._open(synchronous, epoch)
        except BaseException:
            self.close()
            raise
        self._raw: dict[bytes, bytes] = {}
        self._meta: dict[bytes, tuple[str, str, str, int, int, int]] = {}  # hash -> t, f, k, ver, prio, seq
        self._versions: dict[tuple[str, str, str], dict[int, bytes]] = {}
        self._by_prio: list[list[tuple[int, bytes]]] = [[] for _ in range(256)]  # seq-sorted per priority
        self._acked: set[bytes] = set()
        self._tables: set[str] = set()  # kept as rows come: a reader polls it every second
        self._seq = 0
        self._floor: dict[tuple[str, str, str], int] = {}  # versions held by quarantined rows
        self._quarantined: set[bytes] = set()  # their hashes, until a peer sends them again
        self._sync_mode = self._mode_now = synchronous
        self._load()

    def _open(self, synchronous: str, epoch: int | None) -> None:
        if self.path is not None and self.read_only:
            if not self.path.is_file():
                raise UserError(f"{self.path}: no database there")
            try:
                self._sql = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, check_same_thread=False,
                                            isolation_level=None)
                names = {r[0] for r in self._sql.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            except sqlite3.DatabaseError as e:
                raise UserError(f"{self.path}: not a minequad database: {e}") from None
            if not {"rows", "meta", "peers"} <= names:
                raise UserError(f"{self.path}: not a minequad database (no rows table)")
        else:
            if self.path is not None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._holder = open(self.path, "ab")  # noqa: SIM115 - held open as long as the lock
                try:
                    fcntl.flock(self._holder.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    raise UserError(f"{self.path}: in use by another writer (a running `minequad db serve` "
                                    "or stack holds it); go through its server, or stop it first") from None
            try:
                self._sql = sqlite3.connect(str(self.path) if self.path else ":memory:",
                                            check_same_thread=False, isolation_level=None)
                self._sql.execute("PRAGMA journal_mode=WAL")
                self._sql.execute(f"PRAGMA synchronous={synchronous}")
                self._sql.executescript(_SCHEMA)
            except sqlite3.DatabaseError as e:
                raise UserError(f"{self.path}: not a minequad database: {e}") from None
        owner = self._sql.execute("SELECT v FROM meta WHERE k='node_id'").fetchone()
        if owner is not None and owner[0] != self.node_id:
            raise UserError(f"{self.path}: database belongs to node {owner[0]!r}, not {self.node_id!r}")
        stored = self._sql.execute("SELECT v FROM meta WHERE k='epoch'").fetchone()
        if stored is not None:
            try:
                self.epoch = int(stored[0])
            except (TypeError, ValueError):
                raise UserError(f"{self.path}: damaged meta table (epoch {stored[0]!r})") from None
        elif owner is None and not self.read_only:  # a new store: a new incarnation
            self.epoch = (0 if self.path is None else new_epoch()) if epoch is None else int(epoch)
            if not 0 <= self.epoch <= MAX_EPOCH:
                raise UserError(f"database epoch must be 0..{MAX_EPOCH}, got {self.epoch}")
            self._sql.execute("INSERT INTO meta VALUES ('node_id', ?), ('epoch', ?)",
                              (self.node_id, str(self.epoch)))
        elif not self.read_only:  # a store from before epochs: it goes on numbering as it did
            self._sql.execute("INSERT INTO meta VALUES ('epoch', '0')")

    # ---------------------------------------------------------------- loading
    def _load(self) -> None:
        bad = []
        # CAST: a cell whose type rotted to TEXT still reads as bytes (and then fails verification)
        for seq, raw in self._sql.execute("SELECT seq, CAST(raw AS BLOB) FROM rows ORDER BY seq"):
            try:
                row = decode(raw)
            except RowError as e:
                bad.append((seq, str(e)))
                log.error("%s: stored row seq=%d fails verification (%s); quarantined, to be fetched again "
                          "from a peer", self.path, seq, e)
                continue
            self._index(row, bytes(raw), seq)
        if bad and not self.read_only:
            self._quarantine(bad)
        if not self._sql.execute("SELECT 1 FROM sqlite_master WHERE name='quarantine'").fetchone():
            return  # a store from before quarantine, opened read-only
        for seq, h, t, f, k, v in self._sql.execute(
                "SELECT seq, hash, tbl, feature, key, version FROM quarantine"):
            self._seq = max(self._seq, seq)
            if isinstance(v, int) and isinstance(t, str) and isinstance(f, str) and isinstance(k, str):
                ident = (t, f, k)
                self._floor[ident] = max(self._floor.get(ident, 0), v)
            if isinstance(h, bytes) and h not in self._raw:
                self._quarantined.add(h)

    def _quarantine(self, bad: list[tuple[int, str]]) -> None:
        cur = self._sql.cursor()
        cur.execute("BEGIN IMMEDIATE")
        try:
            for seq, why in bad:
                cur.execute("INSERT OR REPLACE INTO quarantine SELECT seq, hash, tbl, feature, key, version, "
                            "raw, ? FROM rows WHERE seq=?", (why, seq))
                cur.execute("DELETE FROM rows WHERE seq=?", (seq,))
            cur.execute("DELETE FROM peers")  # list every peer from the start: one of them holds the row
            cur.execute("COMMIT")
        except BaseException:
            cur.execute("ROLLBACK")
            raise
        log.error("%s: %d stored rows failed verification and were quarantined", self.path, len(bad))

    def _index(self, row: Row, raw: bytes, seq: int) -> None:
        h = row.hash
        self._raw[h] = raw
        self._meta[h] = (row.table, row.feature, row.key, row.rank, row.priority, seq)
        self._versions.setdefault(row.identity, {})[row.rank] = h
        self._by_prio[row.priority].append((seq, h))
        self._tables.add(row.table)
        if row.ack:
            self._acked.add(row.data)
        self._seq = max(self._seq, seq)

    # ---------------------------------------------------------------- writing
    def put(self, feature: str, data: bytes, *, key: str = "", dtype: int = DataType.BINARY,
            priority: int = 0, stamp: float | None = None) -> Row:
        """Write a new version of ``(own table, feature, key)``; durable when it returns."""
        if self.node_id == self.basestation and feature == ACK_FEATURE:
            raise Rejected(f"feature {ACK_FEATURE!r} is reserved for acks; use Database.ack()")
        with self._lock:
            epoch, version = self.next_version(feature, key)
            row = make_row(self.node_id, feature, key, version, dtype, priority,
                           time.time() if stamp is None else stamp, data, signer=self.signer, epoch=epoch)
            self._commit([row])
        return row

    def next_rank(self, feature: str, key: str = "") -> int:
        """Rank of the next version of our own ``(feature, key)``: above every version held, quarantined,
        or written by an earlier incarnation of this node."""
        ident = (self.node_id, feature, key)
        return max(self.head(*ident), self._floor.get(ident, 0), self.epoch << 32) + 1

    def next_version(self, feature: str, key: str = "") -> tuple[int, int]:
        """``(epoch, version)`` of :meth:`next_rank`."""
        return split_rank(self.next_rank(feature, key))

    def ack(self, hash_: bytes, stamp: float | None = None) -> Row:
        """Basestation only: record that row ``hash_`` reached the operator."""
        if self.node_id != self.basestation:
            raise Rejected(f"only the basestation ({self.basestation!r}) may set Ack; "
                           f"this is {self.node_id!r}")
        with self._lock:
            if hash_ not in self._raw:
                raise Rejected(f"cannot ack unknown row {hash_.hex()}")
            existing = self._versions.get((self.node_id, ACK_FEATURE, hash_.hex()))
            if existing:
                return self.get(existing[min(existing)])
            epoch, version = self.next_version(ACK_FEATURE, hash_.hex())
            row = make_row(self.node_id, ACK_FEATURE, hash_.hex(), version, DataType.ACK, 255,
                           time.time() if stamp is None else stamp, hash_, ack=True, signer=self.signer,
                           epoch=epoch)
            self._commit([row])
        return row

    def check(self, row: Row, source: str | None) -> bool:
        """Raise :class:`Rejected` if ``row`` may not enter; False if we already have it."""
        try:
            check_rules(row, self.basestation)
        except RowError as e:
            raise Rejected(str(e)) from None
        have = self._raw.get(row.hash)
        if have is not None:
            if have != encode(row):
                raise Rejected(f"hash {row.hex} already stored with other content (collision or forgery)")
            return False
        if source is not None:
            # a row of our own table from a peer: one we lost (quarantined) or one we signed (an earlier
            # incarnation's, a wiped disk); authenticate checks that signature
            if (row.table == self.node_id and row.hash not in self._quarantined
                    and not (row.signature and self.verifier.knows(self.node_id))):
                raise Rejected(f"{source!r} sent a row of our own table {row.table!r} that we never wrote")
            self.authenticate(row, source)
        other = self._versions.get(row.identity, {}).get(row.rank)
        if other is not None:
            raise Rejected(f"{row.table}/{row.feature}/{row.key} v{row.version} (epoch {row.epoch}) already "
                           f"stored with another hash ({other.hex()} vs {row.hex})")
        return True

    def authenticate(self, row: Row, source: str) -> None:
        """Raise :class:`Rejected` unless ``row``, sent by peer ``source``, is its table owner's."""
        if row.signature and self.verifier.knows(row.table):
            if not self.verifier.verify(row.table, row.signature, row.signed_body()):
                raise Rejected(f"{row.table}/{row.feature}/{row.key} v{row.version} from {source!r}: its "
                               f"signature is not by {row.table!r} (forged or damaged)")
            return
        if source == row.table or not self.verifier or row.hash in self._quarantined:
            return  # the owner itself on its authenticated channel; a keyring without signing keys
        why = "unsigned" if not row.signature else "signed with a key not in our keyring"
        raise Rejected(f"{row.table}/{row.feature}/{row.key} v{row.version}: {source!r} relayed a row of "
                       f"{row.table!r} {why}; only rows their owner signed travel through a third node")

    def insert(self, rows: Iterable[Row], source: str | None = None,
               progress: tuple[str, int] | None = None) -> tuple[int, list[tuple[Row, str]]]:
        """Insert verified rows from ``source`` (a peer) in one transaction.

        Returns (rows new to us, [(row, reason) rejected]). Rejections are
        logged; the other rows are still stored. ``progress=(peer, since_seq)``
        stores a sync cursor in the same transaction.

        Rows pulled from a peer (``source`` given) commit without waiting for
        fsync: a crash of this process loses nothing (WAL), a power cut may
        lose the last pulled rows together with their cursor, and the next
        sync fetches them again. Our own rows (``put``) are always fsynced.
        """
        new: list[Row] = []
        rejected: list[tuple[Row, str]] = []
        with self._lock:
            seen: set[bytes] = set()
            for row in rows:
                if row.hash in seen:
                    continue
                try:
                    if self.check(row, source):
                        new.append(row)
                        seen.add(row.hash)
                        # a later row in this batch may conflict with this one
                        self._versions.setdefault(row.identity, {}).setdefault(row.rank, row.hash)
                except Rejected as e:
                    rejected.append((row, str(e)))
                    log.warning("%s: rejected row %s from %s: %s", self.node_id, row.hex, source, e)
            for row in new:  # undo the provisional version claims; _commit indexes for real
                v = self._versions[row.identity]
                if v.get(row.rank) == row.hash:
                    del v[row.rank]
            self._commit(new, progress, durable=source is None)
        return len(new), rejected

    def _commit(self, rows: list[Row], progress: tuple[str, int] | None = None, durable: bool = True) -> None:
        if not rows and progress is None:
            return
        if self.read_only:
            raise UserError(f"{self.path}: opened read-only; nothing written")
        raws = [encode(r) for r in rows]
        first = max(self._seq, self.epoch << 32) + 1  # an incarnation numbers above the ones before it
        seqs = range(first, first + len(rows))
        cur = self._sql.cursor()
        mode = self._sync_mode if durable else "NORMAL"
        if mode != self._mode_now:
            cur.execute(f"PRAGMA synchronous={mode}")
            self._mode_now = mode
        cur.execute("BEGIN IMMEDIATE")
        try:
            cur.executemany("INSERT INTO rows VALUES (?,?,?,?,?,?,?,?)",
                            [(s, r.hash, r.table, r.feature, r.key, r.rank, r.priority, raw)
                             for s, r, raw in zip(seqs, rows, raws, strict=True)])
            if progress is not None:
                cur.execute("INSERT OR REPLACE INTO peers VALUES (?, ?)", progress)
            cur.execute("COMMIT")
        except BaseException:
            cur.execute("ROLLBACK")
            raise
        for s, r, raw in zip(seqs, rows, raws, strict=True):
            self._index(r, raw, s)
            self._quarantined.discard(r.hash)

    # ---------------------------------------------------------------- reading
    def get(self, hash_: bytes) -> Row | None:
        raw = self._raw.get(hash_)
        return decode(raw) if raw is not None else None

    def raw(self, hash_: bytes) -> bytes | None:
        return self._raw.get(hash_)

    def has(self, hash_: bytes) -> bool:
        return hash_ in self._raw

    def __len__(self) -> int:
        return len(self._raw)

    def __contains__(self, hash_: bytes) -> bool:
        return hash_ in self._raw

    @property
    def max_seq(self) -> int:
        return self._seq

    def seq(self, hash_: bytes) -> int:
        return self._meta[hash_][5]

    def cursor(self, hash_: bytes) -> tuple[int, int]:
        """``(priority, seq)``: where a row stands in the sync order."""
        m = self._meta[hash_]
        return m[4], m[5]

    def head(self, table: str, feature: str, key: str = "") -> int:
        """Rank (``epoch << 32 | version``) of the newest version of an identity, 0 if none."""
        v = self._versions.get((table, feature, key))
        return max(v) if v else 0

    def latest(self, table: str, feature: str, key: str = "") -> Row | None:
        v = self._versions.get((table, feature, key))
        return self.get(v[max(v)]) if v else None

    def versions(self, table: str, feature: str, key: str = "") -> list[Row]:
        v = self._versions.get((table, feature, key), {})
        return [self.get(v[n]) for n in sorted(v)]

    def is_acked(self, hash_: bytes) -> bool:
        return hash_ in self._acked

    def tables(self) -> list[str]:
        return sorted(self._tables)

    def hashes(self) -> set[bytes]:
        return set(self._raw)

    def fingerprint(self) -> str:
        """One hash over every row held (their content hashes, sorted): stores holding the same rows
        have the same fingerprint, whatever order the rows came in."""
        with self._lock:
            return hashlib.blake2b(b"".join(sorted(self._raw)), digest_size=16).hexdigest()

    def list(self, table: str | None = None, feature: str | None = None,
             latest_only: bool = False) -> list[Row]:
        """Rows in sync order (priority high first, then oldest first), optionally filtered."""
        with self._lock:
            order = [h for p in range(255, -1, -1) for _, h in self._by_prio[p]]
            out = []
            for h in order:
                t, f, k, ver, _, _ = self._meta[h]
                if (table is None or t == table) and (feature is None or f == feature):
                    if latest_only and ver != max(self._versions[(t, f, k)]):
                        continue
                    out.append(h)
        return [self.get(h) for h in out]

    def hash_page(self, since: int, until: int, after: tuple[int, int] | None, limit: int,
                  one_priority: bool = False) -> tuple[list[bytes], tuple[int, int] | None]:
        """Hashes with ``since < seq <= until`` in sync order, after cursor ``(priority, seq)``.

        Returns (hashes, cursor of the last one or None when the listing is complete).
        ``one_priority``: a page holds one priority only, so its cursor names the priority of every
        hash in it (a client pulling several windows at once picks the most important one).
        """
        out: list[bytes] = []
        last: tuple[int, int] | None = None
        with self._lock:
            top = 255 if after is None else after[0]
            for p in range(top, -1, -1):
                lane = self._by_prio[p]
                lo = since if after is None or p != after[0] else max(since, after[1])
                i = bisect.bisect_right(lane, (lo, b"\xff" * HASH_BYTES))
                if one_priority and out and i < len(lane) and lane[i][0] <= until:
                    return out, last  # more, at a lower priority: the next page
                while i < len(lane) and lane[i][0] <= until:
                    if len(out) == limit:
                        return out, last
                    out.append(lane[i][1])
                    last = (p, lane[i][0])
                    i += 1
        return out, None

    # ---------------------------------------------------------------- sync cursors
    def peer_since(self, peer: str) -> int:
        r = self._sql.execute("SELECT since_seq FROM peers WHERE peer=?", (peer,)).fetchone()
        return r[0] if r else 0

    def close(self) -> None:
        with self._lock:
            if self._sql is not None:
                self._sql.close()
            if self._holder is not None:
                self._holder.close()  # and with it the lock
                self._holder = None
