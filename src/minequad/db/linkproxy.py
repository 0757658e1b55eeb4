"""A TCP relay between a channel and a server that counts bytes and cuts the link on cue.

It stands where the radio stands: every byte ZeroMQ and CurveZMQ put on the
wire passes through it (TCP/IP headers excepted), so it measures the real
wire overhead; it can throttle to a bandwidth and cut the connection abruptly
(a TCP reset) after a given number of bytes, which is how the tests and the
benchmark inject link losses mid-transfer.
"""

from __future__ import annotations

import selectors
import socket
import struct
import threading
import time


class LinkProxy:
    def __init__(self, upstream: str, bandwidth_bps: float | None = None) -> None:
        host, port = upstream.removeprefix("tcp://").rsplit(":", 1)
        self.upstream = (host, int(port))
        self.bandwidth_bps = bandwidth_bps
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.endpoint = f"tcp://127.0.0.1:{self.listener.getsockname()[1]}"
        self.bytes_up = 0  # client -> server
        self.bytes_down = 0  # server -> client
        self.cuts = 0
        self.up = True  # False: connections are reset as soon as they open
        self._cut_at: list[int] = []  # cumulative byte counts (both directions) at which to cut
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._pairs: dict[socket.socket, socket.socket] = {}
        self._client_side: set[socket.socket] = set()
        self._thread = threading.Thread(target=self._run, name="link-proxy", daemon=True)

    @property
    def bytes_total(self) -> int:
        return self.bytes_up + self.bytes_down

    def cut_at(self, offsets: list[int]) -> None:
        """Cut the live connection when the byte count reaches each of ``offsets``."""
        with self._lock:
            self._cut_at = sorted(o for o in offsets if o > self.bytes_total)

    def set_up(self, up: bool) -> None:
        """Radio out of range (False): live connections are reset and new ones refused."""
        self.up = up

    def cuts_pending(self) -> int:
        return len(self._cut_at)

    def start(self) -> LinkProxy:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()
        for s in list(self._pairs):
            if s in self._pairs:
                self._reset(s)
        self.listener.close()

    def __enter__(self) -> LinkProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @staticmethod
    def _abort(s: socket.socket) -> None:
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # RST, not FIN
        except OSError:
            pass
        s.close()

    def _reset(self, s: socket.socket) -> None:
        other = self._pairs.pop(s, None)
        self._client_side.discard(s)
        if other is not None:
            self._client_side.discard(other)
            self._pairs.pop(other, None)
            self._sel.unregister(other)
            self._abort(other)
        self._sel.unregister(s)
        self._abort(s)

    def _run(self) -> None:
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.listener, selectors.EVENT_READ)
        while not self._stop.is_set():
            if not self.up:
                for s in list(self._pairs):
                    if s in self._pairs:
                        self._reset(s)
            for k, _ in self._sel.select(0.02):
                s = k.fileobj
                if s is self.listener:
                    self._accept()
                elif s in self._pairs:
                    self._forward(s)

    def _accept(self) -> None:
        client, _ = self.listener.accept()
        if not self.up:
            self._abort(client)
            return
        try:
            server = socket.create_connection(self.upstream, timeout=2.0)
        except OSError:
            self._abort(client)
            return
        for s in (client, server):
            s.settimeout(None)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        self._pairs[client], self._pairs[server] = server, client
        self._client_side.add(client)
        self._sel.register(client, selectors.EVENT_READ)
        self._sel.register(server, selectors.EVENT_READ)

    def _forward(self, s: socket.socket) -> None:
        try:
            data = s.recv(1 << 16)
        except OSError:
            data = b""
        if not data or not self.up:
            self._reset(s)
            return
        with self._lock:
            cut = None
            if self._cut_at and self.bytes_total + len(data) >= self._cut_at[0]:
                cut = self._cut_at.pop(0)
                data = data[:cut - self.bytes_total]
                while self._cut_at and self._cut_at[0] <= cut:
                    self._cut_at.pop(0)
            if s in self._client_side:
                self.bytes_up += len(data)
            else:
                self.bytes_down += len(data)
        if self.bandwidth_bps:
            time.sleep(8 * len(data) / self.bandwidth_bps)
        try:
            self._pairs[s].sendall(data)
        except OSError:
            cut = cut if cut is not None else -1
        if cut is not None:
            self.cuts += 1
            self._reset(s)
