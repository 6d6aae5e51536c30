"""Wire codec of the Scorbot serial box, protocol version 1 (docs/protocol-serial.md).

Pure functions and frozen dataclasses, shared by the driver (``drivers/serial_box.py``) and the
emulator (``drivers/emulators/serial_box.py``) so both sides agree byte for byte.

A frame on the wire is ``COBS(payload + crc16_le(payload))`` followed by one ``0x00``.  The
payload is ``type: u8, seq: u8, body`` and at most :data:`MAX_PAYLOAD` bytes.  The CRC is
CRC-16/CCITT-FALSE.  All integers are little-endian.

Errors: every decoding problem raises a :class:`CodecError` (a ``ValueError``) subclass that says
what was wrong; the subclasses carry the box's ERROR code where one applies, so the emulator
answers a bad request with the code the protocol prescribes.
"""
from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import ClassVar

PROTOCOL_VERSION = 1
AXES = 3
#: Largest payload (type + seq + body) in bytes.
MAX_PAYLOAD = 64
#: Largest COBS-encoded frame without its delimiter: payload + crc plus COBS overhead.
MAX_ENCODED_FRAME = MAX_PAYLOAD + 2 + 1
FIRMWARE_MAX_LEN = 16
DUTY_FULL_SCALE_PERMILLE = 1000
WATCHDOG_MIN_MS = 10
WATCHDOG_MAX_MS = 1000
#: Valid bits of an ENABLE or ZERO mask (bit j-1 = axis j).
AXIS_MASK_ALL = 0b111

# -- status bits of STATE ----------------------------------------------------------------------
STATUS_AXIS1_ENABLED = 1 << 0
STATUS_AXIS2_ENABLED = 1 << 1
STATUS_AXIS3_ENABLED = 1 << 2
STATUS_ESTOP_INPUT = 1 << 3
STATUS_ESTOP_LATCHED = 1 << 4
STATUS_WATCHDOG_TRIPPED = 1 << 5
STATUS_AMPLIFIER_FAULT = 1 << 6
STATUS_OVERCURRENT = 1 << 7
STATUS_SUPPLY_LOW = 1 << 8
STATUS_ENABLED_MASK = STATUS_AXIS1_ENABLED | STATUS_AXIS2_ENABLED | STATUS_AXIS3_ENABLED
#: Latched status bits -> fault names of ``drivers.base.DEVICE_FAULTS``.
LATCHED_FAULT_NAMES: dict[int, str] = {
    STATUS_ESTOP_LATCHED: "estop",
    STATUS_WATCHDOG_TRIPPED: "watchdog",
    STATUS_AMPLIFIER_FAULT: "amplifier",
    STATUS_OVERCURRENT: "overcurrent",
}
STATUS_LATCHED_MASK = sum(LATCHED_FAULT_NAMES)


class MessageType(IntEnum):
    HELLO = 0x01
    READ = 0x02
    COMMAND = 0x03
    ENABLE = 0x04
    ZERO = 0x05
    ESTOP = 0x06
    CLEAR = 0x07
    SET_WATCHDOG = 0x08
    INFO = 0x81
    STATE = 0x82
    ERROR = 0x8F


class ErrorCode(IntEnum):
    BAD_LENGTH = 1
    UNKNOWN_TYPE = 2
    VALUE_OUT_OF_RANGE = 3
    NOT_ALLOWED_NOW = 4


ERROR_MEANINGS: dict[int, str] = {
    ErrorCode.BAD_LENGTH: "bad length",
    ErrorCode.UNKNOWN_TYPE: "unknown type",
    ErrorCode.VALUE_OUT_OF_RANGE: "value out of range",
    ErrorCode.NOT_ALLOWED_NOW: "not allowed now",
}


def error_meaning(code: int) -> str:
    """Human text of a box ERROR code (unknown codes are named as such)."""
    return ERROR_MEANINGS.get(code, f"unknown error code {code}")


# -- errors ---------------------------------------------------------------------------------------

