"""The operator socket's wire format: newline-delimited JSON, version 1.

One request per line, one reply per request, in order::

    {"v": 1, "id": 7, "cmd": "run", "args": {"trajectory": {...}, "controller": "dhp"}}
    {"v": 1, "id": 7, "ok": false, "code": "refused", "message": "...", "data": {}}

``id`` is any JSON string, integer or null chosen by the client and echoed back.  A line is at
most :data:`MAX_LINE_BYTES` bytes including its newline.  Pure functions only (no sockets): the
server (:mod:`daemon.server_process.operator_server`) and the client (:mod:`daemon.cli`) share them, and the tests fuzz
them directly.
"""
from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

VERSION = 1
#: Longest accepted line [bytes], newline included: room for a long trajectory mapping.
MAX_LINE_BYTES = 1 << 20

# Reply codes.  "ok" is success; every other code has ok = false.
OK = "ok"
BAD_JSON = "bad_json"                         # not UTF-8 JSON, or not a JSON object
BAD_REQUEST = "bad_request"                   # well-formed JSON, wrong fields or arguments
UNKNOWN_COMMAND = "unknown_command"
TOO_LARGE = "too_large"                       # the line exceeds MAX_LINE_BYTES
REFUSED = "refused"                           # valid, but not allowed now (state, limits, busy)
INTERNAL = "internal"                         # a daemon-side failure; the daemon keeps running
UNSUPPORTED_VERSION = "unsupported_version"
CODES = (OK, BAD_JSON, BAD_REQUEST, UNKNOWN_COMMAND, TOO_LARGE, REFUSED, INTERNAL, UNSUPPORTED_VERSION)

#: Commands and the argument names each accepts.
COMMANDS: dict[str, frozenset[str]] = {
    "ping": frozenset(),
    "status": frozenset(),
    "runs": frozenset({"limit"}),
    "prune": frozenset({"keep"}),
    "start": frozenset(),
    "stop": frozenset(),
    "home": frozenset(),
    "reset": frozenset(),
    "estop": frozenset(),
    "run": frozenset({"trajectory", "controller"}),
    "commission": frozenset({"joint"}),
}
#: Commands that can set the arm in motion; the server logs the peer uid of each.
MOTION_COMMANDS = frozenset({"start", "home", "run", "commission"})
CONTROLLERS = ("dhp", "pd", "mnn")


class ProtocolError(ValueError):
    """A line that cannot be served; ``code`` is one of :data:`CODES`, ``id`` the request's if known."""

    def __init__(self, code: str, message: str, request_id: Any = None) -> None:
        super().__init__(message)
        self.code, self.message, self.request_id = code, message, request_id

    def __reduce__(self) -> tuple:   # pickle by the constructor's arguments (a worker's error crosses processes)
        return type(self), (self.code, self.message, self.request_id), self.__dict__


@dataclass(frozen=True)
class Request:
    cmd: str
    args: dict[str, Any] = field(default_factory=dict)
    id: Any = None


@dataclass(frozen=True)
class Reply:
    ok: bool
    code: str
    message: str = ""
    data: Any = None
    id: Any = None

    @staticmethod
    def error(code: str, message: str, request_id: Any = None, data: Any = None) -> "Reply":
        return Reply(False, code, message, {} if data is None else data, request_id)


# --------------------------------------------------------------------------- encoding

def encode_request(cmd: str, args: Mapping[str, Any] | None = None, request_id: Any = None) -> bytes:
    """One request line (with its newline).  Raises ProtocolError(too_large) past the limit."""
    return _line({"v": VERSION, "id": request_id, "cmd": cmd, "args": dict(args or {})})


def encode_reply(reply: Reply) -> bytes:
    """One reply line.  Non-finite floats become null; an oversized reply becomes a too_large error."""
    try:
        return _line({"v": VERSION, "id": reply.id, "ok": reply.ok, "code": reply.code,
                      "message": reply.message, "data": reply.data})
    except ProtocolError as exc:
        return _line({"v": VERSION, "id": reply.id, "ok": False, "code": TOO_LARGE,
                      "message": f"the reply is too large to send: {exc.message}", "data": {}})


def _line(obj: dict[str, Any]) -> bytes:
    text = json.dumps(plain_json(obj), allow_nan=False, separators=(",", ":"), ensure_ascii=False)
    data = text.encode("utf-8") + b"\n"
    if len(data) > MAX_LINE_BYTES:
        raise ProtocolError(TOO_LARGE, f"{len(data)} bytes is more than the limit of {MAX_LINE_BYTES} bytes")
    return data


