"""The operator link's wire protocol, version 1: newline-delimited JSON over TCP.

Frames are UTF-8 JSON objects, one per line, at most ``max_frame_bytes`` each.

- On connect the robot sends ``{"type": "hello", "v": 1, "robot": ..., "auth": "hmac-sha256" | "none",
  "challenge": HEX}``.
- A request is ``{"v": 1, "id": INT|STR, "cmd": NAME, "args": {...}}``. Every request gets exactly one
  reply, ``{"type": "reply", "v": 1, "id": ..., "ok": true, "result": {...}}`` or ``{..., "ok": false,
  "error": {"code": ..., "message": ..., "field": ...}}``; a frame that cannot be read gets a reply
  with ``"id": null``.
- Telemetry is pushed to subscribed clients: ``{"type": "telemetry", "v": 1, "seq": N, "data": {...}}``.

Authentication (the robots sit on an open mesh): with a shared token the client answers the hello's
random challenge with ``auth {"nonce": HEX, "mac": HMAC(token, "client" | challenge | nonce)}`` and the
reply carries ``HMAC(token, "server" | challenge | nonce)``, so each side proves it holds the token.
From then on every frame in both directions carries ``"mac"``: HMAC-SHA256 under a session key
(``HMAC(token, "session" | challenge | nonce)``) over the direction, a per-direction frame counter and
the frame's canonical JSON (sorted keys, no spaces). A forged, altered, replayed or reordered frame
fails the check and the connection is closed. Frames are not encrypted: telemetry and commands are
not secret, only who may send them.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import re
from typing import Any

VERSION = 1
AUTH_HMAC = "hmac-sha256"
AUTH_NONE = "none"

# Commands applied to the state machine at the node's tick (paper Sec. III-A).
MISSION_COMMANDS = (
    "status",
    "go",
    "stop",
    "estop",
    "resume",
    "set_time_limit",
    "set_turns",
    "return_to_base",
)
# Commands forwarded to the launch manager (paper Sec. II-B).
LAUNCH_COMMANDS = ("subsystems", "subsystem_start", "subsystem_stop", "subsystem_restart")
# Answered by the link itself.
LINK_COMMANDS = ("auth", "ping", "subscribe")
COMMANDS = MISSION_COMMANDS + LAUNCH_COMMANDS + LINK_COMMANDS

TURN_WORDS = {"L": "L", "R": "R", "LEFT": "L", "RIGHT": "R"}
MAX_TURNS = 64
MAX_ID_CHARS = 64
# No request nests deeper than a few levels; a bound keeps a hostile frame (tens of thousands of "[")
# from driving the JSON parser into a RecursionError.
MAX_DEPTH = 16
_STRING_OR_BRACKET = re.compile(rb'"(?:[^"\\]|\\.)*"|[\[\]{}]')


class ProtocolError(Exception):
    """A request the link refuses: ``code`` (bad_frame, bad_request, ...), the offending ``field``."""

    def __init__(self, code: str, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.code, self.message, self.field = code, message, field

    def as_dict(self) -> dict:
        return {"code": self.code, "message": self.message, "field": self.field}


def canonical(obj: dict) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def encode(obj: dict) -> bytes:
    return canonical(obj) + b"\n"


def decode(line: bytes) -> dict:
    """One frame (without its newline) -> a JSON object, or ProtocolError("bad_frame")."""
    if _too_deep(line):
        raise ProtocolError("bad_frame", f"frame nests deeper than {MAX_DEPTH} levels")
    try:
        obj = json.loads(line.decode("utf-8"), parse_constant=_no_constant)
    except UnicodeDecodeError:
        raise ProtocolError("bad_frame", "frame is not UTF-8") from None
    except ValueError as e:
        raise ProtocolError("bad_frame", f"frame is not JSON: {e}") from None
    except RecursionError:  # the bound above should make this unreachable
        raise ProtocolError("bad_frame", "frame nests too deep") from None
    if not isinstance(obj, dict):
        raise ProtocolError("bad_frame", f"frame is a JSON {type(obj).__name__}, not an object")
    return obj


def _too_deep(line: bytes) -> bool:
    if line.count(b"[") + line.count(b"{") <= MAX_DEPTH:
        return False
    depth = 0
    for m in _STRING_OR_BRACKET.finditer(line):  # brackets inside strings do not count
        t = m.group()
        if t in (b"[", b"{"):
            depth += 1
            if depth > MAX_DEPTH:
                return True
        elif t in (b"]", b"}"):
            depth -= 1
    return False


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not a number")


# ---------------------------------------------------------------------- authentication
def new_nonce() -> str:
    return os.urandom(16).hex()


def proof(token: bytes, role: str, challenge: str, nonce: str) -> str:
    return hmac.new(token, f"{role}|{challenge}|{nonce}".encode(), hashlib.sha256).hexdigest()


class Sealer:
    """MACs outgoing frames and checks incoming ones under a session key, with frame counters."""

    def __init__(self, token: bytes, challenge: str, nonce: str, role: str) -> None:
        self.key = bytes.fromhex(proof(token, "session", challenge, nonce))
        self.out_dir, self.in_dir = ("c2s", "s2c") if role == "client" else ("s2c", "c2s")
        self.sent = self.received = 0

    def _mac(self, direction: str, seq: int, obj: dict) -> str:
        msg = f"{direction}|{seq}|".encode() + canonical(obj)
        return hmac.new(self.key, msg, hashlib.sha256).hexdigest()

    def seal(self, obj: dict) -> dict:
        mac = self._mac(self.out_dir, self.sent, obj)
        self.sent += 1
        return {**obj, "mac": mac}

    def open(self, obj: dict) -> dict:
        mac = obj.pop("mac", None)
        want = self._mac(self.in_dir, self.received, obj)
        if not isinstance(mac, str) or not hmac.compare_digest(mac, want):
            raise ProtocolError(
                "bad_mac", "frame MAC missing or wrong (forged, altered or replayed frame)", "mac"
            )
        self.received += 1
        return obj


def load_token(token: str | None = None, token_file: str | os.PathLike | None = None) -> bytes | None:
    """The shared secret, from the value or a file (``minequad operator token`` writes one)."""
    from minequad.errors import UserError

    if token is not None and token_file is not None:
        raise UserError("operator: give token or token_file, not both")
    if token_file is not None:
        try:
            token = open(token_file, encoding="utf-8").read().strip()
        except OSError as e:
            raise UserError(
                f"{token_file}: cannot read the operator token: {e.strerror} "
                "(create one with `minequad operator token --out FILE`)"
            ) from None
        where = str(token_file)
    else:
        where = "operator token"
    if token is None:
        return None
    if len(token) < 16:
        raise UserError(f"{where}: token too short ({len(token)} characters; at least 16)")
    return token.encode()


# ---------------------------------------------------------------------- requests
def check_envelope(obj: dict) -> tuple[int | str, str, dict]:
    """(id, cmd, args) of a request frame, or ProtocolError naming the field."""
    if obj.get("v") != VERSION:
        raise ProtocolError(
            "bad_version", f"unsupported protocol version {obj.get('v')!r} (this is {VERSION})", "v"
        )
    rid = obj.get("id")
    too_long = isinstance(rid, str) and len(rid) > MAX_ID_CHARS
    if isinstance(rid, bool) or not isinstance(rid, int | str) or too_long:
        raise ProtocolError(
            "bad_request", f"id must be an integer or a string of at most {MAX_ID_CHARS} characters", "id"
        )
    cmd = obj.get("cmd")
    if cmd not in COMMANDS:
        raise ProtocolError(
            "unknown_command", f"unknown command {cmd!r} (known: {', '.join(COMMANDS)})", "cmd"
        )
    args = obj.get("args", {})
    if not isinstance(args, dict):
        raise ProtocolError("bad_request", "args must be an object", "args")
    extra = set(obj) - {"v", "id", "cmd", "args", "mac"}
    if extra:
        raise ProtocolError("bad_request", f"unknown field {sorted(extra)[0]!r}", sorted(extra)[0])
    return rid, cmd, args


def _seconds(args: dict, key: str, required: bool) -> float | None:
    v = args.get(key)
    if v is None:
        if required:
            raise ProtocolError("bad_request", f"{key} is required", f"args.{key}")
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v <= 0:
        raise ProtocolError(
            "bad_request", f"{key} must be a positive number of seconds, got {v!r}", f"args.{key}"
        )
    return float(v)


def parse_turns(v: Any, field: str = "args.turns") -> list[str]:
    """A turn specification: a list of "L"/"R"/"left"/"right" (any case) -> ["L", "R", ...]."""
    if not isinstance(v, list):
        raise ProtocolError("bad_request", f'turns must be a list such as ["L", "R"], got {v!r}', field)
    if len(v) > MAX_TURNS:
        raise ProtocolError("bad_request", f"at most {MAX_TURNS} turns, got {len(v)}", field)
    out = []
    for i, t in enumerate(v):
        w = TURN_WORDS.get(t.strip().upper()) if isinstance(t, str) else None
        if w is None:
            raise ProtocolError("bad_request", f"turn {t!r} is not L, R, left or right", f"{field}.{i}")
        out.append(w)
    return out


def _only(args: dict, allowed: tuple[str, ...]) -> None:
    for k in args:
        if k not in allowed:
            hint = f" (takes {', '.join(allowed)})" if allowed else " (takes no arguments)"
            raise ProtocolError("bad_request", f"unknown argument {k!r}{hint}", f"args.{k}")


def check_args(cmd: str, args: dict) -> dict:
    """Validated, normalised arguments of ``cmd``."""
    if cmd == "go":
        _only(args, ("time_limit_s", "turns"))
        out: dict[str, Any] = {"time_limit_s": _seconds(args, "time_limit_s", False)}
        out["turns"] = None if args.get("turns") is None else parse_turns(args["turns"])
        return out
    if cmd == "set_time_limit":
        _only(args, ("time_limit_s",))
        return {"time_limit_s": _seconds(args, "time_limit_s", True)}
    if cmd == "set_turns":
        _only(args, ("turns",))
        if "turns" not in args:
            raise ProtocolError("bad_request", "turns is required", "args.turns")
        return {"turns": parse_turns(args["turns"])}
    if cmd in ("subsystem_start", "subsystem_stop", "subsystem_restart"):
        _only(args, ("name",))
        name = args.get("name")
        if not isinstance(name, str) or not name:
            raise ProtocolError("bad_request", "name must be a subsystem name", "args.name")
        return {"name": name}
    if cmd == "subscribe":
        _only(args, ("rate_hz",))
        r = args.get("rate_hz", 1.0)
        if isinstance(r, bool) or not isinstance(r, int | float) or not math.isfinite(r) or r < 0:
            raise ProtocolError(
                "bad_request", f"rate_hz must be a number >= 0 (0 unsubscribes), got {r!r}", "args.rate_hz"
            )
        return {"rate_hz": float(r)}
    if cmd == "auth":
        _only(args, ("nonce", "mac"))
        for k in ("nonce", "mac"):
            v = args.get(k)
            if not isinstance(v, str) or not 16 <= len(v) <= 128:
                raise ProtocolError("bad_request", f"{k} must be a hex string", f"args.{k}")
        return dict(args)
    _only(args, ())
    return {}


def reply(rid: Any, result: dict | None = None, error: ProtocolError | None = None) -> dict:
    if error is not None:
        return {"type": "reply", "v": VERSION, "id": rid, "ok": False, "error": error.as_dict()}
    return {"type": "reply", "v": VERSION, "id": rid, "ok": True, "result": result or {}}