class CodecError(ValueError):
    """A frame or payload cannot be decoded, or a message value cannot be encoded.

    Attributes: ``error_code`` (the box's ERROR code for this problem, or None when the frame
    cannot be answered at all), ``msg_type`` and ``seq`` of the offending payload when known.
    """

    error_code: ClassVar[int | None] = None

    def __init__(self, text: str, *, msg_type: int | None = None, seq: int | None = None) -> None:
        super().__init__(text)
        self.msg_type, self.seq = msg_type, seq


class BadCobs(CodecError):
    """The COBS encoding of a frame is invalid (a code byte points past the end, a zero inside)."""


class BadCrc(CodecError):
    """The CRC of a frame does not match its payload."""


class BadLength(CodecError):
    """A frame, payload or body has the wrong length for its type."""

    error_code = ErrorCode.BAD_LENGTH


class UnknownType(CodecError):
    """The payload's type byte is not a message of this protocol."""

    error_code = ErrorCode.UNKNOWN_TYPE


class ValueOutOfRange(CodecError):
    """A field is outside its wire type or its protocol range."""

    error_code = ErrorCode.VALUE_OUT_OF_RANGE


# -- CRC-16/CCITT-FALSE -------------------------------------------------------------------------

def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0 (``123456789`` -> 0x29B1)."""
    crc = 0xFFFF
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]
    return crc


# -- COBS ---------------------------------------------------------------------------------------

def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing; the result has no zero byte and no delimiter.

    A block of 254 non-zero bytes at the very end is not followed by an empty block (as in the
    reference vectors of Cheshire & Baker and Wikipedia).
    """
    out = bytearray()
    block = bytearray()
    n = len(data)
    for i, b in enumerate(data):
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
            continue
        block.append(b)
        if len(block) == 254:
            out.append(0xFF)
            out += block
            block.clear()
            if i == n - 1:
                return bytes(out)
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Inverse of :func:`cobs_encode` (input without the delimiter).

    Raises:
        BadCobs: empty input, a zero byte inside, or a code byte that points past the end.
    """
    if not data:
        raise BadCobs("empty COBS frame")
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise BadCobs(f"zero byte inside a COBS frame at offset {i}")
        end = i + code
        if end > n:
            raise BadCobs(f"COBS code 0x{code:02X} at offset {i} points past the end of the {n}-byte frame")
        block = data[i + 1:end]
        if 0 in block:
            raise BadCobs(f"zero byte inside a COBS frame at offset {i + 1 + block.index(0)}")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# -- frames ---------------------------------------------------------------------------------------

def encode_frame(payload: bytes) -> bytes:
    """The wire bytes of a payload: COBS(payload + crc16 LE) + 0x00.

    Raises:
        BadLength: the payload is shorter than type + seq or longer than :data:`MAX_PAYLOAD`.
    """
    if not 2 <= len(payload) <= MAX_PAYLOAD:
        raise BadLength(f"payload of {len(payload)} bytes; allowed 2..{MAX_PAYLOAD}")
    return cobs_encode(payload + struct.pack("<H", crc16_ccitt_false(payload))) + b"\x00"


def decode_frame(frame: bytes) -> bytes:
    """The payload of one frame given without its 0x00 delimiter.

    Raises:
        BadCobs, BadLength (payload shorter than 2 or longer than 64 bytes), BadCrc.
    """
    if len(frame) > MAX_ENCODED_FRAME:
        raise BadLength(f"frame of {len(frame)} encoded bytes; at most {MAX_ENCODED_FRAME}")
    raw = cobs_decode(frame)
    if not 4 <= len(raw) <= MAX_PAYLOAD + 2:
        raise BadLength(f"decoded frame of {len(raw)} bytes; need type, seq and crc, at most {MAX_PAYLOAD + 2}")
    payload, (crc,) = raw[:-2], struct.unpack("<H", raw[-2:])
    expected = crc16_ccitt_false(payload)
    if crc != expected:
        raise BadCrc(f"crc 0x{crc:04X} but the payload gives 0x{expected:04X}",
                     msg_type=payload[0], seq=payload[1])
    return payload


# -- messages -------------------------------------------------------------------------------------

def _check_int(name: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueOutOfRange(f"{name} = {value!r}; allowed {lo}..{hi}")


def _check_vec3(name: str, values: object, lo: int, hi: int) -> None:
    if not isinstance(values, tuple) or len(values) != AXES:
        raise ValueOutOfRange(f"{name} = {values!r}; expected a tuple of {AXES} whole numbers")
    for j, v in enumerate(values):
        _check_int(f"{name}[{j}]", v, lo, hi)


_I16 = (-0x8000, 0x7FFF)
_I32 = (-0x8000_0000, 0x7FFF_FFFF)


@dataclass(frozen=True)
class Message:
    """Base of every message: ``seq`` (u8) pairs a reply with its request.

    ``payload()`` gives type + seq + body; ``encode()`` the complete wire frame.  Construction
    checks every field against its wire type and protocol range (:class:`ValueOutOfRange`).
    """

    TYPE: ClassVar[MessageType]
    BODY: ClassVar[struct.Struct] = struct.Struct("<")
    seq: int = field(default=0, kw_only=True)

    def __post_init__(self) -> None:
        _check_int("seq", self.seq, 0, 0xFF)
        self._check()

    def _check(self) -> None:
        """Field checks of the subclass (raise ValueOutOfRange)."""

    def _body_values(self) -> tuple:
        return ()

    def body(self) -> bytes:
        return self.BODY.pack(*self._body_values())

    def payload(self) -> bytes:
        return bytes((self.TYPE, self.seq)) + self.body()

    def encode(self) -> bytes:
        """The wire frame (COBS, CRC and delimiter included)."""
        return encode_frame(self.payload())

    @classmethod
    def from_body(cls, body: bytes, seq: int) -> "Message":
        if len(body) != cls.BODY.size:
            raise BadLength(f"{cls.TYPE.name} body of {len(body)} bytes; expected {cls.BODY.size}",
                            msg_type=cls.TYPE, seq=seq)
        return cls._from_values(cls.BODY.unpack(body), seq)

    @classmethod
    def _from_values(cls, values: tuple, seq: int) -> "Message":
        return cls(*values, seq=seq)


@dataclass(frozen=True)
class Hello(Message):
    TYPE = MessageType.HELLO


@dataclass(frozen=True)
class Read(Message):
    TYPE = MessageType.READ


@dataclass(frozen=True)
class Estop(Message):
    TYPE = MessageType.ESTOP


@dataclass(frozen=True)
class Clear(Message):
    TYPE = MessageType.CLEAR


@dataclass(frozen=True)
class Command(Message):
    """Duty per axis [per mille of supply]; the box clamps to -1000..1000."""

    TYPE = MessageType.COMMAND
    BODY = struct.Struct("<3h")
    duty: tuple[int, int, int] = (0, 0, 0)

    def _check(self) -> None:
        _check_vec3("duty", self.duty, *_I16)

    def _body_values(self) -> tuple:
        return self.duty

    @classmethod
    def _from_values(cls, values: tuple, seq: int) -> "Message":
        return cls(tuple(values), seq=seq)


@dataclass(frozen=True)
class _OneIntMessage(Message):
    """A body of one integer field, named ``FIELD`` and limited to ``LIMITS``."""

    FIELD: ClassVar[str]
    LIMITS: ClassVar[tuple[int, int]]

    def _check(self) -> None:
        _check_int(self.FIELD, getattr(self, self.FIELD), *self.LIMITS)

    def _body_values(self) -> tuple:
        return (getattr(self, self.FIELD),)


@dataclass(frozen=True)
class _MaskMessage(_OneIntMessage):
    BODY = struct.Struct("<B")
    FIELD, LIMITS = "mask", (0, AXIS_MASK_ALL)
    mask: int = 0


@dataclass(frozen=True)
class Enable(_MaskMessage):
    """Powers axis j when bit j-1 is set; 0 powers all off."""

    TYPE = MessageType.ENABLE


@dataclass(frozen=True)
class Zero(_MaskMessage):
    """Zeroes the encoder counters of the axes in the mask."""

    TYPE = MessageType.ZERO


@dataclass(frozen=True)
class SetWatchdog(_OneIntMessage):
    TYPE = MessageType.SET_WATCHDOG
    BODY = struct.Struct("<H")
    FIELD, LIMITS = "timeout_ms", (WATCHDOG_MIN_MS, WATCHDOG_MAX_MS)
    timeout_ms: int = 50


def firmware_text(raw: bytes) -> str:
    """INFO's firmware bytes as text, read leniently (a receiver's rule, docs/protocol-serial.md):
    trailing NULs are padding (a C firmware sends a fixed 16-byte field) and are dropped; TAB and
    other whitespace become a space; any other byte outside printable ASCII becomes ``?``.  The
    text names the firmware for people and ``require_firmware_prefix``; a box is never refused
    over how it spells it."""
    out = []
    for b in raw.rstrip(b"\x00"):
        if 0x20 <= b < 0x7F:
            out.append(chr(b))
        elif b in (0x09, 0x0A, 0x0B, 0x0C, 0x0D):
            out.append(" ")
        else:
            out.append("?")
    return "".join(out)


@dataclass(frozen=True)
class Info(Message):
    """The box's identity: protocol version, number of axes, firmware (<= 16 printable ASCII)."""

    TYPE = MessageType.INFO
    BODY = struct.Struct("<BB")
    protocol: int = PROTOCOL_VERSION
    axes: int = AXES
    firmware: str = ""

    def _check(self) -> None:
        _check_int("protocol", self.protocol, 0, 0xFF)
        _check_int("axes", self.axes, 0, 0xFF)
        fw = self.firmware
        if (not isinstance(fw, str) or len(fw) > FIRMWARE_MAX_LEN
                or not all(0x20 <= ord(c) < 0x7F for c in fw)):
            raise ValueOutOfRange(f"firmware = {fw!r}; allowed up to {FIRMWARE_MAX_LEN} printable ASCII characters")

    def body(self) -> bytes:
        return self.BODY.pack(self.protocol, self.axes) + self.firmware.encode("ascii")

    @classmethod
    def from_body(cls, body: bytes, seq: int) -> "Message":
        if not cls.BODY.size <= len(body) <= cls.BODY.size + FIRMWARE_MAX_LEN:
            raise BadLength(f"INFO body of {len(body)} bytes; expected 2..{2 + FIRMWARE_MAX_LEN}",
                            msg_type=cls.TYPE, seq=seq)
        protocol, axes = cls.BODY.unpack(body[:2])
        return cls(protocol, axes, firmware_text(body[2:]), seq=seq)