def plain_json(value: Any) -> Any:
    """Make ``value`` JSON-ready: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    if isinstance(value, Mapping):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [plain_json(v) for v in value]
    if hasattr(value, "tolist"):                       # numpy arrays and scalars
        return plain_json(value.tolist())
    return str(value)


# --------------------------------------------------------------------------- decoding

def _parse_object(line: bytes) -> dict[str, Any]:
    if len(line) > MAX_LINE_BYTES:
        raise ProtocolError(TOO_LARGE, f"the line has {len(line)} bytes; the limit is {MAX_LINE_BYTES}")
    try:
        obj = json.loads(line.decode("utf-8"), parse_constant=_reject_constant)
    except UnicodeDecodeError as exc:
        raise ProtocolError(BAD_JSON, f"the line is not UTF-8 text: {exc.reason} at byte {exc.start}") from exc
    except json.JSONDecodeError as exc:
        raise ProtocolError(BAD_JSON, f"invalid JSON: {exc.msg} at column {exc.colno}") from exc
    except (ValueError, RecursionError) as exc:
        raise ProtocolError(BAD_JSON, f"invalid JSON: {exc}") from exc
    if not isinstance(obj, dict):
        raise ProtocolError(BAD_JSON, f"expected a JSON object, got {type(obj).__name__}")
    return obj


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not allowed (JSON numbers must be finite)")


def _checked_id(obj: Mapping[str, Any]) -> Any:
    rid = obj.get("id")
    if rid is not None and (isinstance(rid, bool) or not isinstance(rid, (str, int))):
        raise ProtocolError(BAD_REQUEST, "'id' must be a string, an integer or null")
    if isinstance(rid, str) and len(rid) > 200:
        raise ProtocolError(BAD_REQUEST, "'id' is longer than 200 characters")
    return rid


def _checked_version(obj: Mapping[str, Any], rid: Any) -> None:
    v = obj.get("v")
    if v != VERSION or isinstance(v, bool):
        raise ProtocolError(UNSUPPORTED_VERSION, f"protocol version {v!r} is not supported; this daemon speaks "
                            f"\"v\": {VERSION}", rid)


def decode_request(line: bytes) -> Request:
    """Parse and check one request line (the trailing newline is optional).

    Raises:
        ProtocolError: with the code for what was wrong and the request id when it could be read.
    """
    obj = _parse_object(line)
    rid = _checked_id(obj)
    _checked_version(obj, rid)
    unknown = sorted(set(obj) - {"v", "id", "cmd", "args"})
    if unknown:
        raise ProtocolError(BAD_REQUEST, f"unknown field {unknown[0]!r}; a request has v, id, cmd, args", rid)
    cmd = obj.get("cmd")
    if not isinstance(cmd, str):
        raise ProtocolError(BAD_REQUEST, "'cmd' must be a string", rid)
    if cmd not in COMMANDS:
        raise ProtocolError(UNKNOWN_COMMAND, f"unknown command {cmd[:40]!r}; commands: {', '.join(COMMANDS)}", rid)
    args = obj.get("args", {})
    if args is None:
        args = {}
    if not isinstance(args, dict):
        raise ProtocolError(BAD_REQUEST, "'args' must be an object", rid)
    extra = sorted(set(args) - COMMANDS[cmd])
    if extra:
        allowed = ", ".join(sorted(COMMANDS[cmd])) or "none"
        raise ProtocolError(BAD_REQUEST, f"{cmd}: unknown argument {extra[0][:40]!r}; allowed: {allowed}", rid)
    _check_args(cmd, args, rid)
    return Request(cmd, args, rid)


def _check_args(cmd: str, args: Mapping[str, Any], rid: Any) -> None:
    if cmd == "run":
        traj = args.get("trajectory")
        if not isinstance(traj, (str, dict)) or (isinstance(traj, str) and not traj):
            raise ProtocolError(BAD_REQUEST, "run: 'trajectory' must be a shipped name or a trajectory mapping", rid)
        ctrl = args.get("controller")
        if ctrl is not None and ctrl not in CONTROLLERS:
            raise ProtocolError(BAD_REQUEST, f"run: 'controller' must be one of {', '.join(CONTROLLERS)}", rid)
    if cmd == "commission" and args.get("joint") is not None:
        joint = args["joint"]
        if isinstance(joint, bool) or joint not in (1, 2, 3):
            raise ProtocolError(BAD_REQUEST, "commission: 'joint' must be 1, 2 or 3 (or absent: all three)", rid)
    if cmd == "prune":
        keep = args.get("keep")
        if isinstance(keep, bool) or not isinstance(keep, int) or not 1 <= keep <= 10000:
            raise ProtocolError(BAD_REQUEST, "prune: 'keep' must be a whole number from 1 to 10000", rid)
    if cmd == "runs" and "limit" in args:
        limit = args["limit"]
        if isinstance(limit, bool) or not isinstance(limit, int) or not 1 <= limit <= 10000:
            raise ProtocolError(BAD_REQUEST, "runs: 'limit' must be a whole number from 1 to 10000", rid)


def decode_reply(line: bytes) -> Reply:
    """Parse one reply line.  Raises ProtocolError(bad_json or bad_request) for a malformed one."""
    obj = _parse_object(line)
    if obj.get("v") != VERSION:
        raise ProtocolError(UNSUPPORTED_VERSION, f"the daemon answered with protocol version {obj.get('v')!r}")
    ok, code, message = obj.get("ok"), obj.get("code"), obj.get("message", "")
    if not isinstance(ok, bool) or not isinstance(code, str) or not isinstance(message, str):
        raise ProtocolError(BAD_REQUEST, "a reply needs 'ok' (bool), 'code' and 'message' (strings)")
    return Reply(ok, code, message, obj.get("data"), obj.get("id"))
