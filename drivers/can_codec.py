"""Wire codec of the CAN DAQ protocol, version 1 (shared/design/protocols.md section 2).

Pure functions and frozen dataclasses, shared by the ``daq-can`` driver and the DAQ emulator so
that both sides agree byte for byte.  No python-can import: a frame here is a pair
``(arbitration_id, data)`` of an 11-bit identifier and 0..8 data bytes; multi-byte integers are
little-endian.  Node ids are 1..127 (NMT may also address node 0 = all).

Every message class has ``encode() -> (arbitration_id, bytes)``; :func:`decode` turns a frame back
into the message or raises a :class:`CanFrameError` subclass that names what is wrong.  Decoding
is strict: bits and bytes that version 1 leaves undefined (din/status/ctrl bits 4-7, the reserved
byte of ENC3_IO) must be zero, so ``encode(decode(frame)) == frame`` for every frame that decodes.
The host reads the node's frames with :func:`decode_lenient`, which ignores (and reports) those
bits in ENC3_IO instead.  Protocol v1.1 adds the SYNC without data (CANopen's plain SYNC).
A DAC value outside +-10000 mV is *not* a decode error: the protocol says the DAQ clamps it
(:func:`clamp_mv`).

Identifiers: NMT 0x000, SYNC 0x080, ENC12 0x180+N, DAC 0x200+N, ENC3_IO 0x280+N,
HEARTBEAT 0x700+N.
"""
from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar, Union

# -- identifiers -------------------------------------------------------------------------------
NMT_ID = 0x000
SYNC_ID = 0x080
ENC12_BASE = 0x180
DAC_BASE = 0x200
ENC3_IO_BASE = 0x280
HEARTBEAT_BASE = 0x700

NODE_MIN, NODE_MAX = 1, 127
MAX_ARBITRATION_ID = 0x7FF  # 11-bit identifiers only

# -- NMT commands and node states ----------------------------------------------------------------
NMT_START = 0x01
NMT_STOP = 0x02
NMT_RESET = 0x81
NMT_COMMANDS = frozenset({NMT_START, NMT_STOP, NMT_RESET})

STATE_BOOT_UP = 0x00
STATE_STOPPED = 0x04
STATE_OPERATIONAL = 0x05
STATE_PRE_OPERATIONAL = 0x7F
NODE_STATES = frozenset({STATE_BOOT_UP, STATE_STOPPED, STATE_OPERATIONAL, STATE_PRE_OPERATIONAL})
STATE_NAMES = {STATE_BOOT_UP: "boot-up", STATE_STOPPED: "stopped", STATE_OPERATIONAL: "operational",
               STATE_PRE_OPERATIONAL: "pre-operational"}

# -- bit fields ------------------------------------------------------------------------------------
#: ``din``: bit j-1 is the home switch of axis j (closed = 1); bit 3 the e-stop input (pressed = 1).
DIN_HOME = (0x01, 0x02, 0x04)
DIN_ESTOP_INPUT = 0x08
DIN_DEFINED = 0x0F

STATUS_ENABLED = 0x01
STATUS_ESTOP_LATCHED = 0x02
STATUS_WATCHDOG = 0x04
STATUS_ENCODER_ERROR = 0x08
STATUS_DEFINED = 0x0F

CTRL_ENABLE = 0x01
CTRL_ESTOP = 0x02
CTRL_CLEAR = 0x04
CTRL_DEFINED = 0x07

#: The DAC range [mV] (+-10 V).
MV_FULL_SCALE = 10000

#: The DAQ's heartbeat period [s] and its output watchdog [s].
HEARTBEAT_PERIOD_S = 0.1
WATCHDOG_TIMEOUT_S = 0.05

_I16 = (-0x8000, 0x7FFF)
_I32 = (-0x8000_0000, 0x7FFF_FFFF)
_U8 = (0, 0xFF)


# -- errors ------------------------------------------------------------------------------------
class CanFrameError(ValueError):
    """A frame or message field that is not valid CAN DAQ protocol version 1."""


class FrameLengthError(CanFrameError):
    """The data length does not match the message identified by the arbitration id."""


