"""The ``scorbot-serial`` driver: the Scorbot serial box (protocol v1, docs/protocol-serial.md).

One request, one reply: every call sends a request and waits, up to ``reply_timeout_s``, for the
reply carrying the request's ``seq``.  A reply with another ``seq`` is a late answer to an
earlier request and is discarded.  A miss is retried at once (after a 0x00 so that the box drops
any partial frame); ``max_consecutive_misses`` misses in a row raise
:class:`~drivers.base.DriverTimeout`.  A call therefore takes at most
``max_consecutive_misses * reply_timeout_s`` plus one poll interval.

Per cycle: :meth:`ScorbotSerialDriver.read` is READ -> STATE; :meth:`~ScorbotSerialDriver.write`
is ESTOP (when asked, and nothing else), ENABLE when the enable state changes (or the box lost
it with no fault to explain why, or an earlier ENABLE went unanswered), then COMMAND with the duty.

Retries re-send a request whose reply only was lost; every request is harmless to repeat:
READ, COMMAND, ENABLE, ESTOP and SET_WATCHDOG set levels; CLEAR clears only latches whose cause is
gone and enables nothing; ZERO re-zeroes a few milliseconds later, moving the zero by the joint's
motion in between (homing zeroes at the back-off speed: 0.02 rad/s x 2 x 3 ms, under one count).  ``u`` -> duty per mille:
``round(to_device_u(u) * duty_permille_per_u)`` (the motor direction applied) limited to ``+-duty_limit_permille``.

Deadlines use the monotonic wall clock, not the injected ``clock``: the box is real hardware and
answers in real time.  pyserial is imported in :meth:`~ScorbotSerialDriver.open` only.
"""
from __future__ import annotations

import dataclasses
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from config.schema import spec
from controller.arm import ArmConfig
from drivers import serial_codec as wire
from drivers.base import Command, Driver, DriverIOError, DriverTimeout, Feedback, Vec3, driver_options


@dataclass(frozen=True)
class SerialBoxOptions:
    """Options of the serial box driver (``config/drivers/scorbot-serial.yaml``)."""

    port: str = spec(doc="device path (/dev/ttyACM0, /dev/serial/by-id/...) or any pyserial URL")
    baudrate: int = spec(1_000_000, gt=0, le=20_000_000, doc="UART baud rate (ignored by USB CDC-ACM)")
    reply_timeout_s: float | None = spec(None, gt=0.0, le=1.0,
                                         doc="deadline of one reply [s]; null: a fraction of the loop period "
                                             "(drivers.base.REPLY_DEADLINE_FRACTION)")
    open_timeout_s: float = spec(0.5, gt=0.0, le=10.0,
                                 doc="deadline of the INFO reply to HELLO at open (a USB box may still boot) [s]")
    max_consecutive_misses: int = spec(3, ge=1, le=100, doc="missed replies in a row that raise TimeoutError")
    watchdog_ms: int = spec(50, ge=wire.WATCHDOG_MIN_MS, le=wire.WATCHDOG_MAX_MS,
                            doc="box watchdog sent with SET_WATCHDOG at open [ms]")
    duty_permille_per_u: float = spec(1000.0, gt=0.0, le=1000.0, doc="duty per mille for u = 1")
    duty_limit_permille: int = spec(500, ge=0, le=wire.DUTY_FULL_SCALE_PERMILLE,
                                    doc="largest |duty| sent (500: a 24 V box on 12 V motors)")
    require_firmware_prefix: str | None = spec(None, doc="refuse a box whose INFO firmware does not start with this")
    write_timeout_s: float = spec(0.05, gt=0.0, le=5.0, doc="deadline of writing one frame to the port [s]")

    def __post_init__(self) -> None:
        if not self.port.strip():
            raise ValueError("port must name a device or a pyserial URL")


def build_options(options: Mapping[str, Any] | SerialBoxOptions | None) -> SerialBoxOptions:
    """``SerialBoxOptions`` from a plain mapping (or pass one through); see drivers.base.driver_options."""
    return driver_options(SerialBoxOptions, options, "scorbot-serial")


