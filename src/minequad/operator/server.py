"""The robot's end of the operator link: one thread serving every TCP client with a selector.

The server reads frames, checks the envelope, authenticates, and hands each valid request to the
``dispatch`` callback (the node queues it for its tick, or runs a launch-manager command); replies and
telemetry go back through per-client output buffers, so a slow or stalled client never blocks the
robot: its telemetry is skipped while its buffer is full, and it is dropped if even replies pile up.
A malformed or oversized frame gets an error reply and the connection keeps serving; an unexpected
error while handling one connection closes that connection only. Should the thread itself die, it
closes the listening port (so a launch manager's port check fails and restarts the process) and
:attr:`LinkServer.alive` turns false (the node's watchdog serves the port again at once).

Clients that have not authenticated yet cannot starve those that have: at most
``max_preauth_per_host`` of them per address (a new one replaces that address's oldest), and when
every slot is taken a new connection replaces the oldest pending handshake of the address holding
most of them; only authenticated clients beyond ``max_clients`` are refused.
"""

from __future__ import annotations

import hmac
import logging
import selectors
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from minequad.operator import protocol as pr
from minequad.operator.config import OperatorConfig

log = logging.getLogger(__name__)


@dataclass
class Request:
    client: int
    id: Any
    cmd: str
    args: dict
    received: float = field(default_factory=time.monotonic)


@dataclass
class _Client:
    cid: int
    sock: socket.socket
    addr: str
    challenge: str
    authed: bool
    connected_at: float
    inbuf: bytearray = field(default_factory=bytearray)
    discarding: bool = False  # inside an oversized frame: drop bytes up to the next newline
    out: bytearray = field(default_factory=bytearray)
    sealer: pr.Sealer | None = None
    rate_hz: float = 0.0
    next_due: float | None = None
    closing: bool = False
    auth_failures: int = 0

    @property
    def host(self) -> str:
        return self.addr.rpartition(":")[0]


