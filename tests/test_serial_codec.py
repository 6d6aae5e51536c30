"""The serial box wire codec: golden bytes, CRC and COBS reference vectors, parser properties.

The golden frames below were worked out by hand from protocols.md section 1 (little-endian
fields, COBS blocks counted by hand) with the CRCs cross-checked against ``binascii.crc_hqx``
(CRC-CCITT with init 0xFFFF, an implementation independent of the code under test).
"""
from __future__ import annotations

import binascii

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import serial_codec as wire

H = bytes.fromhex

# (message, payload hex, frame hex incl. the 0x00 delimiter)
GOLDEN = [
    (wire.Hello(seq=1), "01 01", "05 01 01 1f 3e 00"),
    (wire.Read(seq=2), "02 02", "05 02 02 2f 5b 00"),
    (wire.Command((100, -100, 0), seq=3), "03 03 64 00 9c ff 00 00",
     "04 03 03 64 03 9c ff 01 03 be 3e 00"),
    (wire.Enable(7, seq=4), "04 04 07", "06 04 04 07 7f ac 00"),
    (wire.Zero(5, seq=5), "05 05 05", "06 05 05 05 3c 88 00"),
    (wire.Estop(seq=6), "06 06", "05 06 06 6f d7 00"),
    (wire.Clear(seq=7), "07 07", "05 07 07 7f f4 00"),
    (wire.SetWatchdog(50, seq=8), "08 08 32 00", "04 08 08 32 03 55 cb 00"),
    (wire.Info(1, 3, "box-1.0", seq=1), "81 01 01 03 62 6f 78 2d 31 2e 30",
     "0e 81 01 01 03 62 6f 78 2d 31 2e 30 51 70 00"),
    (wire.State(123456, (1, -2, 300000), 0b101, 0x0013, (500, -500, 0), seq=2),
     "82 02 40 e2 01 00 01 00 00 00 fe ff ff ff e0 93 04 00 05 13 00 f4 01 0c fe 00 00",
     "06 82 02 40 e2 01 02 01 01 01 08 fe ff ff ff e0 93 04 03 05 13 05 f4 01 0c fe 01 03 10 90 00"),
    (wire.Error(4, seq=4), "8f 04 04", "06 8f 04 04 b7 57 00"),
]


@pytest.mark.parametrize("msg,payload_hex,frame_hex", GOLDEN, ids=[type(g[0]).__name__ for g in GOLDEN])
def test_golden_bytes(msg: wire.Message, payload_hex: str, frame_hex: str) -> None:
    assert msg.payload() == H(payload_hex)
    assert msg.encode() == H(frame_hex)
    assert wire.decode(H(payload_hex)) == msg
    assert wire.decode_frame(H(frame_hex)[:-1]) == H(payload_hex)
    assert wire.FrameParser().feed(H(frame_hex)) == [msg]


def test_golden_covers_every_message_type() -> None:
    assert {type(g[0]) for g in GOLDEN} == set(wire.MESSAGE_CLASSES.values())


def test_crc_check_value() -> None:
    assert wire.crc16_ccitt_false(b"123456789") == 0x29B1
    assert wire.crc16_ccitt_false(b"") == 0xFFFF


@given(st.binary(max_size=80))
def test_crc_matches_an_independent_implementation(data: bytes) -> None:
    assert wire.crc16_ccitt_false(data) == binascii.crc_hqx(data, 0xFFFF)


# Wikipedia "Consistent Overhead Byte Stuffing", encoding examples 1-11 (delimiter left off).
_R = bytes(range(256))
COBS_VECTORS = [
    (H("00"), H("01 01")),
    (H("00 00"), H("01 01 01")),
    (H("00 11 00"), H("01 02 11 01")),
    (H("11 22 00 33"), H("03 11 22 02 33")),
    (H("11 22 33 44"), H("05 11 22 33 44")),
    (H("11 00 00 00"), H("02 11 01 01 01")),
    (_R[1:255], H("ff") + _R[1:255]),                              # 254 non-zero bytes
    (_R[0:255], H("01 ff") + _R[1:255]),                           # 0x00 then 254 non-zero
    (_R[1:256], H("ff") + _R[1:255] + H("02 ff")),                 # 255 non-zero bytes
    (_R[2:256] + H("00"), H("ff") + _R[2:256] + H("01 01")),
    (_R[3:256] + H("00 01"), H("fe") + _R[3:256] + H("02 01")),
]


@pytest.mark.parametrize("raw,encoded", COBS_VECTORS)
def test_cobs_reference_vectors(raw: bytes, encoded: bytes) -> None:
    assert wire.cobs_encode(raw) == encoded
    assert wire.cobs_decode(encoded) == raw


def test_cobs_empty_input_encodes_to_one_code_byte() -> None:
    assert wire.cobs_encode(b"") == H("01")
    assert wire.cobs_decode(H("01")) == b""


@pytest.mark.parametrize("bad", [b"", H("05 11 22"), H("03 11 00 22"), H("00")])
def test_cobs_decode_rejects_bad_input(bad: bytes) -> None:
    with pytest.raises(wire.BadCobs):
        wire.cobs_decode(bad)


