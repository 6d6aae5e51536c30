"""The serial box emulator: protocol v1 (docs/protocol-serial.md) over the simulated arm, on a pty.

The box's rules (power-up off, watchdog, e-stop latch, ENABLE refused while latched, CLEAR only
clearing causes that are gone, duty 0 on disabled axes) are :class:`drivers.sim_arm.SimArm`'s;
this module maps bytes onto them with the same codec as the driver.  The arm advances to the
emulator's monotonic time at each request and at least every ``tick_s`` while the host is silent,
so the watchdog trips on time.

Differences from a real box: axes are enabled all together (an ENABLE mask other than 0 and
0b111 is answered with ERROR 3), the "encoder" latch of SimArm has no status bit (it only shows
as a refused ENABLE), and "supply low" is never reported.

Use from tests: ``h = start_emulator_thread(arm)`` then open the driver on ``h.device_path``;
``h.sim.faults`` injects faults, ``h.inject(b"...")`` puts raw bytes on the box-to-host wire,
``h.stop()`` ends it.  From a shell: ``scorbot-box-emulator`` prints the pty path and serves
until SIGINT or SIGTERM.
"""
from __future__ import annotations

import argparse
import errno
import math
import os
import select
import signal
import sys
import threading
import time
import tty
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from config.schema import ConfigError, build, spec
from controller.arm import ArmConfig
from drivers import serial_codec as wire
from drivers.sim_arm import SimArm, SimArmOptions

#: The box's watchdog at power-up (protocols.md "Box behaviour") [s].
POWER_UP_WATCHDOG_S = 0.05


@dataclass(frozen=True)
class BoxEmulatorOptions:
    """How the emulated box identifies itself and converts duty."""

    duty_permille_per_u: float = spec(1000.0, gt=0.0, le=1000.0,
                                      doc="duty per mille that the arm sees as u = 1 (match the driver's)")
    protocol: int = spec(wire.PROTOCOL_VERSION, ge=0, le=255, doc="protocol version reported in INFO")
    axes: int = spec(wire.AXES, ge=0, le=255, doc="axis count reported in INFO")
    firmware: str = spec("scorbot-emu 1.0", doc="firmware text reported in INFO (<= 16 ASCII)")
    tick_s: float = spec(0.002, gt=0.0, le=0.1, doc="longest pause between two advances of the arm [s]")
    # -- independent peers: what another reading of the protocol may do (docs/protocol-serial.md)
    firmware_padding: bool = spec(False, doc="send the firmware text NUL-padded to 16 bytes (a C firmware's "
                                             "fixed field)")
    refuse_enable_while_latched: bool = spec(False, doc="answer every ENABLE, ENABLE 0 too, with ERROR 4 while a "
                                                        "latch is set (the literal reading of the rule)")

    def __post_init__(self) -> None:
        # printable ASCII or TAB (a peer's firmware may hold one), at most 16 bytes
        if not (isinstance(self.firmware, str) and len(self.firmware) <= wire.FIRMWARE_MAX_LEN
                and all(0x20 <= ord(c) < 0x7F or c == "\t" for c in self.firmware)):
            raise ValueError(f"firmware = {self.firmware!r}: up to {wire.FIRMWARE_MAX_LEN} printable ASCII "
                             "characters or TABs")
        wire.Info(self.protocol, self.axes, "")  # raises ValueOutOfRange naming the field


@dataclass
class EmulatorStats:
    requests: int = 0
    replies: int = 0
    dropped_replies: int = 0
    errors_sent: int = 0
    overflowed_bytes: int = 0


