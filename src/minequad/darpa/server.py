"""The command post's HTTP API (``GET /api/status/``, ``POST /api/artifact_reports/``) on the standard
library's threading HTTP server.

Every answer is JSON with a ``detail`` on errors: 401 bad or missing bearer token, 404 unknown path,
405 wrong method, 413 body over 64 KiB, 422 bad body (``field`` names the culprit), 409 refused
(budget spent or run over, with the SubT ``report_status``), 201 an accepted report. Each request is
handled in its own try block: a malformed one gets an answer and the server keeps serving.
"""

from __future__ import annotations

import hmac
import json
import logging
import math
import socket
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from minequad.darpa import rules
from minequad.darpa.post import CommandPost, Refused

log = logging.getLogger(__name__)

MAX_BODY_BYTES = 64 * 1024
STATUS_PATH = "/api/status/"
REPORTS_PATH = "/api/artifact_reports/"
ROUTES = {STATUS_PATH: "GET", REPORTS_PATH: "POST"}


class BadRequest(Exception):
    def __init__(self, status: int, detail: str, field: str | None = None) -> None:
        super().__init__(detail)
        self.status, self.detail, self.field = status, detail, field


def parse_report(body: bytes) -> tuple[float, float, float, str]:
    """A report body -> (x, y, z, DARPA type); BadRequest(422) naming the field otherwise."""
    try:
        obj = json.loads(body)
    except (ValueError, RecursionError):  # RecursionError: '[' * 32000 nests past the parser's stack
        raise BadRequest(422, "body: not valid JSON", "body") from None
    if not isinstance(obj, dict):
        raise BadRequest(422, "body: expected a JSON object", "body")
    xyz = []
    for k in ("x", "y", "z"):
        if k not in obj:
            raise BadRequest(422, f"{k}: missing", k)
        v = obj[k]
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise BadRequest(422, f"{k}: expected a number, got {type(v).__name__}", k)
        try:
            v = float(v)
        except OverflowError:  # an integer past float range
            v = math.inf
        if not math.isfinite(v):
            raise BadRequest(422, f"{k}: must be finite", k)
        xyz.append(v)
    typ = obj.get("type")
    if typ is None:
        raise BadRequest(422, "type: missing", "type")
    if not isinstance(typ, str) or typ not in rules.OUR_TYPES:  # a list or object is unhashable
        raise BadRequest(422, f"type: unknown artifact type {str(typ)[:40]!r}; expected one of: "
                              + ", ".join(rules.OUR_TYPES), "type")
    return xyz[0], xyz[1], xyz[2], typ


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"  # keep-alive: the client reuses one connection
    default_request_version = "HTTP/1.0"  # an unparsable request line still gets a status line
    timeout = 10  # a client that stalls mid-request loses its thread's socket, not the server
    server: _HTTPServer

    # -- one entry per method; the routing decides between 404, 405 and the handler
    def do_GET(self) -> None:
        self._dispatch("GET")

    def do_POST(self) -> None:
        self._dispatch("POST")

    def do_PUT(self) -> None:
        self._dispatch("PUT")

    def do_PATCH(self) -> None:
        self._dispatch("PATCH")

    def do_DELETE(self) -> None:
        self._dispatch("DELETE")

    def _dispatch(self, method: str) -> None:
        self._unread = True  # the body, if any, is still on the socket
        try:
            path = self.path.split("?", 1)[0]
            path = path if path.endswith("/") else path + "/"  # /api/status and /api/status/ alike
            if path not in ROUTES:
                raise BadRequest(404, f"no such endpoint: {path}")
            if method != ROUTES[path]:
                raise BadRequest(405, f"{path} takes {ROUTES[path]}, not {method}")
            self._authenticate()
            if path == STATUS_PATH:
                self._reply(200, self.server.post.status())
            else:
                x, y, z, typ = parse_report(self._body())
                self._reply(201, self.server.post.submit(x, y, z, typ))
        except BadRequest as e:
            self._drain()
            body = {"detail": e.detail} | ({"field": e.field} if e.field else {})
            self._reply(e.status, body)
        except Refused as e:
            self._reply(e.status, {"detail": e.detail, "report_status": e.report_status})
        except (ConnectionError, TimeoutError):  # the client hung up or stalled: nobody to answer
            log.info("command post: %s went away during %s %s", self.address_string(), method,
                     self.path[:200])
            self.close_connection = True
        except Exception:
            log.exception("command post: %s %s failed", method, self.path[:200])
            self.close_connection = True
            self._reply(500, {"detail": "internal error"})

    def _drain(self) -> None:
        """Consume a body left unread by an early error (404, 405, 401): on a kept-alive connection
        its bytes would otherwise be read as the next request."""
        if not self._unread:
            return
        try:
            n = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            n = MAX_BODY_BYTES + 1
        if 0 < n <= MAX_BODY_BYTES:
            self.rfile.read(n)
        elif n != 0:
            self.close_connection = True

    def _authenticate(self) -> None:
        scheme, _, token = self.headers.get("Authorization", "").partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(
            token.strip().encode("utf-8", "replace"), self.server.token
        ):
            raise BadRequest(401, "missing or wrong bearer token")

    def _body(self) -> bytes:
        try:
            n = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            self.close_connection = True
            raise BadRequest(400, "Content-Length: not a number") from None
        if n > MAX_BODY_BYTES:
            self.close_connection = True  # the body stays unread: this connection cannot go on
            raise BadRequest(413, f"body over {MAX_BODY_BYTES} bytes")
        self._unread = False
        return self.rfile.read(max(n, 0))

    def _reply(self, status: int, obj: dict) -> None:
        data = json.dumps(obj).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        if status == 401:
            self.send_header("WWW-Authenticate", "Bearer")
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        self.wfile.write(data)

    def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
        # The standard library's own errors (bad request line, oversized headers, unknown method)
        # answered in JSON like ours instead of its HTML page.
        self.close_connection = True
        try:
            self._reply(code, {"detail": message or HTTPStatus(code).phrase})
        except OSError:
            pass

    def log_message(self, format: str, *args) -> None:
        log.debug("command post: %s " + format, self.address_string(), *args)


class _HTTPServer(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 128  # the default 5 resets a burst of simultaneous connections

    def __init__(self, address, post: CommandPost, token: str) -> None:
        if ":" in address[0]:
            self.address_family = socket.AF_INET6
        super().__init__(address, _Handler)
        self.post, self.token = post, token.encode()

    def handle_error(self, request, client_address) -> None:  # instead of a traceback on stderr
        log.warning("command post: connection from %s failed", client_address, exc_info=True)


class Server:
    """A running command post; ``close()`` stops it and joins its thread."""

    def __init__(self, httpd: _HTTPServer) -> None:
        self._httpd = httpd
        host, self.port = httpd.server_address[:2]
        self.url = f"http://[{host}]:{self.port}" if ":" in host else f"http://{host}:{self.port}"
        # a short poll: close() waits for serve_forever's next look at its shutdown flag
        self._thread = threading.Thread(target=httpd.serve_forever, args=(0.05,), name="darpa-command-post",
                                        daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join()

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def serve(post: CommandPost, token: str, host: str = "127.0.0.1", port: int = 0) -> Server:
    """Serve ``post`` on ``host:port`` (0: an ephemeral port) in a daemon thread."""
    if not token:
        raise ValueError("an empty token would let anyone report")
    return Server(_HTTPServer((host, port), post, token))
