"""OperatorClient: the basestation's end of one robot's operator link.

Blocking calls (``client.go(time_limit_s=600, turns=["L", "R"])``) return the reply's result or raise
:class:`OperatorError` (the robot refused: ``code``, ``message``, ``field``) or :class:`LinkError` (no
connection, timeout, bad token). :meth:`telemetry` iterates over pushed telemetry.
"""

from __future__ import annotations

import itertools
import queue
import socket
import threading
from collections.abc import Iterator
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Any

from minequad.operator import protocol as pr
from minequad.operator.server import parse_endpoint


class LinkError(ConnectionError):
    """The link failed: cannot connect, no reply in time, authentication or integrity failure."""


class OperatorError(Exception):
    def __init__(self, code: str, message: str, field: str | None = None) -> None:
        super().__init__(f"{message}" + (f" [{field}]" if field else ""))
        self.code, self.message, self.field = code, message, field


class OperatorClient:
    def __init__(
        self,
        endpoint: str,
        token: str | bytes | None = None,
        timeout_s: float = 5.0,
        max_frame_bytes: int = 1 << 22,
    ) -> None:
        self.endpoint, self.timeout_s, self.max_frame_bytes = endpoint, timeout_s, max_frame_bytes
        self.token = token.encode() if isinstance(token, str) else token
        try:
            host, port = parse_endpoint(endpoint)
        except ValueError as e:
            raise LinkError(str(e)) from None
        try:
            self.sock = socket.create_connection((host, port), timeout=timeout_s)
        except OSError as e:
            raise LinkError(f"{endpoint}: cannot connect: {e.strerror or e}") from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._file = self.sock.makefile("rb")
        self._ids = itertools.count(1)
        self._waiting: dict[Any, Future] = {}
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._telemetry: queue.Queue[dict] = queue.Queue(maxsize=1024)
        self._sealer: pr.Sealer | None = None
        self._pending_sealer: pr.Sealer | None = None
        self._closed: str | None = None
        try:
            hello = self._read_frame()
        except (OSError, pr.ProtocolError) as e:
            self.sock.close()
            raise LinkError(f"{endpoint}: no hello from the robot: {e}") from None
        if hello is None or hello.get("type") != "hello":
            self.sock.close()
            err = (hello or {}).get("error", {}).get("message", "not an operator link")
            raise LinkError(f"{endpoint}: {err}")
        if hello.get("v") != pr.VERSION:
            self.sock.close()
            raise LinkError(f"{endpoint}: robot speaks protocol v{hello.get('v')}, this client v{pr.VERSION}")
        self.robot = hello.get("robot", "")
        self.auth = hello.get("auth")
        self._challenge = str(hello.get("challenge", ""))
        self.sock.settimeout(None)
        self._reader = threading.Thread(
            target=self._read_loop, name=f"operator-client-{self.robot}", daemon=True
        )
        self._reader.start()
        if self.auth == pr.AUTH_HMAC:
            self._authenticate(self._challenge)

    def _authenticate(self, challenge: str) -> None:
        if self.token is None:
            self.close()
            raise LinkError(f"{self.endpoint}: robot {self.robot} requires a token (token_file)")
        nonce = pr.new_nonce()
        fut = self._send("auth", {"nonce": nonce, "mac": pr.proof(self.token, "client", challenge, nonce)})
        try:
            res = self._wait(fut, "auth")
        except OperatorError as e:
            self.close()
            raise LinkError(f"{self.endpoint}: authentication refused: {e.message}") from None
        if res.get("mac") != pr.proof(self.token, "server", challenge, nonce):
            self.close()
            raise LinkError(f"{self.endpoint}: the robot did not prove it holds the token")

    # ------------------------------------------------------------------ frames
    def _read_frame(self) -> dict | None:
        line = self._file.readline(self.max_frame_bytes + 1)
        if not line:
            return None
        if len(line) > self.max_frame_bytes:
            raise pr.ProtocolError("frame_too_large", "reply frame too large")
        return pr.decode(line.rstrip(b"\n"))

    def _read_loop(self) -> None:
        why = "connection closed by the robot"
        try:
            while True:
                obj = self._read_frame()
                if obj is None:
                    break
                if self._sealer is not None:
                    obj = self._sealer.open(obj)
                kind = obj.get("type")
                if kind == "telemetry":
                    try:
                        self._telemetry.put_nowait(obj["data"])
                    except queue.Full:  # a consumer that does not read loses the oldest
                        self._telemetry.get_nowait()
                        self._telemetry.put_nowait(obj["data"])
                elif kind == "reply":
                    with self._lock:
                        fut = self._waiting.pop(obj.get("id"), None)
                        if fut is None and obj.get("id") is None and len(self._waiting) == 1:
                            # the robot could not read our frame: it is the one in flight
                            fut = self._waiting.pop(next(iter(self._waiting)))
                    if fut is not None:
                        if obj.get("id") == "auth" and obj.get("ok"):
                            r = obj.get("result", {})
                            self._sealer = self._pending_sealer if r.get("auth") == pr.AUTH_HMAC else None
                        fut.set_result(obj)
        except (OSError, ValueError, pr.ProtocolError) as e:
            why = f"link error: {e}"
        self._fail_all(why)

    def _fail_all(self, why: str) -> None:
        with self._lock:
            self._closed = self._closed or why
            waiting, self._waiting = self._waiting, {}
        for fut in waiting.values():
            if not fut.done():
                fut.set_exception(LinkError(f"{self.endpoint}: {why}"))

    def _send(self, cmd: str, args: dict) -> Future:
        rid = "auth" if cmd == "auth" else next(self._ids)
        fut: Future = Future()
        frame = {"v": pr.VERSION, "id": rid, "cmd": cmd, "args": args}
        with self._lock:
            if self._closed:
                raise LinkError(f"{self.endpoint}: {self._closed}")
            self._waiting[rid] = fut
        with self._send_lock:
            if cmd == "auth":  # sealing starts once the robot accepts this frame
                self._pending_sealer = pr.Sealer(self.token, self._challenge, args["nonce"], "client")
            elif self._sealer is not None:
                frame = self._sealer.seal(frame)
            try:
                self.sock.sendall(pr.encode(frame))
            except OSError as e:
                with self._lock:
                    self._waiting.pop(rid, None)
                raise LinkError(f"{self.endpoint}: send failed: {e}") from None
        return fut

    def _wait(self, fut: Future, cmd: str, timeout: float | None = None) -> dict:
        try:
            rep = fut.result(self.timeout_s if timeout is None else timeout)
        except FutureTimeout:
            raise LinkError(f"{self.endpoint}: no reply to {cmd} within {self.timeout_s:g} s") from None
        if not rep.get("ok"):
            e = rep.get("error") or {}
            raise OperatorError(e.get("code", "error"), e.get("message", "refused"), e.get("field"))
        return rep.get("result", {})

    # ------------------------------------------------------------------ requests
    def request(self, cmd: str, timeout: float | None = None, **args: Any) -> dict:
        """Send one request and wait for its reply's result."""
        return self._wait(self._send(cmd, {k: v for k, v in args.items() if v is not None}), cmd, timeout)

    def submit(self, cmd: str, **args: Any) -> Future:
        """Send without waiting; the Future resolves to the raw reply frame."""
        return self._send(cmd, {k: v for k, v in args.items() if v is not None})

    def ping(self) -> dict:
        return self.request("ping")

    def status(self) -> dict:
        return self.request("status")

    def go(self, time_limit_s: float | None = None, turns: list[str] | None = None) -> dict:
        return self.request("go", time_limit_s=time_limit_s, turns=turns)

    def stop(self) -> dict:
        return self.request("stop")

    def estop(self) -> dict:
        return self.request("estop")

    def resume(self) -> dict:
        return self.request("resume")

    def set_time_limit(self, time_limit_s: float) -> dict:
        return self.request("set_time_limit", time_limit_s=time_limit_s)

    def set_turns(self, turns: list[str]) -> dict:
        return self.request("set_turns", turns=turns)

    def return_to_base(self) -> dict:
        return self.request("return_to_base")

    def subsystems(self) -> list[dict]:
        return self.request("subsystems")["subsystems"]

    def start_subsystem(self, name: str, timeout: float | None = None) -> dict:
        return self.request("subsystem_start", timeout, name=name)["subsystem"]

    def stop_subsystem(self, name: str, timeout: float | None = None) -> dict:
        return self.request("subsystem_stop", timeout, name=name)["subsystem"]

    def restart_subsystem(self, name: str, timeout: float | None = None) -> dict:
        return self.request("subsystem_restart", timeout, name=name)["subsystem"]

    def subscribe(self, rate_hz: float = 1.0) -> float:
        return self.request("subscribe", rate_hz=rate_hz)["rate_hz"]

    # ------------------------------------------------------------------ telemetry
    def next_telemetry(self, timeout: float | None = None) -> dict:
        try:
            return self._telemetry.get(timeout=self.timeout_s if timeout is None else timeout)
        except queue.Empty:
            why = self._closed or f"no telemetry within {self.timeout_s if timeout is None else timeout:g} s"
            raise LinkError(f"{self.endpoint}: {why}") from None

    def poll_telemetry(self) -> list[dict]:
        """Every telemetry frame received and not yet read, oldest first, without waiting."""
        got = []
        while True:
            try:
                got.append(self._telemetry.get_nowait())
            except queue.Empty:
                return got

    @property
    def closed(self) -> str | None:
        """Why the link is closed, or None while it is up."""
        return self._closed

    def telemetry(self, timeout: float | None = None) -> Iterator[dict]:
        """Pushed telemetry, as it comes (subscribe first); ends with LinkError when the link fails."""
        while True:
            yield self.next_telemetry(timeout)

    def close(self) -> None:
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
        self._fail_all("closed")

    def __enter__(self) -> OperatorClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