class UnknownIdError(CanFrameError):
    """The arbitration id belongs to no message of the protocol (or is not an 11-bit id)."""


class NodeIdError(CanFrameError):
    """The node id (from the arbitration id or a field) is outside 1..127 (0..127 for NMT)."""


class FieldRangeError(CanFrameError):
    """A field holds a value the protocol does not define (range, undefined bits, reserved byte)."""


# -- field checks ------------------------------------------------------------------------------
def _check_int(name: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise FieldRangeError(f"{name} = {value!r}: expected a whole number in {lo}..{hi}")


def _check_bits(name: str, value: object, defined: int) -> None:
    _check_int(name, value, *_U8)
    if value & ~defined:  # type: ignore[operator]
        raise FieldRangeError(f"{name} = 0x{value:02X}: bits 0x{value & ~defined & 0xFF:02X} are undefined "
                              f"in protocol version 1 (allowed mask 0x{defined:02X})")


def _check_node(value: object, *, allow_all: bool = False) -> None:
    lo = 0 if allow_all else NODE_MIN
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= NODE_MAX:
        raise NodeIdError(f"node = {value!r}: expected a node id in {lo}..{NODE_MAX}")


# -- messages ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Nmt:
    """Network management, host to DAQ: ``command`` (start / stop / reset) for ``node`` (0 = all)."""

    command: int
    node: int
    LENGTH: ClassVar[int] = 2

    def __post_init__(self) -> None:
        if self.command not in NMT_COMMANDS or isinstance(self.command, bool):
            raise FieldRangeError(f"NMT command = {self.command!r}: expected 0x01 start, 0x02 stop or 0x81 reset")
        _check_node(self.node, allow_all=True)

    def addresses(self, node_id: int) -> bool:
        """True when this command is meant for ``node_id`` (its own id or 0 = all)."""
        return self.node in (0, node_id)

    def encode(self) -> tuple[int, bytes]:
        return NMT_ID, bytes((self.command, self.node))


@dataclass(frozen=True)
class Sync:
    """Host to all: sample now; ``cycle`` (0..255) comes back as ``cycle_echo`` in ENC3_IO.

    ``cycle`` None is the standard CANopen SYNC without data (protocol v1.1): the node answers it
    with ``cycle_echo`` 0, and the host matches the replies by their arrival after the SYNC.
    """

    cycle: int | None
    LENGTH: ClassVar[int] = 1

    def __post_init__(self) -> None:
        if self.cycle is not None:
            _check_int("SYNC cycle", self.cycle, *_U8)

    def encode(self) -> tuple[int, bytes]:
        return SYNC_ID, b"" if self.cycle is None else bytes((self.cycle,))


@dataclass(frozen=True)
class Enc12:
    """DAQ to host: encoder counts of axes 1 and 2, latched at the SYNC."""

    node: int
    enc1: int
    enc2: int
    LENGTH: ClassVar[int] = 8

    def __post_init__(self) -> None:
        _check_node(self.node)
        _check_int("ENC12 enc1", self.enc1, *_I32)
        _check_int("ENC12 enc2", self.enc2, *_I32)

    def encode(self) -> tuple[int, bytes]:
        return ENC12_BASE + self.node, struct.pack("<ii", self.enc1, self.enc2)


@dataclass(frozen=True)
class Enc3Io:
    """DAQ to host: encoder 3, digital inputs, status bits and the echo of the SYNC's cycle."""

    node: int
    enc3: int
    din: int
    status: int
    cycle_echo: int
    LENGTH: ClassVar[int] = 8

    def __post_init__(self) -> None:
        _check_node(self.node)
        _check_int("ENC3_IO enc3", self.enc3, *_I32)
        _check_bits("ENC3_IO din", self.din, DIN_DEFINED)
        _check_bits("ENC3_IO status", self.status, STATUS_DEFINED)
        _check_int("ENC3_IO cycle_echo", self.cycle_echo, *_U8)

    def encode(self) -> tuple[int, bytes]:
        return ENC3_IO_BASE + self.node, struct.pack("<iBBBB", self.enc3, self.din, self.status,
                                                     self.cycle_echo, 0)


@dataclass(frozen=True)
class Dac:
    """Host to DAQ: output voltages [mV] of axes 1..3, ``ctrl`` bits and a frame counter ``seq``.

    ``dac_mv`` may hold any int16; the DAQ clamps it to +-10000 mV (:func:`clamp_mv`).
    """

    node: int
    dac_mv: tuple[int, int, int]
    ctrl: int
    seq: int
    LENGTH: ClassVar[int] = 8

    def __post_init__(self) -> None:
        _check_node(self.node)
        if not isinstance(self.dac_mv, tuple) or len(self.dac_mv) != 3:
            raise FieldRangeError(f"DAC dac_mv = {self.dac_mv!r}: expected a tuple of 3 values")
        for j, mv in enumerate(self.dac_mv):
            _check_int(f"DAC dac_mv[{j}]", mv, *_I16)
        _check_bits("DAC ctrl", self.ctrl, CTRL_DEFINED)
        _check_int("DAC seq", self.seq, *_U8)

    def encode(self) -> tuple[int, bytes]:
        return DAC_BASE + self.node, struct.pack("<hhhBB", *self.dac_mv, self.ctrl, self.seq)


@dataclass(frozen=True)
class Heartbeat:
    """DAQ to host, every 100 ms from boot: the node's NMT ``state``."""

    node: int
    state: int
    LENGTH: ClassVar[int] = 1

    def __post_init__(self) -> None:
        _check_node(self.node)
        if self.state not in NODE_STATES or isinstance(self.state, bool):
            raise FieldRangeError(f"HEARTBEAT state = {self.state!r}: expected 0x00 boot-up, 0x04 stopped, "
                                  "0x05 operational or 0x7F pre-operational")

    def encode(self) -> tuple[int, bytes]:
        return HEARTBEAT_BASE + self.node, bytes((self.state,))


Message = Union[Nmt, Sync, Enc12, Enc3Io, Dac, Heartbeat]

#: Per-node messages: (base id, class); the node is ``arbitration_id - base``.
_NODE_MESSAGES: tuple[tuple[int, type], ...] = (
    (ENC12_BASE, Enc12), (DAC_BASE, Dac), (ENC3_IO_BASE, Enc3Io), (HEARTBEAT_BASE, Heartbeat))


def _unpack_node_message(cls: type, node: int, data: bytes) -> Message:
    if cls is Enc12:
        enc1, enc2 = struct.unpack("<ii", data)
        return Enc12(node, enc1, enc2)
    if cls is Enc3Io:
        enc3, din, status, echo, reserved = struct.unpack("<iBBBB", data)
        if reserved:
            raise FieldRangeError(f"ENC3_IO reserved byte = 0x{reserved:02X}: must be 0 in protocol version 1")
        return Enc3Io(node, enc3, din, status, echo)
    if cls is Dac:
        d1, d2, d3, ctrl, seq = struct.unpack("<hhhBB", data)
        return Dac(node, (d1, d2, d3), ctrl, seq)
    return Heartbeat(node, data[0])


def decode(arbitration_id: int, data: bytes | bytearray | memoryview) -> Message:
    """Decode one frame.

    Raises:
        UnknownIdError: not an 11-bit id of this protocol.
        NodeIdError: a per-node id whose node is 0 (NMT's node field is checked the same way).
        FrameLengthError: the data length is not the message's length.
        FieldRangeError: an undefined command, state, bit or a non-zero reserved byte.
    """
    if isinstance(arbitration_id, bool) or not isinstance(arbitration_id, int) \
            or not 0 <= arbitration_id <= MAX_ARBITRATION_ID:
        raise UnknownIdError(f"arbitration id {arbitration_id!r}: expected an 11-bit id 0x000..0x7FF")
    try:
        raw = bytes(data)
    except (TypeError, ValueError) as exc:
        raise FrameLengthError(f"id 0x{arbitration_id:03X}: data {data!r} is not bytes") from exc
    if arbitration_id == NMT_ID:
        _check_length("NMT", arbitration_id, raw, Nmt.LENGTH)
        return Nmt(raw[0], raw[1])
    if arbitration_id == SYNC_ID:
        if not raw:                 # v1.1: a CANopen SYNC without the counter byte
            return Sync(None)
        _check_length("SYNC", arbitration_id, raw, Sync.LENGTH)
        return Sync(raw[0])
    for base, cls in _NODE_MESSAGES:
        if base <= arbitration_id <= base + NODE_MAX:
            node = arbitration_id - base
            name = cls.__name__.upper()
            if node < NODE_MIN:
                raise NodeIdError(f"{name} id 0x{arbitration_id:03X}: node 0 is not a valid node "
                                  f"(expected 0x{base + NODE_MIN:03X}..0x{base + NODE_MAX:03X})")
            _check_length(name, arbitration_id, raw, cls.LENGTH)
            return _unpack_node_message(cls, node, raw)
    raise UnknownIdError(f"arbitration id 0x{arbitration_id:03X} is not a CAN DAQ message "
                         "(NMT 0x000, SYNC 0x080, ENC12 0x180+N, DAC 0x200+N, ENC3_IO 0x280+N, HEARTBEAT 0x700+N)")


def decode_lenient(arbitration_id: int, data: bytes | bytearray | memoryview) -> tuple[Message, str]:
    """:func:`decode` as the host reads the node's frames: in ENC3_IO the bits version 1 leaves
    undefined (din and status bits 4-7) and the reserved byte are ignored, not errors (a later
    node may use them).  Returns the message and what was ignored ("" when nothing was).

    Raises:
        CanFrameError: as :func:`decode` for everything else (length, id, node, defined fields).
    """
    raw = bytes(data) if isinstance(data, (bytes, bytearray, memoryview)) else data
    if (isinstance(arbitration_id, int) and ENC3_IO_BASE + NODE_MIN <= arbitration_id <= ENC3_IO_BASE + NODE_MAX
            and isinstance(raw, bytes) and len(raw) == Enc3Io.LENGTH):
        din, status, reserved = raw[4], raw[5], raw[7]
        ignored = []
        if din & ~DIN_DEFINED:
            ignored.append(f"din bits 0x{din & ~DIN_DEFINED & 0xFF:02X}")
        if status & ~STATUS_DEFINED:
            ignored.append(f"status bits 0x{status & ~STATUS_DEFINED & 0xFF:02X}")
        if reserved:
            ignored.append(f"reserved byte 0x{reserved:02X}")
        if ignored:
            masked = raw[:4] + bytes((din & DIN_DEFINED, status & STATUS_DEFINED, raw[6], 0))
            return decode(arbitration_id, masked), ", ".join(ignored)
    return decode(arbitration_id, data), ""


def _check_length(name: str, arbitration_id: int, data: bytes, expected: int) -> None:
    if len(data) != expected:
        raise FrameLengthError(f"{name} (id 0x{arbitration_id:03X}): {len(data)} data bytes, expected {expected}")


# -- unit conversions shared by the driver and the emulator -----------------------------------------
def clamp_mv(mv: int) -> int:
    """What the DAQ applies for a requested output [mV]: clamped to +-10000 mV."""
    return max(-MV_FULL_SCALE, min(MV_FULL_SCALE, int(mv)))


def u_to_mv(u: Sequence[float], mv_per_u: float, mv_limit: float) -> tuple[int, int, int]:
    """Normalised command u [-] per axis to DAC millivolts, limited to +-``mv_limit`` (<= 10000).

    A non-finite u gives 0 mV (never full output).
    """
    limit = min(float(mv_limit), MV_FULL_SCALE)
    out = []
    for v in u[:3]:
        mv = float(v) * mv_per_u
        out.append(int(round(max(-limit, min(limit, mv)))) if math.isfinite(mv) else 0)
    return out[0], out[1], out[2]


def mv_to_u(mv: Sequence[int], mv_per_u: float) -> tuple[float, float, float]:
    """DAC millivolts per axis back to the normalised command u [-]."""
    return mv[0] / mv_per_u, mv[1] / mv_per_u, mv[2] / mv_per_u
