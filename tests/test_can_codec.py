"""The CAN DAQ wire codec: golden bytes written by hand from protocols.md section 2, round trips,
and a decoder that only ever raises its own typed error on arbitrary frames."""
import math

import pytest
from hypothesis import given, strategies as st

from drivers import can_codec as cc

GOLDEN = [
    (cc.Nmt(cc.NMT_START, 1), 0x000, "01 01"),
    (cc.Nmt(cc.NMT_STOP, 0), 0x000, "02 00"),
    (cc.Nmt(cc.NMT_RESET, 127), 0x000, "81 7f"),
    (cc.Sync(0x2A), 0x080, "2a"),
    (cc.Enc12(1, 1000, -2), 0x181, "e8 03 00 00 fe ff ff ff"),
    (cc.Enc12(127, -0x8000_0000, 0x7FFF_FFFF), 0x1FF, "00 00 00 80 ff ff ff 7f"),
    (cc.Enc3Io(1, -100000, din=0x09, status=0x05, cycle_echo=0x2A), 0x281, "60 79 fe ff 09 05 2a 00"),
    (cc.Enc3Io(5, 7, din=0x00, status=0x0E, cycle_echo=0xFF), 0x285, "07 00 00 00 00 0e ff 00"),
    (cc.Dac(1, (10000, -10000, 1), ctrl=0x01, seq=0x7F), 0x201, "10 27 f0 d8 01 00 01 7f"),
    (cc.Dac(2, (0, 0, -1), ctrl=0x06, seq=0x00), 0x202, "00 00 00 00 ff ff 06 00"),
    (cc.Heartbeat(1, cc.STATE_BOOT_UP), 0x701, "00"),
    (cc.Heartbeat(3, cc.STATE_PRE_OPERATIONAL), 0x703, "7f"),
    (cc.Heartbeat(127, cc.STATE_OPERATIONAL), 0x77F, "05"),
    (cc.Heartbeat(9, cc.STATE_STOPPED), 0x709, "04"),
]


@pytest.mark.parametrize("message, arbitration_id, hex_data", GOLDEN)
def test_golden_bytes(message, arbitration_id, hex_data):
    data = bytes.fromhex(hex_data)
    assert message.encode() == (arbitration_id, data)
    assert cc.decode(arbitration_id, data) == message
    assert cc.decode(arbitration_id, bytearray(data)) == message  # python-can hands bytearrays


def test_bit_constants_match_the_protocol():
    assert cc.DIN_HOME == (1, 2, 4) and cc.DIN_ESTOP_INPUT == 8
    assert (cc.STATUS_ENABLED, cc.STATUS_ESTOP_LATCHED, cc.STATUS_WATCHDOG, cc.STATUS_ENCODER_ERROR) == (1, 2, 4, 8)
    assert (cc.CTRL_ENABLE, cc.CTRL_ESTOP, cc.CTRL_CLEAR) == (1, 2, 4)


@pytest.mark.parametrize("arbitration_id, hex_data, error, words", [
    (0x181, "e8 03 00 00 fe ff ff", cc.FrameLengthError, "7 data bytes, expected 8"),
    (0x080, "2a 00", cc.FrameLengthError, "SYNC"),
    (0x000, "01", cc.FrameLengthError, "NMT"),
    (0x701, "05 00", cc.FrameLengthError, "HEARTBEAT"),
    (0x100, "00", cc.UnknownIdError, "0x100"),
    (0x081, "00", cc.UnknownIdError, "0x081"),
    (0x780, "05", cc.UnknownIdError, "0x780"),
    (0x800, "05", cc.UnknownIdError, "11-bit"),
    (0x180, "00 00 00 00 00 00 00 00", cc.NodeIdError, "node 0"),
    (0x700, "05", cc.NodeIdError, "node 0"),
    (0x000, "01 80", cc.NodeIdError, "node = 128"),
    (0x000, "03 01", cc.FieldRangeError, "NMT command"),
    (0x701, "06", cc.FieldRangeError, "HEARTBEAT state"),
    (0x281, "00 00 00 00 10 00 00 00", cc.FieldRangeError, "din"),
    (0x281, "00 00 00 00 00 80 00 00", cc.FieldRangeError, "status"),
    (0x281, "00 00 00 00 00 00 00 01", cc.FieldRangeError, "reserved"),
    (0x201, "00 00 00 00 00 00 08 00", cc.FieldRangeError, "ctrl"),
])
def test_bad_frames_name_what_is_wrong(arbitration_id, hex_data, error, words):
    with pytest.raises(error, match=words):
        cc.decode(arbitration_id, bytes.fromhex(hex_data))