def parse_endpoint(text: str) -> tuple[str, int]:
    """ "host:port" -> (host, port); a bad one is a ValueError naming it."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"endpoint {text!r}: expected host:port, e.g. 127.0.0.1:7300")
    return host.strip("[]"), int(port)


class LinkServer:
    def __init__(
        self,
        cfg: OperatorConfig,
        robot: str,
        token: bytes | None,
        dispatch: Callable[[Request], None],
        admit: Callable[[], bool] = lambda: True,
    ) -> None:
        self.cfg, self.robot, self.token, self.dispatch = cfg, robot, token, dispatch
        self.admit = admit  # False while the (simulated) radio is down: requests are lost
        host, port = parse_endpoint(cfg.bind)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(16)
        self.sock.setblocking(False)
        self.address = self.sock.getsockname()[:2]
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.sock, selectors.EVENT_READ, None)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._clients: dict[int, _Client] = {}
        self._lock = threading.Lock()
        self._next_cid = 1
        self._stop = threading.Event()
        self.counters = {
            "accepted": 0,
            "requests": 0,
            "errors": 0,
            "auth_failures": 0,
            "telemetry": 0,
            "telemetry_skipped": 0,
            "dropped_clients": 0,
            "dropped_no_link": 0,
            "handler_errors": 0,
            "preauth_evicted": 0,
        }
        self.failure: str | None = None  # why the serving thread died, if it did
        self._thread = threading.Thread(target=self._serve, name=f"operator-{robot}", daemon=True)
        self._thread.start()

    @property
    def endpoint(self) -> str:
        host, port = self.address
        return f"{host}:{port}"

    # ------------------------------------------------------------------ called from other threads
    def send_reply(
        self, req: Request, result: dict | None = None, error: pr.ProtocolError | None = None
    ) -> None:
        if error is not None:
            self.counters["errors"] += 1
        self._enqueue(req.client, pr.reply(req.id, result, error), reply=True)

    def push_telemetry(self, data: dict, now: float, seq: int, slack: float = 1e-9) -> int:
        """Send ``data`` to each subscribed client whose rate (in node time ``now``) makes it due.

        ``slack`` (half the node's tick period) lets a tick slightly early for a slot take it: on a wall
        clock ticks jitter around their grid, and a strict comparison would drop every jittered slot."""
        frame = {"type": "telemetry", "v": pr.VERSION, "seq": seq, "data": data}
        sent = 0
        with self._lock:
            due = []
            for c in self._clients.values():
                if c.rate_hz <= 0 or not c.authed or c.closing:
                    continue
                if c.next_due is None or now >= c.next_due - slack:
                    # Next slot on the rate's grid; after a gap (link down) start again from now.
                    period = 1.0 / c.rate_hz
                    c.next_due = (
                        now + period
                        if c.next_due is None or now - c.next_due > period
                        else c.next_due + period
                    )
                    due.append(c.cid)
        for cid in due:
            sent += self._enqueue(cid, frame, reply=False)
        return sent

    def _enqueue(self, cid: int, obj: dict, reply: bool) -> bool:
        with self._lock:
            c = self._clients.get(cid)
            if c is None or c.closing:
                return False
            if not reply and len(c.out) > self.cfg.max_outbuf_bytes:
                self.counters["telemetry_skipped"] += 1
                return False
            if c.sealer is not None:
                obj = c.sealer.seal(obj)
            c.out += pr.encode(obj)
            if reply and len(c.out) > 4 * self.cfg.max_outbuf_bytes:
                log.warning("operator: client %s is not reading; dropping it", c.addr)
                self.counters["dropped_clients"] += 1
                c.closing = True
            if not reply:
                self.counters["telemetry"] += 1
        self._wake()
        return True

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except (BlockingIOError, OSError):
            pass  # the selector is already due to wake (buffer full) or we are closing

    @property
    def alive(self) -> bool:
        """The serving thread runs (False after :meth:`close` too)."""
        return self._thread.is_alive() and not self._stop.is_set()

    def clients(self) -> int:
        with self._lock:
            return sum(1 for c in self._clients.values() if c.authed)

    def close(self) -> None:
        self._stop.set()
        self._wake()
        self._thread.join(timeout=5)
        for c in list(self._clients.values()):
            c.sock.close()
        self._clients.clear()
        self._sel.close()
        self.sock.close()
        self._wake_r.close()
        self._wake_w.close()

    # ------------------------------------------------------------------ the server thread
    def _serve(self) -> None:
        try:
            while not self._stop.is_set():
                for key, events in self._sel.select(timeout=0.25):
                    if key.data is None:
                        self._accept()
                    elif key.data == "wake":
                        try:
                            while self._wake_r.recv(4096):
                                pass
                        except BlockingIOError:
                            pass
                    else:
                        self._service(key.data, events)
                self._housekeeping()
        except BaseException as e:
            self.failure = f"{type(e).__name__}: {e}"
            log.critical("operator: the link's server thread died (%s); closing port %s", self.failure,
                         self.endpoint)
        finally:
            if not self._stop.is_set():  # died: refuse connections rather than hold them unanswered
                for c in list(self._clients.values()):
                    self._drop(c)
                try:
                    self._sel.unregister(self.sock)
                except (KeyError, ValueError):
                    pass
                self.sock.close()

    def _service(self, c: _Client, events: int) -> None:
        if c.cid not in self._clients:  # dropped earlier in this select batch
            return
        try:
            if events & selectors.EVENT_READ:
                self._read(c)
            if events & selectors.EVENT_WRITE and c.cid in self._clients:
                self._write(c)
        except Exception:  # a bug met by one client's frames costs that client its connection, no more
            self.counters["handler_errors"] += 1
            log.exception("operator: error serving %s; closing its connection", c.addr)
            self._drop(c)

    def _accept(self) -> None:
        try:
            sock, addr = self.sock.accept()
        except (BlockingIOError, OSError):
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = f"{addr[0]}:{addr[1]}"
        if self.token is not None:
            mine = self._pending_handshakes(addr[0])
            if len(mine) >= self.cfg.max_preauth_per_host:
                self._evict(mine[0])
        if len(self._clients) >= self.cfg.max_clients:
            self._drop_hung_up()
        if len(self._clients) >= self.cfg.max_clients and self.token is not None:
            pending = self._pending_handshakes()
            if pending:  # a handshake never keeps an authenticated client's slot
                hosts = [c.host for c in pending]
                worst = max(hosts, key=hosts.count)
                self._evict(next(c for c in pending if c.host == worst))
        if len(self._clients) >= self.cfg.max_clients:
            err = pr.reply(None, error=pr.ProtocolError("busy", f"at most {self.cfg.max_clients} clients"))
            try:
                sock.send(pr.encode(err))
            except OSError:
                pass
            sock.close()
            return
        c = _Client(
            self._next_cid,
            sock,
            peer,
            pr.new_nonce(),
            authed=self.token is None,
            connected_at=time.monotonic(),
        )
        self._next_cid += 1
        with self._lock:
            self._clients[c.cid] = c
            c.out += pr.encode(
                {
                    "type": "hello",
                    "v": pr.VERSION,
                    "robot": self.robot,
                    "auth": pr.AUTH_NONE if self.token is None else pr.AUTH_HMAC,
                    "challenge": c.challenge,
                    "commands": list(pr.COMMANDS),
                }
            )
        self._sel.register(sock, selectors.EVENT_READ | selectors.EVENT_WRITE, c)
        self.counters["accepted"] += 1

    def _read(self, c: _Client) -> None:
        try:
            data = c.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(c)
            return
        c.inbuf += data
        limit = self.cfg.max_frame_bytes
        while not c.closing:
            nl = c.inbuf.find(b"\n")
            if c.discarding:
                if nl < 0:
                    c.inbuf.clear()
                    return
                del c.inbuf[: nl + 1]
                c.discarding = False
                continue
            if nl < 0:
                if len(c.inbuf) > limit:
                    c.inbuf.clear()
                    c.discarding = True
                    self._error(c, None, pr.ProtocolError("frame_too_large", f"frame over {limit} bytes"))
                return
            line = bytes(c.inbuf[:nl])
            del c.inbuf[: nl + 1]
            if len(line) > limit:
                self._error(c, None, pr.ProtocolError("frame_too_large", f"frame over {limit} bytes"))
                continue
            if line.strip():
                self._frame(c, line)

    def _frame(self, c: _Client, line: bytes) -> None:
        rid = None
        try:
            obj = pr.decode(line)
            if c.sealer is not None:
                try:
                    obj = c.sealer.open(obj)
                except pr.ProtocolError as e:
                    self.counters["auth_failures"] += 1
                    log.warning("operator: %s from %s; closing", e.message, c.addr)
                    self._error(c, obj.get("id"), e)
                    c.closing = True
                    return
            if not self.admit():
                self.counters["dropped_no_link"] += 1
                return
            rid = obj.get("id")
            rid, cmd, args = pr.check_envelope(obj)
            args = pr.check_args(cmd, args)
        except pr.ProtocolError as e:
            self._error(c, rid if isinstance(rid, int | str) and not isinstance(rid, bool) else None, e)
            return
        self.counters["requests"] += 1
        if cmd == "auth":
            self._auth(c, rid, args)
        elif not c.authed:
            self._error(c, rid, pr.ProtocolError("unauthenticated", "authenticate first (auth)", "cmd"))
        elif cmd == "ping":
            self._enqueue(c.cid, pr.reply(rid, {"robot": self.robot, "t": time.time()}), reply=True)
        elif cmd == "subscribe":
            with self._lock:
                c.rate_hz = min(args["rate_hz"], self.cfg.telemetry_max_hz)
                c.next_due = None
            self._enqueue(c.cid, pr.reply(rid, {"rate_hz": c.rate_hz}), reply=True)
        else:
            self.dispatch(Request(c.cid, rid, cmd, args))

    def _auth(self, c: _Client, rid: Any, args: dict) -> None:
        if self.token is None:
            self._enqueue(c.cid, pr.reply(rid, {"auth": pr.AUTH_NONE}), reply=True)
            return
        if c.authed:
            self._error(c, rid, pr.ProtocolError("bad_request", "already authenticated", "cmd"))
            return
        want = pr.proof(self.token, "client", c.challenge, args["nonce"])
        if not hmac.compare_digest(want, args["mac"]):
            self.counters["auth_failures"] += 1
            c.auth_failures += 1
            log.warning("operator: bad token from %s", c.addr)
            self._error(c, rid, pr.ProtocolError("auth_failed", "wrong token", "args.mac"))
            c.closing = True  # one try per connection (and per fresh challenge)
            return
        server_mac = pr.proof(self.token, "server", c.challenge, args["nonce"])
        with self._lock:
            c.out += pr.encode(pr.reply(rid, {"auth": pr.AUTH_HMAC, "mac": server_mac}))
            c.sealer = pr.Sealer(self.token, c.challenge, args["nonce"], "server")
            c.authed = True
        self._wake()

    def _error(self, c: _Client, rid: Any, e: pr.ProtocolError) -> None:
        self.counters["errors"] += 1
        log.info("operator: %s: %s: %s", c.addr, e.code, e.message)
        self._enqueue(c.cid, pr.reply(rid, error=e), reply=True)

    def _write(self, c: _Client) -> None:
        with self._lock:
            data = bytes(c.out)
        if data:
            try:
                n = c.sock.send(data)
            except BlockingIOError:
                n = 0
            except OSError:
                self._drop(c)
                return
            with self._lock:
                del c.out[:n]

    def _housekeeping(self) -> None:
        now = time.monotonic()
        for c in list(self._clients.values()):
            with self._lock:
                pending = bool(c.out)
            if pending:
                self._write(c)
                if c.cid not in self._clients:
                    continue
                with self._lock:
                    pending = bool(c.out)
            if c.closing and not pending:
                self._drop(c)
                continue
            if not c.authed and now - c.connected_at > self.cfg.auth_timeout_s:
                log.info("operator: %s did not authenticate in time", c.addr)
                self._drop(c)
                continue
            try:
                self._sel.modify(c.sock, selectors.EVENT_READ | (selectors.EVENT_WRITE if pending else 0), c)
            except (KeyError, ValueError, OSError):
                self._drop(c)

    def _pending_handshakes(self, host: str | None = None) -> list[_Client]:
        """Unauthenticated clients (of ``host``), oldest first."""
        pending = (c for c in self._clients.values() if not c.authed and host in (None, c.host))
        return sorted(pending, key=lambda c: c.connected_at)

    def _evict(self, c: _Client) -> None:
        self.counters["preauth_evicted"] += 1
        log.info("operator: %s made room for a new connection before authenticating; closed", c.addr)
        self._drop(c)

    def _drop_hung_up(self) -> None:
        """Drop the clients whose peer has closed: their EOF may come later in the same select batch as
        a new connection, which must not be refused for a slot that is already free."""
        for c in list(self._clients.values()):
            try:
                gone = c.sock.recv(1, socket.MSG_PEEK) == b""
            except (BlockingIOError, InterruptedError):
                gone = False
            except OSError:
                gone = True
            if gone:
                self._drop(c)

    def _drop(self, c: _Client) -> None:
        with self._lock:
            self._clients.pop(c.cid, None)
        try:
            self._sel.unregister(c.sock)
        except (KeyError, ValueError):
            pass
        c.sock.close()
