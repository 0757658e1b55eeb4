"""The database server: answers sync channels over ZeroMQ REP with CurveZMQ.

Every peer authenticates with its CurveZMQ key; the ZAP handler refuses keys
outside the keyring and names the peer by its node id (the frame's
``User-Id``), which is what the table rules are checked against. Any bad
request (malformed, oversized, unknown command, a broken rule) gets an ERR
reply and a log line, and the server goes on serving.
"""

from __future__ import annotations

import json
import logging
import threading
from collections import defaultdict

import zmq
import zmq.auth.thread

from minequad.db import protocol as P
from minequad.db.config import ServerConfig
from minequad.db.keys import Keyring, NodeKeys
from minequad.db.row import HASH_BYTES, RowError, decode
from minequad.db.store import Database, Rejected

log = logging.getLogger(__name__)


class _KeyringAuthenticator(zmq.auth.thread.ThreadAuthenticator):
    """ZAP: allow the keyring's keys only, and report the node id as User-Id."""

    def __init__(self, context: zmq.Context, keyring: Keyring) -> None:
        super().__init__(context)
        self.keyring = keyring
        self.denied = 0
        auth = self

        class _Provider:
            def callback(self, domain: str, key: bytes) -> bool:
                ok = keyring.node_of(key) is not None
                if not ok:
                    auth.denied += 1
                    log.warning("refused CurveZMQ client with unknown key %s", key.decode())
                return ok

        self.configure_curve_callback("*", _Provider())

    def curve_user_id(self, client_public_key: bytes) -> str:
        from zmq.utils import z85

        return self.keyring.node_of(z85.encode(client_public_key)) or ""