class SerialBoxEmulator:
    """The box: answers requests read from ``fd`` (a pty master) by writing replies to it.

    Args:
        sim: the simulated arm and device rules.
        fd: a file descriptor open for reading and writing; made non-blocking.
        options: identity and duty scale.
        clock: monotonic seconds; the box clock and the arm's time run from its first reading.
    """

    def __init__(self, sim: SimArm, fd: int, options: BoxEmulatorOptions = BoxEmulatorOptions(),
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.sim = sim
        self.fd = fd
        self.options = options
        self.stats = EmulatorStats()
        self.parser = wire.FrameParser(on_reject=self._reject)
        self._clock = clock
        self._t0 = clock() - sim.time_s
        self._out = bytearray()
        self._inject_lock = threading.Lock()
        self._injected = bytearray()
        self._stalled_until = -math.inf   # monotonic time until which the box reads nothing
        os.set_blocking(fd, False)
        sim.watchdog_timeout_s = POWER_UP_WATCHDOG_S
        sim.set_enabled(False)
        sim.command((0.0, 0.0, 0.0))

    # -- the serving loop -------------------------------------------------------------------------
    def serve(self, stop: threading.Event, wake_fd: int | None = None) -> None:
        """Serve until ``stop`` is set (``wake_fd`` readable interrupts the wait at once)."""
        watch = [self.fd] + ([wake_fd] if wake_fd is not None else [])
        while not stop.is_set():
            # A stalled box reads nothing: the host's requests pile up in the pty until it resumes.
            listen = watch if self._clock() >= self._stalled_until else watch[1:]
            readable, _, _ = select.select(listen, [self.fd] if self._out else [], [], self.options.tick_s)
            self._advance()
            if wake_fd is not None and wake_fd in readable:
                _drain(wake_fd)
            if self.fd in readable:
                data = self._read()
                if data:
                    self.handle_bytes(data)
            self._flush()

    def handle_bytes(self, data: bytes) -> None:
        """Parse ``data`` from the host and queue the replies (injected garbage first)."""
        for msg in self.parser.feed(data):
            self.stats.requests += 1
            self._advance()
            self._queue_reply(self.reply_to(msg))

    def stall(self, seconds: float) -> None:
        """Stop reading requests for ``seconds`` (a hung firmware), then answer every request
        that piled up meanwhile, in order, as a box working off its receive buffer does."""
        self._stalled_until = self._clock() + float(seconds)

    def inject(self, data: bytes) -> None:
        """Put ``data`` on the box-to-host wire before the next reply (thread-safe)."""
        with self._inject_lock:
            self._injected += data

    # -- the box's answers ----------------------------------------------------------------------
    def reply_to(self, msg: wire.Message) -> wire.Message:
        """The reply to one decoded request (ERROR for host-bound types and refused requests)."""
        sim, seq = self.sim, msg.seq
        if isinstance(msg, wire.Hello):
            o = self.options
            return wire.Info(o.protocol, o.axes, o.firmware.replace("\t", " "), seq=seq)
        if isinstance(msg, wire.Command):
            per_u = self.options.duty_permille_per_u
            full = wire.DUTY_FULL_SCALE_PERMILLE
            sim.command(tuple(max(-full, min(full, d)) / per_u for d in msg.duty))
        elif isinstance(msg, wire.Enable):
            if msg.mask not in (0, wire.AXIS_MASK_ALL):
                return wire.Error(wire.ErrorCode.VALUE_OUT_OF_RANGE, seq=seq)
            if self.options.refuse_enable_while_latched and (sim.latched or sim.estop_input):
                return wire.Error(wire.ErrorCode.NOT_ALLOWED_NOW, seq=seq)
            if not sim.set_enabled(msg.mask != 0):
                return wire.Error(wire.ErrorCode.NOT_ALLOWED_NOW, seq=seq)
        elif isinstance(msg, wire.Zero):
            sim.zero([j + 1 for j in range(3) if msg.mask >> j & 1])
        elif isinstance(msg, wire.Estop):
            sim.estop()
        elif isinstance(msg, wire.Clear):
            sim.clear()
        elif isinstance(msg, wire.SetWatchdog):
            sim.watchdog_timeout_s = msg.timeout_ms / 1000.0
        elif not isinstance(msg, wire.Read):
            return wire.Error(wire.ErrorCode.UNKNOWN_TYPE, seq=seq)  # INFO, STATE, ERROR sent to the box
        return self.state(seq)

    def state(self, seq: int = 0) -> wire.State:
        """The box's STATE now."""
        sim = self.sim
        status = sum(1 << j for j, on in enumerate(sim.enabled) if on)
        if sim.estop_input:
            status |= wire.STATUS_ESTOP_INPUT
        latched = sim.latched
        status |= sum(bit for bit, name in wire.LATCHED_FAULT_NAMES.items() if name in latched)
        per_u, full = self.options.duty_permille_per_u, wire.DUTY_FULL_SCALE_PERMILLE
        duty = tuple(max(-full, min(full, int(round(u * per_u)))) for u in sim.applied)
        return wire.State(
            time_us=int(self._device_time() * 1e6) & 0xFFFF_FFFF,
            counts=sim.counts(),
            switches=sum(1 << j for j, closed in enumerate(sim.switches()) if closed),
            status=status,
            duty=duty,  # type: ignore[arg-type]
            seq=seq,
        )

    # -- internals --------------------------------------------------------------------------------
    def _reject(self, payload: bytes, exc: wire.CodecError) -> None:
        """A CRC-valid request that does not decode: answer with the protocol's ERROR code."""
        self.stats.requests += 1
        self._queue_reply(wire.Error(exc.error_code or wire.ErrorCode.BAD_LENGTH, seq=payload[1]))

    def _queue_reply(self, reply: wire.Message) -> None:
        if self.sim.faults.take_drop():
            self.stats.dropped_replies += 1
            return
        with self._inject_lock:
            self._out += self._injected
            self._injected.clear()
        self._out += self._encode(reply)
        self.stats.replies += 1
        self.stats.errors_sent += isinstance(reply, wire.Error)

    def _encode(self, reply: wire.Message) -> bytes:
        """The reply's frame; INFO with the firmware as configured (a TAB, NUL padding) framed
        by the shared codec."""
        o = self.options
        if not isinstance(reply, wire.Info) or not (o.firmware_padding or "\t" in o.firmware):
            return reply.encode()
        text = o.firmware.encode("ascii")
        if o.firmware_padding:
            text = text.ljust(wire.FIRMWARE_MAX_LEN, b"\x00")
        return wire.encode_frame(reply.payload()[:4] + text)

    def _device_time(self) -> float:
        return self._clock() - self._t0

    def _advance(self) -> None:
        self.sim.advance_to(self._device_time())

    def _read(self) -> bytes:
        try:
            return os.read(self.fd, 4096)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # no slave side open right now: nothing to read
                time.sleep(self.options.tick_s)
                return b""
            raise

    def _flush(self) -> None:
        if not self._out:
            return
        try:
            n = os.write(self.fd, self._out)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            n = len(self._out)  # nobody listening: the bytes are lost on the wire
            self.stats.overflowed_bytes += n
        del self._out[:n]
        if len(self._out) > 65536:  # the host stopped reading: a real UART would lose them too
            self.stats.overflowed_bytes += len(self._out)
            self._out.clear()


def _drain(fd: int) -> None:
    try:
        os.read(fd, 4096)
    except BlockingIOError:
        return


class EmulatorHandle:
    """A running emulator thread on a fresh pty.

    Attributes: ``device_path`` (the pty slave, what the driver opens), ``sim`` (the SimArm, for
    fault injection), ``emulator`` (the :class:`SerialBoxEmulator`).
    """

    def __init__(self, sim: SimArm, options: BoxEmulatorOptions) -> None:
        self.sim = sim
        master, slave = os.openpty()
        self._fds = [master, slave]  # the slave stays open so the master never sees EIO
        try:
            tty.setraw(slave)  # no echo, no line editing, no CR/LF mapping: a byte pipe
            self.device_path = os.ttyname(slave)
            wake_r, wake_w = os.pipe()
            self._fds += [wake_r, wake_w]
            os.set_blocking(wake_r, False)
            self.emulator = SerialBoxEmulator(sim, master, options)
        except BaseException:
            for fd in self._fds:
                os.close(fd)
            raise
        self._wake_w = wake_w
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(wake_r,), name="serial-box-emulator",
                                        daemon=True)
        self._thread.start()

    def _run(self, wake_r: int) -> None:
        try:
            self.emulator.serve(self._stop, wake_r)
        except BaseException as exc:  # kept for stop() to re-raise in the caller's thread
            self._error = exc

    def inject(self, data: bytes) -> None:
        """Raw bytes on the box-to-host wire before the next reply (garbage tests)."""
        self.emulator.inject(data)

    def stall(self, seconds: float) -> None:
        """The box reads nothing for ``seconds``, then answers the backlog (see SerialBoxEmulator.stall)."""
        self.emulator.stall(seconds)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def stop(self) -> None:
        """Stop the thread, join it and close the fds.  Safe to call twice.

        Raises:
            RuntimeError: the serving thread had died with an exception (chained).
        """
        if not self._fds:
            return
        self._stop.set()
        os.write(self._wake_w, b"x")
        self._thread.join()
        for fd in self._fds:
            os.close(fd)
        self._fds = []
        if self._error is not None:
            raise RuntimeError(f"the serial box emulator failed: {self._error!r}") from self._error

    def __enter__(self) -> "EmulatorHandle":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def start_emulator_thread(arm: ArmConfig, sim_options: SimArmOptions | None = None,
                          **opts: Any) -> EmulatorHandle:
    """A serial box over a new SimArm, served in a thread on a new pty.

    Args:
        arm: the arm config of the simulated arm.
        sim_options: the SimArm's options (default ``SimArmOptions()``).
        **opts: :class:`BoxEmulatorOptions` keys (duty_permille_per_u, protocol, axes, firmware,
            tick_s).

    Raises:
        config.ConfigError: an unknown or invalid option, naming it.
    """
    options = build(BoxEmulatorOptions, opts, source="serial box emulator options")
    return EmulatorHandle(SimArm(arm, sim_options or SimArmOptions()), options)


