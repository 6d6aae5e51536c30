"""Golden bytes both ways between the firmware's wire code (firmware/src/wire.c, built for the
host as firmware/build/wire_tool) and the Python codec (drivers/serial_codec.py): two
implementations that share no code must agree byte for byte."""
from __future__ import annotations

import subprocess

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import serial_codec as wire
from support.firmware import WIRE_TOOL

pytestmark = pytest.mark.firmware


class WireTool:
    """The host build of the firmware's wire code, one request line per answer line."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen([str(WIRE_TOOL)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def ask(self, line: str) -> str:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return self.proc.stdout.readline().strip()

    def close(self) -> None:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.close()
        self.proc.wait(timeout=10)
        self.proc.stdout.close()


@pytest.fixture(scope="module")
def tool():
    t = WireTool()
    yield t
    t.close()


#: The golden frames of docs/protocol-serial.md (message, wire bytes).
GOLDEN = [
    (wire.Hello(seq=1), "0501011f3e00"),
    (wire.Read(seq=2), "0502022f5b00"),
    (wire.Command((100, -100, 0), seq=3), "04030364039cff0103be3e00"),
    (wire.Enable(0b111, seq=4), "060404077fac00"),
    (wire.Zero(0b101, seq=5), "060505053c8800"),
    (wire.Estop(seq=6), "0506066fd700"),
    (wire.Clear(seq=7), "0507077ff400"),
    (wire.SetWatchdog(50, seq=8), "04080832 0355cb00".replace(" ", "")),
    (wire.Info(1, 3, "box-1.0", seq=1), "0e81010103626f782d312e30517000"),
    (wire.Error(4, seq=4), "068f0404b75700"),
    (wire.State(123456, (1, -2, 300000), 0b101, 0x0013, (500, -500, 0), seq=2),
     "068202" "40e20102010101" "08feffffffe0930403" "051305f4010cfe010310 9000".replace(" ", "")),
]


def test_crc_check_value(tool):
    assert tool.ask("crc " + b"123456789".hex()) == "29b1"


@pytest.mark.parametrize("msg, frame_hex", GOLDEN, ids=[type(m).__name__ for m, _ in GOLDEN])
def test_golden_frames_both_ways(tool, msg, frame_hex):
    assert msg.encode().hex() == frame_hex, "the documented frame and the Python codec disagree"
    assert tool.ask("frame " + msg.payload().hex()) == frame_hex
    assert tool.ask("decode " + frame_hex[:-2]) == "ok " + msg.payload().hex()


def test_reply_builders_match_the_codec(tool):
    state = wire.State(123456, (1, -2, 300000), 0b101, 0x0013, (500, -500, 0), seq=2)
    assert tool.ask("state 2 123456 1 -2 300000 5 19 500 -500 0") == state.payload().hex()
    assert tool.ask("info 1 box-1.0") == wire.Info(1, 3, "box-1.0", seq=1).payload().hex()
    assert tool.ask("error 4 4") == wire.Error(4, seq=4).payload().hex()


payloads = st.binary(min_size=2, max_size=wire.MAX_PAYLOAD)


@settings(max_examples=200)
@given(payloads)
def test_any_payload_encodes_to_the_codec_bytes(tool, payload):
    assert tool.ask("frame " + payload.hex()) == wire.encode_frame(payload).hex()


@settings(max_examples=200)
@given(payloads)
def test_any_codec_frame_decodes_to_its_payload(tool, payload):
    frame = wire.encode_frame(payload)[:-1]
    assert tool.ask("decode " + frame.hex()) == "ok " + payload.hex()


@settings(max_examples=200)
@given(st.integers(0, 255), st.integers(0, 2**32 - 1), st.tuples(*[st.integers(-2**31, 2**31 - 1)] * 3),
       st.integers(0, 255), st.integers(0, 0xFFFF), st.tuples(*[st.integers(-1000, 1000)] * 3))
def test_any_state_matches_the_codec(tool, seq, time_us, counts, switches, status, duty):
    line = f"state {seq} {time_us} {' '.join(map(str, counts))} {switches} {status} {' '.join(map(str, duty))}"
    assert tool.ask(line) == wire.State(time_us, counts, switches, status, duty, seq=seq).payload().hex()


_REASONS = {wire.BadCobs: "bad_cobs", wire.BadCrc: "bad_crc", wire.BadLength: "bad_length"}


@settings(max_examples=200)
@given(st.binary(min_size=1, max_size=80).filter(lambda b: 0 not in b))
def test_both_sides_reject_the_same_frames_for_the_same_reason(tool, frame):
    try:
        expected = "ok " + wire.decode_frame(frame).hex()
    except wire.CodecError as exc:
        expected = _REASONS[type(exc)]
    assert tool.ask("decode " + frame.hex()) == expected


@settings(max_examples=200)
@given(payloads, st.data())
def test_one_flipped_bit_is_never_accepted(tool, payload, data):
    frame = bytearray(wire.encode_frame(payload)[:-1])
    i = data.draw(st.integers(0, len(frame) - 1))
    frame[i] ^= 1 << data.draw(st.integers(0, 7))
    if 0 in frame:
        return   # a new delimiter: two frames on the wire, not this test's subject
    assert tool.ask("decode " + bytes(frame).hex()) in ("bad_cobs", "bad_crc", "bad_length")