def test_dac_out_of_range_decodes_and_the_daq_clamps_it():
    msg = cc.decode(0x201, bytes.fromhex("ff 7f 00 80 00 00 00 00"))
    assert msg.dac_mv == (32767, -32768, 0)
    assert [cc.clamp_mv(v) for v in msg.dac_mv] == [10000, -10000, 0]


def test_constructors_reject_bad_fields():
    with pytest.raises(cc.NodeIdError):
        cc.Enc12(0, 0, 0)
    with pytest.raises(cc.NodeIdError):
        cc.Heartbeat(128, cc.STATE_OPERATIONAL)
    with pytest.raises(cc.FieldRangeError, match="enc1"):
        cc.Enc12(1, 2**31, 0)
    with pytest.raises(cc.FieldRangeError, match="dac_mv"):
        cc.Dac(1, (0, 0), 0, 0)
    with pytest.raises(cc.FieldRangeError, match="seq"):
        cc.Dac(1, (0, 0, 0), 0, 256)
    with pytest.raises(cc.FieldRangeError, match="cycle"):
        cc.Sync(True)


def test_u_to_mv_scales_limits_and_zeroes_non_finite():
    assert cc.u_to_mv((0.5, -0.25, 0.0), 10000.0, 10000) == (5000, -2500, 0)
    assert cc.u_to_mv((2.0, -2.0, 0.1), 10000.0, 8000) == (8000, -8000, 1000)
    assert cc.u_to_mv((math.nan, math.inf, -math.inf), 10000.0, 10000) == (0, 0, 0)
    assert cc.u_to_mv((1.0, 1.0, 1.0), 20000.0, 50000) == (10000, 10000, 10000)  # never beyond +-10 V
    assert cc.mv_to_u((5000, -2500, 0), 10000.0) == (0.5, -0.25, 0.0)


nodes = st.integers(cc.NODE_MIN, cc.NODE_MAX)
i32 = st.integers(-2**31, 2**31 - 1)
u8 = st.integers(0, 255)
messages = st.one_of(
    st.builds(cc.Nmt, st.sampled_from(sorted(cc.NMT_COMMANDS)), st.integers(0, cc.NODE_MAX)),
    st.builds(cc.Sync, u8),
    st.builds(cc.Enc12, nodes, i32, i32),
    st.builds(cc.Enc3Io, nodes, i32, st.integers(0, cc.DIN_DEFINED), st.integers(0, cc.STATUS_DEFINED), u8),
    st.builds(cc.Dac, nodes, st.tuples(*[st.integers(-2**15, 2**15 - 1)] * 3), st.integers(0, cc.CTRL_DEFINED), u8),
    st.builds(cc.Heartbeat, nodes, st.sampled_from(sorted(cc.NODE_STATES))),
)


@given(messages)
def test_round_trip_message_to_frame_and_back(message):
    arbitration_id, data = message.encode()
    assert 0 <= arbitration_id <= 0x7FF and len(data) <= 8
    assert cc.decode(arbitration_id, data) == message


@given(st.integers(-10, 0x900), st.binary(max_size=9))
def test_random_frames_decode_or_raise_only_the_typed_error(arbitration_id, data):
    try:
        message = cc.decode(arbitration_id, data)
    except cc.CanFrameError as exc:
        assert str(exc)
    else:
        assert message.encode() == (arbitration_id, data)  # decoding is strict: the frame is canonical


@given(st.sampled_from([0x180, 0x200, 0x280]), nodes, st.binary(min_size=8, max_size=8))
def test_random_payloads_of_the_right_length(base, node, data):
    try:
        message = cc.decode(base + node, data)
    except cc.FieldRangeError:
        return
    assert message.node == node and message.encode() == (base + node, data)