# -- the console script -----------------------------------------------------------------------

def _parse_value(text: str) -> Any:
    import yaml

    return yaml.safe_load(text)


def _key_values(pairs: Sequence[str], what: str, parser: argparse.ArgumentParser) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            parser.error(f"{what} {pair!r}: expected KEY=VALUE")
        try:
            out[key] = _parse_value(value)
        except Exception as exc:  # yaml.YAMLError: name the argument, never a traceback
            parser.error(f"{what} {pair!r}: the value is not valid YAML: {exc}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``scorbot-box-emulator``: serve a serial box on a new pty until SIGINT or SIGTERM.

    Prints the pty's device path (one line, flushed) for the driver's ``port`` option.
    Exit status 0 after a signal, 2 for bad arguments or config.
    """
    from config.files import read_yaml, shipped

    parser = argparse.ArgumentParser(
        prog="scorbot-box-emulator",
        description="Emulate the Scorbot serial box (protocol 1) over the simulated arm on a pty.")
    parser.add_argument("--arm", default=str(shipped("arm/scorbot-er4pc.yaml")),
                        help="arm config YAML (default: the shipped Scorbot-ER 4pc)")
    parser.add_argument("--sim", action="append", default=[], metavar="KEY=VALUE",
                        help="a SimArmOptions setting, e.g. --sim noise_counts=0.5 (repeatable)")
    parser.add_argument("--box", action="append", default=[], metavar="KEY=VALUE",
                        help="a BoxEmulatorOptions setting, e.g. --box duty_permille_per_u=417 (repeatable)")
    args = parser.parse_args(argv)
    sim_data = _key_values(args.sim, "--sim", parser)
    box_data = _key_values(args.box, "--box", parser)
    try:
        arm = build(ArmConfig, read_yaml(args.arm), source=args.arm)
        sim_options = build(SimArmOptions, sim_data, source="--sim")
        handle = start_emulator_thread(arm, sim_options, **box_data)
    except (ConfigError, ValueError) as exc:
        print(f"scorbot-box-emulator: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(handle.device_path, flush=True)
    try:
        while not stop.wait(0.2) and handle.alive:
            continue
    finally:
        handle.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