@dataclass(frozen=True)
class State(Message):
    """A sample of the box.

    Attributes: ``time_us`` (box clock [us], wraps at 2^32), ``counts`` (encoder counts per axis),
    ``switches`` (bit j-1 = home switch of axis j closed), ``status`` (``STATUS_*`` bits),
    ``duty`` (as applied [per mille]).
    """

    TYPE = MessageType.STATE
    BODY = struct.Struct("<I3iBH3h")
    time_us: int = 0
    counts: tuple[int, int, int] = (0, 0, 0)
    switches: int = 0
    status: int = 0
    duty: tuple[int, int, int] = (0, 0, 0)

    def _check(self) -> None:
        _check_int("time_us", self.time_us, 0, 0xFFFF_FFFF)
        _check_vec3("counts", self.counts, *_I32)
        _check_int("switches", self.switches, 0, 0xFF)
        _check_int("status", self.status, 0, 0xFFFF)
        _check_vec3("duty", self.duty, *_I16)

    def _body_values(self) -> tuple:
        return (self.time_us, *self.counts, self.switches, self.status, *self.duty)

    @classmethod
    def _from_values(cls, values: tuple, seq: int) -> "Message":
        return cls(values[0], tuple(values[1:4]), values[4], values[5], tuple(values[6:9]), seq=seq)


