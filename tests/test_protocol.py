"""The socket protocol's codec: golden lines, every error code, and fuzzed input never escaping."""
from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon import protocol
from daemon.protocol import ProtocolError, Reply, decode_reply, decode_request, encode_reply, encode_request


def test_request_golden_bytes() -> None:
    assert encode_request("run", {"trajectory": "paper", "controller": "dhp"}, 7) == (
        b'{"v":1,"id":7,"cmd":"run","args":{"trajectory":"paper","controller":"dhp"}}\n')


def test_reply_golden_bytes_and_non_finite_to_null() -> None:
    line = encode_reply(Reply(False, "refused", "state FAULT: run scorbotctl reset", {"x": float("nan")}, "a"))
    assert line == (b'{"v":1,"id":"a","ok":false,"code":"refused",'
                    b'"message":"state FAULT: run scorbotctl reset","data":{"x":null}}\n')


def test_request_round_trip() -> None:
    req = decode_request(encode_request("runs", {"limit": 3}, "x1"))
    assert (req.cmd, req.args, req.id) == ("runs", {"limit": 3}, "x1")


@pytest.mark.parametrize("line, code", [
    (b"not json", protocol.BAD_JSON),
    (b"\xff\xfe{}", protocol.BAD_JSON),
    (b"[1, 2]", protocol.BAD_JSON),
    (b'{"v": 1, "cmd": "status", "args": {"x": NaN}}', protocol.BAD_JSON),
    (b'{"v": 2, "cmd": "status"}', protocol.UNSUPPORTED_VERSION),
    (b'{"cmd": "status"}', protocol.UNSUPPORTED_VERSION),
    (b'{"v": true, "cmd": "status"}', protocol.UNSUPPORTED_VERSION),
    (b'{"v": 1, "cmd": "fly"}', protocol.UNKNOWN_COMMAND),
    (b'{"v": 1, "cmd": 5}', protocol.BAD_REQUEST),
    (b'{"v": 1, "cmd": "status", "extra": 1}', protocol.BAD_REQUEST),
    (b'{"v": 1, "cmd": "status", "args": [1]}', protocol.BAD_REQUEST),
    (b'{"v": 1, "cmd": "start", "args": {"speed": 2}}', protocol.BAD_REQUEST),
    (b'{"v": 1, "cmd": "run", "args": {}}', protocol.BAD_REQUEST),
    (b'{"v": 1, "cmd": "run", "args": {"trajectory": "paper", "controller": "lqr"}}', protocol.BAD_REQUEST),
    (b'{"v": 1, "cmd": "runs", "args": {"limit": true}}', protocol.BAD_REQUEST),
    (b'{"v": 1, "id": [1], "cmd": "status"}', protocol.BAD_REQUEST),
    (b"[" * 100000 + b"]" * 100000, protocol.BAD_JSON),
])
def test_each_malformed_request_has_its_code(line: bytes, code: str) -> None:
    with pytest.raises(ProtocolError) as info:
        decode_request(line)
    assert info.value.code == code
    assert info.value.message


def test_request_id_is_echoed_in_errors_when_readable() -> None:
    with pytest.raises(ProtocolError) as info:
        decode_request(b'{"v": 1, "id": 42, "cmd": "fly"}')
    assert info.value.request_id == 42


def test_oversized_line_is_too_large() -> None:
    with pytest.raises(ProtocolError) as info:
        decode_request(b'{"v":1,"cmd":"status","args":{"a":"' + b"x" * protocol.MAX_LINE_BYTES + b'"}}')
    assert info.value.code == protocol.TOO_LARGE
    with pytest.raises(ProtocolError) as info:
        encode_request("run", {"trajectory": "x" * protocol.MAX_LINE_BYTES})
    assert info.value.code == protocol.TOO_LARGE


def test_oversized_reply_becomes_an_error_reply() -> None:
    line = encode_reply(Reply(True, "ok", "", {"blob": "x" * protocol.MAX_LINE_BYTES}, 3))
    reply = decode_reply(line)
    assert (reply.ok, reply.code, reply.id) == (False, protocol.TOO_LARGE, 3)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_only_raise_protocol_errors(data: bytes) -> None:
    try:
        req = decode_request(data)
    except ProtocolError as exc:
        assert exc.code in protocol.CODES and exc.code != protocol.OK
    else:
        assert req.cmd in protocol.COMMANDS


json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(),
                           lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(), kids, max_size=4),
                           max_leaves=20)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["v", "id", "cmd", "args", "x"]), json_values, max_size=5))
def test_random_objects_only_raise_protocol_errors(obj: dict) -> None:
    line = json.dumps(obj).encode()
    try:
        req = decode_request(line)
    except ProtocolError as exc:
        assert exc.code in protocol.CODES
    else:
        assert obj["v"] == 1 and req.cmd == obj["cmd"]
        assert set(req.args) <= protocol.COMMANDS[req.cmd]