@given(st.binary(max_size=600))
def test_cobs_round_trip_has_no_zero(data: bytes) -> None:
    enc = wire.cobs_encode(data)
    assert 0 not in enc
    assert len(enc) <= len(data) + 1 + len(data) // 254
    assert wire.cobs_decode(enc) == data


# -- message validation -------------------------------------------------------------------------

def test_info_firmware_is_read_leniently_nul_padding_dropped_whitespace_a_space() -> None:
    """A receiver's rule (docs/protocol-serial.md): a C firmware's NUL-padded 16-byte field and a
    TAB are accepted, any other non-printable byte reads as '?'; only the length is an error."""
    padded = wire.decode(H("81 07 01 03") + b"box\t1.0".ljust(16, b"\x00"))
    assert isinstance(padded, wire.Info) and (padded.firmware, padded.seq) == ("box 1.0", 7)
    assert wire.decode(H("81 01 01 03 e9 41 00 42")).firmware == "?A?B"
    assert wire.firmware_text(b"") == "" and wire.firmware_text(b"\x00" * 16) == ""
    # what the lenient reading gives is always a valid INFO again (it re-encodes)
    assert wire.decode(wire.Info(1, 3, padded.firmware, seq=2).payload()) == wire.Info(1, 3, "box 1.0", seq=2)


def test_decode_errors_are_typed_and_name_the_problem() -> None:
    with pytest.raises(wire.UnknownType, match="0x42") as e:
        wire.decode(H("42 09"))
    assert (e.value.error_code, e.value.seq) == (wire.ErrorCode.UNKNOWN_TYPE, 9)
    with pytest.raises(wire.BadLength, match="COMMAND body of 2 bytes") as e:
        wire.decode(H("03 05 01 00"))
    assert (e.value.error_code, e.value.msg_type, e.value.seq) == (1, wire.MessageType.COMMAND, 5)
    with pytest.raises(wire.ValueOutOfRange, match="timeout_ms = 5") as e:
        wire.decode(H("08 01 05 00"))
    assert e.value.error_code == wire.ErrorCode.VALUE_OUT_OF_RANGE
    with pytest.raises(wire.ValueOutOfRange, match="mask = 8"):
        wire.decode(H("04 01 08"))
    with pytest.raises(wire.BadLength, match="INFO body of 19"):
        wire.decode(H("81 01 01 03") + b"x" * 17)
    with pytest.raises(wire.BadLength):
        wire.decode(H("01"))
    assert all(issubclass(c, ValueError) for c in (wire.BadCobs, wire.BadCrc, wire.BadLength))


def test_decode_frame_rejects_bad_crc_and_length() -> None:
    frame = bytearray(H("05 01 01 1f 3e"))
    frame[4] ^= 0x01
    with pytest.raises(wire.BadCrc, match="crc 0x3F1F"):
        wire.decode_frame(bytes(frame))
    with pytest.raises(wire.BadLength):
        wire.decode_frame(H("03 01 01"))  # payload of one byte
    with pytest.raises(wire.BadLength):
        wire.encode_frame(bytes(65))


@pytest.mark.parametrize("make", [
    lambda: wire.Command((1001 * 40, 0, 0)),
    lambda: wire.Command((0, 0)),  # type: ignore[arg-type]
    lambda: wire.Enable(8),
    lambda: wire.SetWatchdog(1001),
    lambda: wire.Info(firmware="x" * 17),
    lambda: wire.Info(firmware="caf\u00e9"),
    lambda: wire.State(time_us=-1),
    lambda: wire.Hello(seq=256),
    lambda: wire.Read(seq=True),
])
def test_constructing_an_unencodable_message_fails(make) -> None:
    with pytest.raises(wire.ValueOutOfRange):
        make()


def test_status_bits_and_fault_names() -> None:
    assert wire.STATUS_ENABLED_MASK == 0x007
    assert wire.STATUS_ESTOP_INPUT == 0x008
    assert wire.STATUS_LATCHED_MASK == 0x0F0
    assert wire.STATUS_SUPPLY_LOW == 0x100
    assert sorted(wire.LATCHED_FAULT_NAMES.values()) == ["amplifier", "estop", "overcurrent", "watchdog"]
    assert wire.error_meaning(4) == "not allowed now"
    assert "unknown error code 9" in wire.error_meaning(9)


# -- hypothesis: every message round-trips ---------------------------------------------------------

u8 = st.integers(0, 0xFF)
i16 = st.integers(-0x8000, 0x7FFF)
i32 = st.integers(-0x8000_0000, 0x7FFF_FFFF)
vec = lambda s: st.tuples(s, s, s)  # noqa: E731
mask = st.integers(0, wire.AXIS_MASK_ALL)
firmware = st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=16)