class BoxError(DriverIOError):
    """The box answered a request with ERROR.  ``code`` is a :class:`serial_codec.ErrorCode`."""

    def __init__(self, port: str, request: wire.Message, code: int) -> None:
        self.port, self.request, self.code = port, request, code
        super().__init__(f"{port}: the box refused {request.TYPE.name} with ERROR {code} "
                         f"({wire.error_meaning(code)})")

    def __reduce__(self) -> tuple:   # pickle by the constructor's arguments (a worker's error crosses processes)
        return type(self), (self.port, self.request, self.code), self.__dict__


class ProtocolMismatch(DriverIOError):
    """The device is not a serial box of protocol 1 with 3 axes (or not the required firmware)."""


class ScorbotSerialDriver(Driver):
    """The driver contract over the serial box.

    Args:
        arm: the arm config (counts per rad and directions of the encoders, u_max).
        options: a mapping of :class:`SerialBoxOptions` keys or a ``SerialBoxOptions``.
        clock: accepted for the contract; the box keeps its own time (``Feedback.device_time_s``).

    Raises:
        ValueError: bad options (``config.ConfigError``), naming the option.
    """

    name = "scorbot-serial"

    def __init__(self, arm: ArmConfig, options: Mapping[str, Any] | SerialBoxOptions | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        super().__init__(arm, None, clock)
        self.options = build_options(options)
        self.info: wire.Info | None = None
        #: why the last close could not power off or release the port cleanly (None: it could)
        self.close_error: str | None = None
        self._serial: Any = None
        self._parser = wire.FrameParser(on_reject=self._on_reject)
        self._inbox: deque[wire.Message] = deque()
        self._seq = 0
        self._enable_requested: bool | None = False   # None: unknown (an ENABLE went unanswered)
        self._last_state: wire.State | None = None
        self._stale_replies = 0
        self._in_doubt = False        # a call failed: replies may be in flight, resync before the next
        self._port_lost = False       # the port failed while open: clear_faults reopens it
        self._last_reject: str | None = None
        self._resyncs = 0
        self._reopens = 0
        self._poll_s = 0.0005

    def timeout_settings(self) -> str:
        o = self.options
        return self.describe_deadline("reply_timeout_s", o.reply_timeout_s, o.max_consecutive_misses)

    @property
    def reply_timeout_s(self) -> float:
        """The deadline of one reply [s]: the option, or a fraction of the loop period."""
        return self.reply_deadline_s(self.options.reply_timeout_s)

    @property
    def u_limit(self) -> Vec3:
        """The arm's u_max, further limited by what the duty limit lets through."""
        o = self.options
        cap = o.duty_limit_permille / o.duty_permille_per_u
        return tuple(min(v, cap) for v in self.arm.limits.u_max)  # type: ignore[return-value]

    @property
    def last_state(self) -> wire.State | None:
        """The last STATE the box sent (for status displays and tests)."""
        return self._last_state

    # -- lifecycle ------------------------------------------------------------------------------
    def open(self) -> None:
        """Open the port, check the box (HELLO -> INFO), set its watchdog, power everything off.

        A box that refuses ENABLE 0 with ERROR 4 (it still holds a latch, e.g. the watchdog of a
        daemon that crashed) opens: its axes are off, and the first STATE names the latch.

        Raises:
            ValueError: pyserial rejects the port URL or a port setting (naming the port).
            DriverIOError: the port cannot be opened, or the device is not a protocol-1 box with
                3 axes and the required firmware (:class:`ProtocolMismatch`), or it answers ERROR.
            DriverTimeout: the box does not answer.
        """
        if self._open:
            return
        self._connect()
        self._open = True

    def _connect(self) -> None:
        """Open the port and shake hands; on any failure the port is closed again."""
        import serial  # the driver's library, imported on open only

        o = self.options
        # how long one blocking read may wait: bounds the overshoot past a deadline
        self._poll_s = max(0.0005, min(self.reply_timeout_s / 4.0, 0.005))
        try:
            # exclusive: a second process opening the box would interleave commands to the arm
            port = serial.serial_for_url(o.port, baudrate=o.baudrate, timeout=self._poll_s,
                                         write_timeout=o.write_timeout_s, exclusive=True)
        except ValueError as exc:
            raise ValueError(f"scorbot-serial option port = {o.port!r}: {exc}") from exc
        except OSError as exc:  # SerialException is an OSError
            raise DriverIOError(f"{o.port}: cannot open the serial box port: {exc}") from exc
        self._serial = port
        try:
            self._io(port.reset_input_buffer)
            self._io(port.reset_output_buffer)
            self._parser.reset()
            self._inbox.clear()
            self._send(b"\x00")  # ends any partial frame the box holds
            self.info = self._check_info(self._request(wire.Hello(), timeout_s=o.open_timeout_s))
            self._request(wire.SetWatchdog(o.watchdog_ms))
            self._request(wire.Enable(0), refusal_ok=True)
            self._enable_requested = False
        except BaseException:
            self._close_port()
            raise
        self._port_lost = self._in_doubt = False

    def close(self) -> None:
        """Best effort ENABLE 0, then close the port.  Safe to call twice."""
        if self._serial is None:
            self._open = self._port_lost = False
            return
        try:
            if self._open:
                self._request(wire.Enable(0), refusal_ok=True)
        except (OSError, TimeoutError) as exc:  # best effort: the link may be the reason we close
            self.close_error = str(exc)
        finally:
            self._open = False
            self._close_port()

    # -- the cycle --------------------------------------------------------------------------------
    def read(self) -> Feedback:
        """READ -> STATE, in SI units.

        Raises:
            DriverTimeout: no reply ``max_consecutive_misses`` times in a row.
            DriverIOError: the port failed, the driver is not open, or the box answered ERROR.
        """
        state = self._request(wire.Read())
        self.stats.cycles += 1
        return self._feedback(state)

    def write(self, command: Command) -> None:
        """Apply ``command``: ESTOP, or ENABLE on a change, then COMMAND with the duty.

        An ENABLE the box refuses with ERROR 4 (a latched fault or the e-stop input) is not an
        error: the axes stay off, which the next Feedback shows.

        Raises:
            DriverTimeout, DriverIOError (see :meth:`read`); BoxError for any other ERROR.
        """
        if command.estop:
            self._request(wire.Estop())
            self._enable_requested = False
            return
        want = bool(command.enable)
        if want != self._enable_requested or (want and self._box_lost_enable()):
            # Unknown until the box answers: an ENABLE whose replies were all lost may have been
            # applied, and the next safe write must then send ENABLE 0 (it kept the axes on).
            self._enable_requested = None
            self._request(wire.Enable(wire.AXIS_MASK_ALL if want else 0), refusal_ok=True)
            self._enable_requested = want
        u = self.to_device_u(command.u) if want else (0.0, 0.0, 0.0)
        self._request(wire.Command(self.duty_permille(u)))

    def duty_permille(self, u: Sequence[float]) -> tuple[int, int, int]:
        """The duty per mille sent for ``u`` [-] (already clamped to ``u_limit``)."""
        o = self.options
        lim = o.duty_limit_permille
        return tuple(max(-lim, min(lim, int(round(v * o.duty_permille_per_u)))) for v in u)  # type: ignore[return-value]

    # -- explicit device operations -------------------------------------------------------------
    def clear_faults(self) -> None:
        """CLEAR: the box clears the latches whose cause is gone and enables nothing.

        When the port failed while open (the box was unplugged), the port is opened again first
        (the same path: a udev name follows the box to its new device node) and the box checked
        as at :meth:`open`, its axes off.

        Raises:
            DriverIOError: the port is still gone (naming it and why), or the link failed.
            DriverTimeout: the box does not answer.
        """
        if self._port_lost and self._open:
            try:
                self._connect()
            except DriverIOError as exc:
                raise DriverIOError(f"the box is still gone ({exc}); plug it in, then reset again") from exc
            self._reopens += 1
            self.stats.extra["reopens"] = self._reopens
        self._request(wire.Clear())

    def zero_encoders(self, joints: Sequence[int]) -> None:
        """ZERO the counters of ``joints`` (1-based).

        Raises:
            ValueError: a joint is not 1, 2 or 3.
        """
        mask = 0
        for j in joints:
            if isinstance(j, bool) or not isinstance(j, int) or not 1 <= j <= 3:
                raise ValueError(f"joint must be 1, 2 or 3, got {j!r}")
            mask |= 1 << (j - 1)
        self._request(wire.Zero(mask))

    # -- internals: one request -------------------------------------------------------------------
    def _request(self, msg: wire.Message, *, timeout_s: float | None = None,
                 refusal_ok: bool = False) -> wire.Message:
        """Send ``msg`` with a fresh seq and return its reply (STATE or INFO, or ERROR 4 when
        ``refusal_ok``), retrying misses.  After a call that failed, the link is resynchronised
        first (:meth:`_resync`)."""
        if self._serial is None:
            if self._port_lost:
                raise DriverIOError(f"{self.options.port}: the serial box port failed earlier; "
                                    "scorbotctl reset opens it again once the box is back")
            raise DriverIOError(f"{self.options.port}: scorbot-serial driver is not open")
        if self._in_doubt and not isinstance(msg, wire.Hello):
            self._resync()
        o = self.options
        timeout_s = self.reply_timeout_s if timeout_s is None else timeout_s
        self._last_reject = None
        rejected_before = self._parser.stats.dropped
        for attempt in range(o.max_consecutive_misses):
            self._seq = (self._seq + 1) & 0xFF
            out = dataclasses.replace(msg, seq=self._seq)
            self._send((b"\x00" if attempt else b"") + out.encode())
            reply = self._await_reply(self._seq, time.monotonic() + timeout_s, isinstance(msg, wire.Hello))
            if reply is not None:
                return self._check_reply(out, reply, refusal_ok)
            self.stats.timeouts += 1
            if attempt + 1 < o.max_consecutive_misses:
                self.stats.retries += 1
        # Replies to these requests may still arrive (a stalled box answers its backlog): the
        # next call resynchronises instead of trusting seq numbers that may have wrapped.
        self._in_doubt = True
        rejected = self._parser.stats.dropped - rejected_before
        why = ""
        if rejected:
            why = f"; {rejected} frame(s) from the box were rejected"
            if self._last_reject:
                why += f", the last: {self._last_reject}"
        raise DriverTimeout(f"{o.port}: no reply to {msg.TYPE.name} within {timeout_s:g} s, "
                            f"{o.max_consecutive_misses} times in a row{why}")

    def _resync(self) -> None:
        """Bring the link back in step after a failed call: drop what was received, end any
        partial frame, HELLO until the INFO with our seq (the box answers in order, so every
        late reply to an earlier request came before it), then SET_WATCHDOG again (a box that
        rebooted is back at 50 ms).  The enable state is unknown afterwards: the next write
        sends ENABLE.

        Raises:
            DriverTimeout: the box still does not answer (the link stays in doubt).
            ProtocolMismatch: another device answers now.
        """
        self._io(self._serial.reset_input_buffer)
        self._parser.reset()
        self._inbox.clear()
        self._send(b"\x00")
        budget_s = self.options.max_consecutive_misses * self.reply_timeout_s
        self.info = self._check_info(self._request(wire.Hello(), timeout_s=budget_s))
        self._in_doubt = False
        self._resyncs += 1
        self.stats.extra["resyncs"] = self._resyncs
        self._enable_requested = None
        self._request(wire.SetWatchdog(self.options.watchdog_ms))

    def _await_reply(self, seq: int, deadline: float, hello: bool = False) -> wire.Message | None:
        """The reply with ``seq``, or None at the deadline.  For a HELLO a STATE is never the
        reply (only a late answer to an earlier request whose seq has wrapped onto ours)."""
        port = self._serial
        while True:
            while self._inbox:
                m = self._inbox.popleft()
                if m.seq == seq and not (hello and isinstance(m, wire.State)):
                    return m
                self._stale_replies += 1
                self.stats.extra["stale_replies"] = self._stale_replies
            if time.monotonic() >= deadline:
                return None
            data = self._io(lambda: port.read(max(1, port.in_waiting)))
            if data:
                self._inbox.extend(self._parser.feed(data))
                self._update_stats()

    def _check_reply(self, request: wire.Message, reply: wire.Message, refusal_ok: bool) -> wire.Message:
        if isinstance(reply, wire.Error):
            if refusal_ok and reply.code == wire.ErrorCode.NOT_ALLOWED_NOW:
                return reply
            raise BoxError(self.options.port, request, reply.code)
        expected = wire.Info if isinstance(request, wire.Hello) else wire.State
        if not isinstance(reply, expected):
            raise DriverIOError(f"{self.options.port}: {request.TYPE.name} was answered with "
                                f"{reply.TYPE.name}, expected {expected.TYPE.name}")
        if isinstance(reply, wire.State):
            self._last_state = reply
        return reply

    def _check_info(self, info: wire.Message) -> wire.Info:
        assert isinstance(info, wire.Info)  # _check_reply guarantees it for HELLO
        o = self.options
        if info.protocol != wire.PROTOCOL_VERSION or info.axes != wire.AXES:
            raise ProtocolMismatch(
                f"{o.port}: the device speaks protocol {info.protocol} with {info.axes} axes "
                f"(firmware {info.firmware!r}); scorbot-serial needs protocol "
                f"{wire.PROTOCOL_VERSION} with {wire.AXES} axes")
        prefix = o.require_firmware_prefix
        if prefix is not None and not info.firmware.startswith(prefix):
            raise ProtocolMismatch(f"{o.port}: firmware {info.firmware!r} does not start with "
                                   f"{prefix!r} (option require_firmware_prefix)")
        return info

    def _box_lost_enable(self) -> bool:
        """The box reports axes off although enabling was asked for and nothing explains it
        (it was power-cycled, or its latches were cleared): ask again."""
        s = self._last_state
        if s is None:
            return False
        off = (s.status & wire.STATUS_ENABLED_MASK) != wire.STATUS_ENABLED_MASK
        blocked = s.status & (wire.STATUS_LATCHED_MASK | wire.STATUS_ESTOP_INPUT)
        return off and not blocked

    def _feedback(self, s: wire.Message) -> Feedback:
        assert isinstance(s, wire.State)  # _check_reply guarantees it for READ
        per_u = self.options.duty_permille_per_u
        return Feedback(
            q_rad=self.counts_to_rad(s.counts),
            counts=s.counts,
            home_switch=tuple(bool(s.switches >> j & 1) for j in range(3)),  # type: ignore[arg-type]
            estop_input=bool(s.status & wire.STATUS_ESTOP_INPUT),
            enabled=tuple(bool(s.status >> j & 1) for j in range(3)),  # type: ignore[arg-type]
            faults=frozenset(name for bit, name in wire.LATCHED_FAULT_NAMES.items() if s.status & bit),
            device_time_s=s.time_us * 1e-6,
            output=self.from_device_u((s.duty[0] / per_u, s.duty[1] / per_u, s.duty[2] / per_u)),
        )

    # -- internals: the port ----------------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        port = self._serial
        self._io(lambda: port.write(data))

    def _io(self, op: Callable[[], Any]) -> Any:
        """Run one pyserial call; its failures become DriverIOError naming the port."""
        try:
            return op()
        except DriverIOError:
            raise
        except OSError as exc:  # SerialException, SerialTimeoutException, EIO
            if isinstance(exc, _write_timeout_type()):
                # The port is there but did not take the frame in time (a full buffer, a busy
                # host): a miss like an unanswered request, within the daemon's miss span.
                self._in_doubt = True
                raise DriverTimeout(f"{self.options.port}: writing to the serial box timed out after "
                                    f"{self.options.write_timeout_s:g} s (option write_timeout_s)") from exc
            if self._open:
                # The device went away (unplugged, box reset): drop the port; reset reopens it.
                self._port_lost = True
                self._close_port()
                raise DriverIOError(f"{self.options.port}: serial I/O failed: {exc}; the port is closed, "
                                    "scorbotctl reset opens it again once the box is back") from exc
            raise DriverIOError(f"{self.options.port}: serial I/O failed: {exc}") from exc

    def _on_reject(self, payload: bytes, exc: wire.CodecError) -> None:
        """A CRC-valid frame that does not decode: kept to name it if the call then times out."""
        self._last_reject = f"{type(exc).__name__}: {exc}"

    def _update_stats(self) -> None:
        p = self._parser.stats
        self.stats.dropped_frames = p.dropped
        self.stats.extra.update(stale_replies=self._stale_replies, bad_crc=p.bad_crc,
                                bad_cobs=p.bad_cobs, bad_length=p.bad_length,
                                unknown_type=p.unknown_type, overlong=p.overlong)

    def _close_port(self) -> None:
        port, self._serial = self._serial, None
        if port is not None:
            try:
                port.close()
            except OSError as exc:  # closing a port whose device vanished
                self.close_error = str(exc)


def _write_timeout_type() -> type[BaseException]:
    """pyserial's write timeout (the port is still there: a full buffer, not a lost device)."""
    import serial

    return serial.SerialTimeoutException