class DatabaseServer:
    """Serve ``db`` to the peers in ``keyring`` on ``cfg.bind`` (a thread)."""

    def __init__(self, db: Database, keys: NodeKeys, keyring: Keyring,
                 cfg: ServerConfig | None = None) -> None:
        self.db, self.keys, self.keyring = db, keys, keyring
        self.cfg = cfg or ServerConfig()
        self.ctx = zmq.Context()
        self.auth = _KeyringAuthenticator(self.ctx, keyring)
        self.auth.start()
        self.sock = self.ctx.socket(zmq.REP)
        self.sock.curve_server = True
        self.sock.curve_publickey = keys.public
        self.sock.curve_secretkey = keys.secret
        # frames up to max_frame_bytes are served, up to twice that they get an ERR reply; libzmq drops
        # the connection of anyone sending more, before a byte of it is buffered
        self.sock.setsockopt(zmq.MAXMSGSIZE, 2 * self.cfg.max_frame_bytes)
        self.sock.linger = 0
        if self.cfg.bind.endswith(":0"):
            port = self.sock.bind_to_random_port(self.cfg.bind.rsplit(":", 1)[0])
            self.endpoint = f"{self.cfg.bind.rsplit(':', 1)[0]}:{port}"
        else:
            self.sock.bind(self.cfg.bind)
            self.endpoint = self.cfg.bind
        self.stats: dict[str, int] = defaultdict(int)
        self._served: dict[str, dict[bytes, int]] = defaultdict(lambda: defaultdict(int))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------- lifecycle
    def start(self) -> DatabaseServer:
        self._thread = threading.Thread(target=self.serve_forever, name=f"db-server-{self.db.node_id}",
                                        daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        poller = zmq.Poller()
        poller.register(self.sock, zmq.POLLIN)
        while not self._stop.is_set():
            if not poller.poll(100):
                continue
            try:
                first = self.sock.recv(copy=False)  # a Frame: it carries the ZAP User-Id
                peer = first.get("User-Id")
                frames = [first.bytes]
                while self.sock.rcvmore:
                    frames.append(self.sock.recv())
            except zmq.ZMQError as e:
                log.warning("receive failed: %s", e)
                continue
            self.sock.send_multipart(self.handle(peer, frames))

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.sock.close(0)
        self.auth.stop()
        self.ctx.term()

    def __enter__(self) -> DatabaseServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------- requests
    def handle(self, peer: str, frames: list) -> list:
        """One request -> one reply; never raises."""
        self.stats["requests"] += 1
        try:
            if not peer or peer not in self.keyring.by_node:
                raise P.ProtocolError("unauthenticated peer")
            if not frames:
                raise P.ProtocolError("empty request")
            if len(frames) > self.cfg.max_frames:
                raise P.ProtocolError(f"{len(frames)} frames exceed the limit of {self.cfg.max_frames}")
            big = max(len(f) for f in frames)
            if big > self.cfg.max_frame_bytes:
                raise P.ProtocolError(f"frame of {big} bytes exceeds the limit of {self.cfg.max_frame_bytes}")
            cmd = bytes(frames[0][:8])
            args = frames[1:]
            if cmd == P.PING:
                self._nargs(cmd, args, 0)
                return [P.OK, self.db.node_id.encode(), P.U64.pack(self.db.max_seq)]
            if cmd == P.LIST:
                return self._list(args)
            if cmd == P.GET:
                return self._get(peer, args)
            if cmd == P.PUT:
                return self._put(peer, args)
            if cmd == P.HEAD:
                self._nargs(cmd, args, 3)
                t, f, k = (str(a, "utf-8") for a in args)
                newest = self.db.head(t, f, k)
                nxt = self.db.next_rank(f, k) if t == self.db.node_id else newest + 1
                return [P.OK, P.HEAD_REP.pack(newest, nxt)]
            if cmd == P.STAT:
                self._nargs(cmd, args, 0)
                return [P.OK, json.dumps(self.counters()).encode()]
            raise P.ProtocolError(f"unknown command {cmd[:16]!r}")
        except (P.ProtocolError, RowError, UnicodeDecodeError) as e:
            self.stats["errors"] += 1
            log.warning("%s: bad request from %r: %s", self.db.node_id, peer, e)
            return [P.ERR, str(e).encode()]
        except Exception as e:  # a server bug must not take the node off the network
            self.stats["errors"] += 1
            log.exception("%s: request from %r failed", self.db.node_id, peer)
            return [P.ERR, f"internal error: {type(e).__name__}".encode()]

    @staticmethod
    def _nargs(cmd: bytes, args: list, n: int) -> None:
        if len(args) != n:
            raise P.ProtocolError(f"{cmd.decode()} takes {n} frames, got {len(args)}")

    def _list(self, args: list) -> list:
        self._nargs(P.LIST, args, 1)
        if len(args[0]) != P.LIST_REQ.size:
            raise P.ProtocolError(f"LIST frame must be {P.LIST_REQ.size} bytes, got {len(args[0])}")
        since, until, has_after, prio, seq, limit = P.LIST_REQ.unpack(args[0])
        if has_after not in (0, 1) or limit == 0:
            raise P.ProtocolError("LIST: bad cursor flag or zero limit")
        until = until or self.db.max_seq
        if since > until or (has_after and not since < seq <= until):
            raise P.ProtocolError(f"LIST: cursor out of order (since={since}, seq={seq}, until={until})")
        limit = min(limit, self.cfg.max_reply_bytes // HASH_BYTES)
        hashes, last = self.db.hash_page(since, until, (prio, seq) if has_after else None, limit,
                                         one_priority=True)
        # a page holds one priority, named by the cursor of its last hash, also on the last page (a
        # client peeks at the top priority of what is new with limit=1); `more`: the listing goes on
        if last is not None:
            more, (lp, ls) = 1, last
        else:
            more, (lp, ls) = 0, self.db.cursor(hashes[-1]) if hashes else (0, 0)
        return [P.OK, P.LIST_REP.pack(until, more, lp, ls), b"".join(hashes)]

    def _get(self, peer: str, args: list) -> list:
        self._nargs(P.GET, args, 1)
        blob = bytes(args[0])
        if not blob or len(blob) % HASH_BYTES:
            raise P.ProtocolError(f"GET: hash list of {len(blob)} bytes is not a multiple of {HASH_BYTES}")
        out: list = [P.OK]
        size = 0
        served = self._served[peer]
        for i in range(0, len(blob), HASH_BYTES):
            h = blob[i:i + HASH_BYTES]
            raw = self.db.raw(h)
            if raw is None:
                raise P.ProtocolError(f"GET: unknown hash {h.hex()}")
            if len(out) > 1 and size + len(raw) > self.cfg.max_reply_bytes:
                break
            out.append(raw)
            size += len(raw)
            served[h] += 1
        self.stats["rows_served"] += len(out) - 1
        return out

    def _put(self, peer: str, args: list) -> list:
        if not args:
            raise P.ProtocolError("PUT without rows")
        rows = [decode(a, self.cfg.max_frame_bytes) for a in args]
        for r in rows:
            if r.table != peer:
                raise Rejected(f"{peer!r} may write only its own table, not {r.table!r}")
        with self.db._lock:
            for r in rows:
                self.db.check(r, None)  # all or nothing: every rule first, then one transaction
                self.db.authenticate(r, peer)
                if r.ack and not self.db.has(r.data):  # as Database.ack refuses it locally
                    raise Rejected(f"cannot ack unknown row {r.data.hex()}")
            new, rejected = self.db.insert(rows, source=None)
        if rejected:
            raise Rejected(rejected[0][1])
        self.stats["rows_put"] += new
        return [P.OK, P.U32.pack(new)]

    def counters(self) -> dict[str, int]:
        """Requests, errors, rows served and how many of them were sent more than once."""
        c = dict(self.stats)
        c["rows_resent"] = sum(n - 1 for s in self._served.values() for n in s.values() if n > 1)
        c["auth_denied"] = self.auth.denied
        c["rows"] = len(self.db)
        return c