@dataclass(frozen=True)
class Error(_OneIntMessage):
    """The box refused a request; ``code`` is an :class:`ErrorCode` (see :func:`error_meaning`)."""

    TYPE = MessageType.ERROR
    BODY = struct.Struct("<B")
    FIELD, LIMITS = "code", (0, 0xFF)
    code: int = ErrorCode.BAD_LENGTH


MESSAGE_CLASSES: dict[int, type[Message]] = {
    cls.TYPE: cls for cls in (Hello, Read, Command, Enable, Zero, Estop, Clear, SetWatchdog,
                              Info, State, Error)
}


def decode(payload: bytes) -> Message:
    """The message in a payload (type + seq + body, CRC already checked).

    Raises:
        BadLength: shorter than type + seq, longer than 64 bytes, or a body of the wrong size.
        UnknownType: the type byte is not in :class:`MessageType`.
        ValueOutOfRange: a field outside its protocol range (mask bits, watchdog, firmware text).
    """
    if not 2 <= len(payload) <= MAX_PAYLOAD:
        raise BadLength(f"payload of {len(payload)} bytes; allowed 2..{MAX_PAYLOAD}")
    msg_type, seq = payload[0], payload[1]
    cls = MESSAGE_CLASSES.get(msg_type)
    if cls is None:
        raise UnknownType(f"unknown message type 0x{msg_type:02X}", msg_type=msg_type, seq=seq)
    try:
        return cls.from_body(payload[2:], seq)
    except CodecError as exc:
        if exc.msg_type is None:
            exc.msg_type, exc.seq = msg_type, seq
        raise


