"""A sync channel: this node pulls one peer's rows over ZeroMQ REQ (paper Fig. 10).

The client drives everything. When its link monitor says the link is good it

1. lists the hashes the server stored since the last completed sync, in
   priority order, one page at a time;
2. requests the rows it lacks in batches, verifies every hash and inserts
   them in one transaction per reply;
3. after the last page, stores the server's ``seq`` it has fully pulled, so
   the next sync lists only what is new.

Requests follow the Lazy Pirate pattern: one persistent REQ connection; if a
reply does not come within ``timeout_s`` (or the socket monitor sees the TCP
connection drop) the socket is closed, recreated and the request sent again,
up to ``retries`` times; then the link counts as down. The position in the
listing and the rows still to fetch live in the channel, so the next sync
resumes exactly where the cut happened: only the one request in flight is
repeated. Every row of every table the peer has is pulled, so a robot relays
another robot's rows to the basestation (and the basestation's acks back).

On a radio link a sync may be given a byte budget (``step(max_bytes)``, from
the link's bandwidth x the time since the last step: :meth:`DatabaseNode.tick`).
The round then stops when the budget is spent and the next step resumes it; a
request starts only while budget is left and its overshoot is owed to the next
step. A round that spans several steps lets rows written since it was listed
go first when they outrank the rows it is at (``preempt``): a new artifact
does not wait behind a keyframe backlog.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass, field

import zmq
from zmq.utils.monitor import parse_monitor_message

from minequad.db import protocol as P
from minequad.db.config import ChannelConfig
from minequad.db.keys import NodeKeys
from minequad.db.link import LinkMonitor
from minequad.db.row import HASH_BYTES, Row, RowError, decode, encode, split_rank
from minequad.db.store import Database

log = logging.getLogger(__name__)


class LinkDown(ConnectionError):
    """No reply after every retry."""


@dataclass
class SyncStats:
    peer: str
    completed: bool = False
    rows_received: int = 0  # rows that arrived in GET replies
    rows_new: int = 0
    rows_rejected: int = 0
    requests: int = 0
    retries: int = 0
    bytes_sent: int = 0  # sum of the frame sizes this channel sent / received (ZMQ and CurveZMQ
    bytes_recv: int = 0  # framing and TCP/IP headers are not included: see LinkProxy for those)
    payload_bytes: int = 0  # sum of the data fields of the new rows
    seconds: float = 0.0
    error: str = ""  # why the sync stopped, if the peer misbehaved
    budget_bytes: float | None = None  # what this sync was allowed to move (None: no limit)
    rejected: list[tuple[str, str]] = field(default_factory=list)  # (hash, reason)


@dataclass
class _Round:
    """Where a sync stands: the listing snapshot, the page cursor, the rows still to fetch."""

    since: int
    until: int = 0
    after: tuple[int, int] | None = None
    listed_all: bool = False
    pending: deque[bytes] = field(default_factory=deque)
    damaged: bool = False  # a row failed its hash: do not advance the cursor past it
    page_prio: int = 0  # the priority of every hash in `pending` (the server's pages hold one)
    hint: int = 255  # before the first page: the highest priority in the window, if known

    @property
    def level(self) -> int:
        """The priority of the rows this round pulls next (at most that, before a LIST)."""
        if self.pending:
            return self.page_prio
        if self.listed_all:
            return 256  # nothing left: close it first, it costs no request
        return self.after[0] if self.after is not None else self.hint


class Channel:
    """Pull ``peer``'s database (at ``endpoint``, CurveZMQ key ``peer_public``) into ``db``."""

    def __init__(self, db: Database, peer: str, endpoint: str, keys: NodeKeys, peer_public: bytes,
                 cfg: ChannelConfig | None = None, monitor: LinkMonitor | None = None,
                 context: zmq.Context | None = None) -> None:
        self.db, self.peer, self.endpoint = db, peer, endpoint
        self.keys, self.peer_public = keys, peer_public
        self.cfg = cfg or ChannelConfig()
        self.monitor = monitor
        self.ctx = context or zmq.Context.instance()
        self.sock: zmq.Socket | None = None
        self.mon: zmq.Socket | None = None
        self._rounds: list[_Round] = []  # unfinished rounds, oldest window first; the last is pulled
        self._done_until = 0  # highest `until` of the finished windows of the rounds in progress
        self._damaged = False
        self._left: float | None = None  # bytes left in this sync's budget (None: no budget)
        self._debt = 0.0  # what the last budgeted sync overshot, <= 0
        # verified rows not yet committed: one transaction per flush, not per reply
        self._buffer: list[Row] = []
        self._buffered: set[bytes] = set()
        self._buffer_bytes = 0
        self.totals = SyncStats(peer)

    # ------------------------------------------------------------- Lazy Pirate
    def _connect(self) -> None:
        s = self.ctx.socket(zmq.REQ)
        s.curve_serverkey = self.peer_public
        s.curve_publickey = self.keys.public
        s.curve_secretkey = self.keys.secret
        s.linger = 0
        s.reconnect_ivl = self.cfg.reconnect_ivl_ms
        # tell the server-side handshake failures apart from silence, and see cuts at once
        self.mon = s.get_monitor_socket(zmq.EVENT_DISCONNECTED | zmq.EVENT_HANDSHAKE_FAILED_AUTH
                                        | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL)
        s.connect(self.endpoint)
        self.sock = s
        self.poller = zmq.Poller()
        self.poller.register(self.sock, zmq.POLLIN)
        self.poller.register(self.mon, zmq.POLLIN)

    def _drop(self) -> None:
        if self.sock is not None:
            self.sock.disable_monitor()
            self.sock.close(0)
            self.sock = None
        if self.mon is not None:
            self.mon.close(0)
            self.mon = None

    def close(self) -> None:
        self._drop()

    def request(self, frames: list[bytes], stats: SyncStats | None = None, timeout_s: float | None = None,
                retries: int | None = None, report: bool = True) -> list[bytes]:
        """Send one request and return the reply's frames after OK; Lazy Pirate retries."""
        stats = stats or self.totals
        size = sum(len(f) for f in frames)
        tries = retries or self.cfg.retries
        for attempt in range(tries):
            if self.sock is None:
                self._connect()
            if attempt:
                stats.retries += 1
            self.sock.send_multipart(frames)
            stats.requests += 1
            stats.bytes_sent += size
            if self._left is not None:
                self._left -= size
            reply = self._await_reply(timeout_s or self.cfg.timeout_s)
            if reply is None:
                self._drop()  # a REQ socket with a lost reply is stuck: close it and open a new one
                continue
            got = sum(len(f) for f in reply)
            stats.bytes_recv += got
            if self._left is not None:
                self._left -= got
            if reply[0] == P.OK:
                return reply[1:]
            if reply[0] == P.ERR and len(reply) == 2:
                raise P.RemoteError(f"{self.peer}: {bytes(reply[1]).decode(errors='replace')}")
            raise P.ProtocolError(f"{self.peer}: malformed reply")
        if report and self.monitor is not None:
            self.monitor.report_failure()
        raise LinkDown(f"{self.peer} at {self.endpoint}: no reply after {tries} tries")

    def _await_reply(self, timeout_s: float) -> list[bytes] | None:
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            events = dict(self.poller.poll(left * 1000))
            if self.sock in events:
                return self.sock.recv_multipart()
            if self.mon in events:
                ev = parse_monitor_message(self.mon.recv_multipart())["event"]
                if ev == zmq.EVENT_HANDSHAKE_FAILED_AUTH:
                    log.warning("%s: %s refused our key", self.db.node_id, self.peer)
                    return None
                if ev == zmq.EVENT_DISCONNECTED:
                    return None  # the connection dropped: whatever was in flight is lost
        return None

    # ------------------------------------------------------------- operations
    def ping(self) -> float:
        """Round-trip time of one PING in seconds (raises LinkDown)."""
        t = time.perf_counter()
        self.request([P.PING])
        return time.perf_counter() - t

    def probe(self, timeout_s: float = 0.25) -> float | None:
        """One PING, one try: its round-trip time, or None (for :class:`HeartbeatMonitor`)."""
        t = time.perf_counter()
        try:
            self.request([P.PING], timeout_s=timeout_s, retries=1, report=False)
        except (LinkDown, P.RemoteError):
            return None
        return time.perf_counter() - t

    def put(self, rows: list[Row]) -> int:
        """Push rows of our own table to the peer (the server checks they are ours)."""
        reply = self.request([P.PUT, *(encode(r) for r in rows)])
        return P.U32.unpack(reply[0])[0]

    def head(self, table: str, feature: str, key: str = "") -> int:
        """The peer's newest rank of an identity (0: none)."""
        return self._head(table, feature, key)[0]

    def next_version(self, table: str, feature: str, key: str = "") -> tuple[int, int]:
        """``(epoch, version)`` the peer's store would write next for an identity of its own table."""
        return split_rank(self._head(table, feature, key)[1])

    def _head(self, table: str, feature: str, key: str) -> tuple[int, int]:
        reply = self.request([P.HEAD, table.encode(), feature.encode(), key.encode()])
        if len(reply) != 1 or len(reply[0]) != P.HEAD_REP.size:
            raise P.ProtocolError(f"{self.peer}: malformed HEAD reply")
        return P.HEAD_REP.unpack(reply[0])

    def step(self, max_bytes: float | None = None) -> SyncStats | None:
        """Sync if the link monitor says the link is good (call periodically), moving at most
        ``max_bytes`` (what the link carries since the last step; None: no limit)."""
        if self.monitor is not None and not self.monitor.good:
            self._debt = 0.0  # the radio idled meanwhile: an overshoot is paid off
            return None
        return self.sync(max_bytes=max_bytes)

    def sync(self, max_seconds: float | None = None, max_bytes: float | None = None) -> SyncStats:
        """Pull everything new; returns with ``completed=False`` when the link went down, or when
        ``max_seconds`` or the byte budget ran out (the next sync resumes where this one stopped).

        The budget counts every frame sent and received (as ``bytes_sent + bytes_recv``). A request
        starts only while budget is left, so one round may overshoot by one request; the overshoot
        is carried as a debt into the next sync's budget, unused budget is not (a radio cannot bank
        airtime). Over any run of syncs the bytes moved are at most the sum of their budgets plus one
        request (with ``batch_rows=1``: one row).
        """
        stats = SyncStats(self.peer)
        t0 = time.perf_counter()
        self._left = None if max_bytes is None else self._debt + float(max_bytes)
        stats.budget_bytes = self._left
        try:
            self._pull(stats, None if max_seconds is None else t0 + max_seconds)
        except LinkDown as e:
            log.info("%s: sync from %s interrupted: %s", self.db.node_id, self.peer, e)
        except (P.RemoteError, P.ProtocolError) as e:
            # a peer that answers nonsense: log it, start the listing afresh next time, keep serving
            log.warning("%s: sync from %s failed: %s", self.db.node_id, self.peer, e)
            stats.error = str(e)
            self._rounds.clear()
            self._damaged = False
            self._drop()
        finally:
            self._flush(stats)
            self._debt = 0.0 if self._left is None else min(self._left, 0.0)
            self._left = None
            stats.seconds = time.perf_counter() - t0
            for k in ("rows_received", "rows_new", "rows_rejected", "requests", "retries", "bytes_sent",
                      "bytes_recv", "payload_bytes"):
                setattr(self.totals, k, getattr(self.totals, k) + getattr(stats, k))
        return stats

    def _may_go_on(self, deadline: float | None) -> bool:
        in_time = deadline is None or time.perf_counter() <= deadline
        return in_time and (self._left is None or self._left > 0)

    def _pull(self, stats: SyncStats, deadline: float | None) -> None:
        if not self._rounds:
            self._rounds.append(_Round(since=self.db.peer_since(self.peer)))
            self._done_until = 0
        elif self.cfg.preempt:
            self._preempt(stats)
        while self._rounds:
            # the windows are contiguous and pages hold one priority: pulling the window whose next
            # rows rank highest (the oldest on a tie) keeps (priority, seq) order across all of them
            i = max(range(len(self._rounds)), key=lambda k: (self._rounds[k].level, -k))
            r = self._rounds[i]
            if not self._skip_held(r) and r.listed_all:
                del self._rounds[i]
                self._done_until = max(self._done_until, r.until)
                self._damaged |= r.damaged
                continue
            if not self._may_go_on(deadline):
                return
            if r.pending:
                self._fetch(r, stats)
            else:
                self._list(r, stats)
        # every window up to `until` is in: remember it, durably, and start afresh next time
        self._flush(stats, None if self._damaged else (self.peer, self._done_until))
        self._damaged = False
        stats.completed = True

    def _preempt(self, stats: SyncStats) -> None:
        """A round left unfinished (budget, time, cut): if the peer wrote rows since its newest window
        was listed that outrank what is pulled next, open a window for them, so they go first."""
        newest = self._rounds[-1]
        if not newest.until or not self._may_go_on(None):
            return
        req = P.LIST_REQ.pack(newest.until, 0, 0, 0, 0, 1)
        try:
            reply = self.request([P.LIST, req], stats)
        except P.RemoteError:
            return  # e.g. the peer's numbering restarted: the round itself will find out
        if len(reply) != 2 or len(reply[0]) != P.LIST_REP.size or len(reply[1]) % HASH_BYTES:
            raise P.ProtocolError(f"{self.peer}: malformed LIST reply")
        until, _, prio, _ = P.LIST_REP.unpack(reply[0])
        if (reply[1] and until > newest.until and prio > max(r.level for r in self._rounds)
                and prio >= self.cfg.min_priority):
            self._rounds.append(_Round(since=newest.until, hint=prio))

    def _skip_held(self, r: _Round) -> bool:
        """Drop listed hashes we hold already (pulled through another peer); True if any are left."""
        while r.pending and (r.pending[0] in self.db or r.pending[0] in self._buffered):
            r.pending.popleft()
        return bool(r.pending)

    def _list(self, r: _Round, stats: SyncStats) -> None:
        """The round's next page of hashes (one priority; all of them when they fit the budget)."""
        limit = self.cfg.list_page
        if self._left is not None:  # do not spend a slow link's budget on hashes it cannot fetch yet
            limit = max(1, min(limit, int(self._left // HASH_BYTES)))
        has_after, prio, seq = (1, *r.after) if r.after else (0, 0, 0)
        req = P.LIST_REQ.pack(r.since, r.until, has_after, prio, seq, limit)
        try:
            reply = self.request([P.LIST, req], stats)
        except P.RemoteError as e:
            if r.until or r.since == 0 or "out of order" not in str(e):
                raise
            # the peer holds fewer rows than our cursor says: its database was replaced
            log.warning("%s: %s restarted its numbering (%s); listing from the start",
                        self.db.node_id, self.peer, e)
            r.since = 0
            return
        if len(reply) != 2 or len(reply[0]) != P.LIST_REP.size or len(reply[1]) % HASH_BYTES:
            raise P.ProtocolError(f"{self.peer}: malformed LIST reply")
        head, blob = reply
        until, more, lp, ls = P.LIST_REP.unpack(head)
        r.until = until
        listed = (bytes(blob[i:i + HASH_BYTES]) for i in range(0, len(blob), HASH_BYTES))
        r.pending = deque(h for h in listed if h not in self.db and h not in self._buffered)
        r.page_prio = lp
        r.after = (lp, ls) if more else None
        r.listed_all = not more
        if len(blob) and lp < self.cfg.min_priority:  # below the floor, and so is all that follows
            r.pending.clear()
            r.after, r.listed_all = None, True

    def _fetch(self, r: _Round, stats: SyncStats) -> None:
        batch = [r.pending[i] for i in range(min(self.cfg.batch_rows, len(r.pending)))]
        try:
            reply = self.request([P.GET, b"".join(batch)], stats)
        except P.RemoteError as e:
            # the peer listed rows it cannot send (its store is damaged): skip them, list them again later
            log.warning("%s: %s could not send %d listed rows: %s", self.db.node_id, self.peer, len(batch), e)
            r.damaged = True
            for _ in batch:
                r.pending.popleft()
            return
        if not reply or len(reply) > len(batch):
            raise P.ProtocolError(f"{self.peer}: GET reply with {len(reply)} rows for {len(batch)} asked")
        answered = batch[:len(reply)]  # the server sends a prefix when the reply would grow too big
        rows = []
        for h, raw in zip(answered, reply, strict=False):
            stats.rows_received += 1
            try:
                row = decode(raw)
                if row.hash != h:
                    raise RowError(f"row {row.hex} sent for hash {h.hex()}")
            except RowError as e:
                # damaged in transit (or a lying peer): logged, and listed again next sync
                r.damaged = True
                stats.rows_rejected += 1
                stats.rejected.append((h.hex(), str(e)))
                log.warning("%s: row %s from %s rejected: %s", self.db.node_id, h.hex(), self.peer, e)
                continue
            rows.append(row)
        for row in rows:
            if row.hash not in self.db and row.hash not in self._buffered:
                self._buffer.append(row)
                self._buffered.add(row.hash)
                self._buffer_bytes += len(row.data)
        for _ in answered:
            r.pending.popleft()
        if len(self._buffer) >= self.cfg.flush_rows or self._buffer_bytes >= self.cfg.flush_bytes:
            self._flush(stats)

    def _flush(self, stats: SyncStats, progress: tuple[str, int] | None = None) -> None:
        """Insert the verified rows received so far (one transaction), with the cursor if given."""
        rows, self._buffer, self._buffered, self._buffer_bytes = self._buffer, [], set(), 0
        new, rejected = self.db.insert(rows, source=self.peer, progress=progress)
        bad = {row.hash for row, _ in rejected}
        stats.rows_new += new
        stats.payload_bytes += sum(len(row.data) for row in rows if row.hash not in bad)
        for row, why in rejected:
            stats.rows_rejected += 1
            stats.rejected.append((row.hex, why))