messages = st.one_of(
    st.builds(wire.Hello, seq=u8), st.builds(wire.Read, seq=u8), st.builds(wire.Estop, seq=u8),
    st.builds(wire.Clear, seq=u8),
    st.builds(wire.Command, vec(i16), seq=u8),
    st.builds(wire.Enable, mask, seq=u8), st.builds(wire.Zero, mask, seq=u8),
    st.builds(wire.SetWatchdog, st.integers(10, 1000), seq=u8),
    st.builds(wire.Info, u8, u8, firmware, seq=u8),
    st.builds(wire.State, st.integers(0, 0xFFFF_FFFF), vec(i32), u8, st.integers(0, 0xFFFF), vec(i16), seq=u8),
    st.builds(wire.Error, u8, seq=u8),
)


@given(messages)
def test_every_message_round_trips(msg: wire.Message) -> None:
    frame = msg.encode()
    assert frame.endswith(b"\x00") and 0 not in frame[:-1]
    assert len(frame) - 1 <= wire.MAX_ENCODED_FRAME
    assert wire.decode(wire.decode_frame(frame[:-1])) == msg


@settings(max_examples=200)
@given(st.binary(max_size=400))
def test_parser_never_raises_and_never_yields_a_bad_frame(data: bytes) -> None:
    parser = wire.FrameParser()
    delivered = parser.feed_payloads(data)
    for p in delivered:  # an independent CRC check of what came out
        assert wire.cobs_encode(p + binascii.crc_hqx(p, 0xFFFF).to_bytes(2, "little")) in data
    # every delivered payload is exactly a CRC-valid frame that appears between delimiters
    frames = data.split(b"\x00")[:-1]
    valid = []
    for f in frames:
        try:
            valid.append(wire.decode_frame(f))
        except wire.CodecError:
            continue
    assert delivered == [p for p in valid if p]
    assert len(parser._buf) <= wire.MAX_ENCODED_FRAME
    wire.FrameParser().feed(data)  # the decoding layer never raises either


@given(st.lists(messages, min_size=1, max_size=4), st.data())
def test_frames_split_at_every_boundary_still_decode(msgs: list[wire.Message], data: st.DataObject) -> None:
    stream = b"".join(m.encode() for m in msgs)
    cuts = sorted(data.draw(st.sets(st.integers(1, max(1, len(stream) - 1)), max_size=len(stream))))
    parser = wire.FrameParser()
    got: list[wire.Message] = []
    prev = 0
    for c in [*cuts, len(stream)]:
        got += parser.feed(stream[prev:c])
        prev = c
    assert got == msgs
    assert parser.stats.dropped == 0


def test_frame_fed_one_byte_at_a_time() -> None:
    msg = GOLDEN[-2][0]
    parser = wire.FrameParser()
    got = [m for b in msg.encode() for m in parser.feed(bytes([b]))]
    assert got == [msg]


garbage = st.binary(min_size=1, max_size=100).filter(lambda b: b.count(0) == 0)


@given(st.lists(st.tuples(messages, garbage), min_size=1, max_size=4))
def test_garbage_between_frames_costs_only_the_garbage(items: list[tuple[wire.Message, bytes]]) -> None:
    # garbage followed by a delimiter: it is at most one dropped frame, and every message survives
    stream = b"".join(g + b"\x00" + m.encode() for m, g in items)
    parser = wire.FrameParser()
    assert parser.feed(stream) == [m for m, _ in items]
    assert parser.stats.dropped == len(items)


def test_overlong_frame_is_dropped_and_the_next_frame_survives() -> None:
    parser = wire.FrameParser()
    hello = wire.Hello(seq=9)
    for _ in range(50):  # 5000 bytes without a delimiter: never accumulated
        assert parser.feed(b"\x55" * 100) == []
        assert len(parser._buf) <= wire.MAX_ENCODED_FRAME
    assert parser.feed(b"\x00" + hello.encode()) == [hello]
    assert parser.stats.overlong == 1


def test_parser_counts_each_kind_of_drop_and_reports_undecodable_payloads() -> None:
    rejected: list[tuple[bytes, type]] = []
    parser = wire.FrameParser(on_reject=lambda p, e: rejected.append((p, type(e))))
    bad_crc = bytearray(wire.Hello(seq=1).encode())
    bad_crc[3] ^= 0xFF
    stream = (bytes(bad_crc) + H("05 11 22 00")                 # bad crc, bad COBS
              + wire.encode_frame(H("42 07"))                    # unknown type
              + wire.encode_frame(H("03 08 01"))                 # COMMAND with a short body
              + wire.encode_frame(H("08 09 e8 03 00"))           # SET_WATCHDOG body too long
              + b"\x00\x00" + wire.Read(seq=3).encode())
    assert parser.feed(stream) == [wire.Read(seq=3)]
    s = parser.stats
    assert (s.bad_crc, s.bad_cobs, s.unknown_type, s.bad_length, s.frames) == (1, 1, 1, 2, 1)
    assert s.dropped == 5
    assert rejected == [(H("42 07"), wire.UnknownType), (H("03 08 01"), wire.BadLength),
                        (H("08 09 e8 03 00"), wire.BadLength)]