# -- the push parser ------------------------------------------------------------------------------

@dataclass
class ParserStats:
    """Frames the parser dropped, by reason, and frames it delivered."""

    frames: int = 0
    bad_cobs: int = 0
    bad_crc: int = 0
    bad_length: int = 0
    unknown_type: int = 0
    bad_value: int = 0
    overlong: int = 0

    @property
    def dropped(self) -> int:
        return (self.bad_cobs + self.bad_crc + self.bad_length + self.unknown_type
                + self.bad_value + self.overlong)


_DROP_FIELD: dict[type[CodecError], str] = {
    BadCobs: "bad_cobs", BadCrc: "bad_crc", BadLength: "bad_length",
    UnknownType: "unknown_type", ValueOutOfRange: "bad_value",
}


class FrameParser:
    """Splits a byte stream into frames at 0x00 and checks them.

    ``feed`` never raises and never returns a frame with a bad CRC.  A frame longer than
    :data:`MAX_ENCODED_FRAME` is dropped as soon as it is too long (the buffer never grows past
    that) and the bytes up to the next 0x00 are skipped.  Empty frames (two delimiters in a row,
    a common way to resynchronise a link) are ignored without counting.

    Args:
        on_reject: optional callback given each CRC-valid payload that does not decode, with the
            error (the emulator answers it with an ERROR reply).  It must not raise.
    """

    def __init__(self, on_reject: Callable[[bytes, CodecError], None] | None = None) -> None:
        self.stats = ParserStats()
        self._buf = bytearray()
        self._skipping = False
        self._on_reject = on_reject

    def reset(self) -> None:
        """Forget a partial frame (e.g. after flushing the port)."""
        self._buf.clear()
        self._skipping = False

    def feed_payloads(self, data: bytes) -> list[bytes]:
        """The CRC-checked payloads completed by ``data``; bad frames are counted and dropped."""
        out: list[bytes] = []
        start = 0
        mv = bytes(data)
        while start < len(mv):
            end = mv.find(0, start)
            chunk = mv[start:] if end < 0 else mv[start:end]
            if not self._skipping:
                self._buf += chunk
                if len(self._buf) > MAX_ENCODED_FRAME:
                    self.stats.overlong += 1
                    self._buf.clear()
                    self._skipping = True
            if end < 0:
                break
            start = end + 1
            if self._skipping:
                self._skipping = False
                continue
            frame = bytes(self._buf)
            self._buf.clear()
            if not frame:
                continue
            try:
                out.append(decode_frame(frame))
            except CodecError as exc:
                self._count(exc)
        return out

    def feed(self, data: bytes) -> list[Message]:
        """The messages completed by ``data``, in order; undecodable frames are counted and dropped."""
        out: list[Message] = []
        for payload in self.feed_payloads(data):
            try:
                out.append(decode(payload))
            except CodecError as exc:
                self._count(exc)
                if self._on_reject is not None:
                    self._on_reject(payload, exc)
                continue
            self.stats.frames += 1
        return out

    def _count(self, exc: CodecError) -> None:
        name = _DROP_FIELD.get(type(exc), "bad_length")
        setattr(self.stats, name, getattr(self.stats, name) + 1)
