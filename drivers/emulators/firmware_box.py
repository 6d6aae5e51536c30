"""The serial box firmware in simavr, on a pty, over the simulated arm (co-simulation).

The real firmware (``firmware/build/scorbot-box.elf``, the file a lab flashes) runs in the C
harness ``firmware/build/cosim`` (libsimavr).  Its UART0 is a pty that the ``scorbot-serial``
driver opens like the real box; its pins are connected to :class:`drivers.sim_arm.SimArm`, the
one plant model, in lockstep with the simulated AVR time: every ``step_us`` of AVR time the
harness sends the mean PWM drive of each H-bridge channel (pin level x direction) and this module
answers with the encoder positions (turned into quadrature edges on the encoder pins during the
next step), the home switches, the e-stop chain, the amplifier-fault lines and the current-sense
voltages (``firmware/sim/cosim.c`` has the byte layout).

The device rules (watchdog, latches, ENABLE refusals) are the firmware's; the SimArm is used as
the plant only: powered while nothing is pressed, commanded with what the pins drive, its own
watchdog and over-current rule pushed out of the way.  Its fault injection still works:
``faults.estop_pressed`` opens the e-stop chain, ``faults.amplifier_fault`` pulls every
EN/DIAG line low, ``faults.drop(...)`` takes whole frames off the box-to-host wire,
``faults.freeze``/``jump``/``stall`` act on the plant and its encoders.  Over-current is injected
at the sensor with :meth:`FirmwareBoxHandle.set_current_sense_mv`.

Use: ``h = start_firmware_box(arm)``; open the driver on ``h.device_path``; ``h.stop()``.
"""
from __future__ import annotations

import dataclasses
import os
import select
import socket
import struct
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Callable
from typing import Any

from config.schema import build, spec
from controller.arm import ArmConfig
from drivers.sim_arm import SimArm, SimArmOptions

#: The firmware's CPU clock [Hz] (Arduino Mega 2560).
F_CPU_HZ = 16_000_000
#: One PWM period of the firmware [cycles] (20 kHz).
PWM_PERIOD_CYCLES = 800
FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware"
BUILD_DIR = FIRMWARE_DIR / "build"

_REPORT = struct.Struct("<Q3d3QIIQI")
_REPLY = struct.Struct("<3i4B3Hhi")


@dataclass(frozen=True)
class FirmwareBoxOptions:
    """How the co-simulation runs."""

    elf: str = spec(str(BUILD_DIR / "scorbot-box.elf"), doc="the firmware ELF to run")
    harness: str = spec(str(BUILD_DIR / "cosim"), doc="the simavr harness binary")
    step_us: int = spec(1000, ge=10, le=100_000, doc="lockstep interval of AVR time [us]")
    realtime: bool = spec(True, doc="never run ahead of the wall clock (a host talks to it in real time)")
    duty_permille_per_u: float = spec(1000.0, gt=0.0, le=1000.0,
                                      doc="duty per mille that the arm sees as u = 1 (match the driver's)")
    home_active_low: int = spec(0b111, ge=0, le=0b111, doc="home switches wired to GND (the firmware's HOME_ACTIVE_LOW)")
    start_timeout_s: float = spec(10.0, gt=0.0, le=120.0, doc="deadline for the harness to print its pty [s]")


class FirmwareBoxError(RuntimeError):
    """The harness could not start, or stopped on its own (its stderr is in the message)."""


class FirmwareBoxHandle:
    """A running co-simulation.

    Attributes: ``device_path`` (the pty the driver opens), ``sim`` (the plant),
    ``avr_time_s`` (simulated AVR time at the last step), ``wall_time_s`` (wall time since
    the start), ``rt_cycles`` (the last request-to-reply time of the firmware in AVR cycles).
    """

    def __init__(self, sim: SimArm, options: FirmwareBoxOptions) -> None:
        self.sim = sim
        self.options = options
        for path in (options.elf, options.harness):
            if not os.path.exists(path):
                raise FirmwareBoxError(f"{path} does not exist; build it with `make -C {FIRMWARE_DIR}`")
        self._lock = threading.Lock()
        self._cs_mv = (0, 0, 0)
        self._encoder_override: Callable[[float], tuple[int, int, int]] | None = None
        self.avr_cycle = 0
        self.rt_cycles = 0
        self.pwm_off_cycle = (0, 0, 0)
        self.steps = 0
        #: AVR cycle at which each fault input last changed on the pins ("estop", "amp", "cs").
        self.input_changed_cycle: dict[str, int] = {}
        self._inputs_sent: dict[str, object] = {}
        self.request_end_cycle = 0
        #: Times the AVR restarted (its watchdog reset it, or it jumped to 0) since the start.
        self.resets = 0
        self._stop = threading.Event()
        self._error: BaseException | None = None
        ours, theirs = socket.socketpair()
        self._sock = ours
        try:
            self._proc = subprocess.Popen(
                [options.harness, "--elf", options.elf, "--plant-fd", str(theirs.fileno()),
                 "--step-us", str(options.step_us), "--home-active-low", str(options.home_active_low)]
                + (["--realtime"] if options.realtime else []),
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, pass_fds=(theirs.fileno(),))
        except OSError:
            ours.close()
            raise
        finally:
            theirs.close()
        try:
            self.device_path = self._read_pty_line()
        except BaseException:
            self._kill()
            raise
        self._wall0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="firmware-box-plant", daemon=True)
        self._thread.start()

    # -- public -------------------------------------------------------------------------------
    @property
    def avr_time_s(self) -> float:
        return self.avr_cycle / F_CPU_HZ

    @property
    def wall_time_s(self) -> float:
        return time.monotonic() - self._wall0

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def set_current_sense_mv(self, mv: tuple[int, int, int]) -> None:
        """Put these voltages on the current-sense inputs (ADC0..2) from the next step [mV]."""
        with self._lock:
            self._cs_mv = tuple(int(max(0, min(5000, v))) for v in mv)  # type: ignore[assignment]

    def override_encoders(self, counts_at: Callable[[float], tuple[int, int, int]] | None) -> None:
        """Drive the encoder pins to ``counts_at(avr_time_s)`` [x4 counts] instead of the plant's
        counts (None: the plant again).  Tests of the decoder at a chosen edge rate."""
        with self._lock:
            self._encoder_override = counts_at

    def wait_cycles(self, cycles: int, timeout_s: float = 60.0) -> None:
        """Block until the AVR has run ``cycles`` more cycles.

        Raises:
            FirmwareBoxError: the harness stopped, or ``timeout_s`` of wall time went by.
        """
        target = self.avr_cycle + cycles
        deadline = time.monotonic() + timeout_s
        while self.avr_cycle < target:
            if not self.alive:
                raise FirmwareBoxError(f"the co-simulation stopped: {self._error!r}")
            if time.monotonic() > deadline:
                raise FirmwareBoxError(f"AVR time did not advance by {cycles} cycles within {timeout_s} s")
            time.sleep(0.001)

    def stop(self) -> None:
        """End the harness and the plant thread, close everything.  Safe to call twice.

        Raises:
            FirmwareBoxError: the plant thread had failed (chained).
        """
        if self._proc is None:
            return
        self._stop.set()
        self._thread.join()
        self._kill()
        if self._error is not None and not isinstance(self._error, _HarnessEnded):
            raise FirmwareBoxError(f"the firmware co-simulation failed: {self._error!r}") from self._error

    def __enter__(self) -> "FirmwareBoxHandle":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # -- internals --------------------------------------------------------------------------------
    def _read_pty_line(self) -> str:
        assert self._proc.stdout is not None
        deadline = time.monotonic() + self.options.start_timeout_s
        buf = b""
        while time.monotonic() < deadline:
            ready, _, _ = select.select([self._proc.stdout], [], [], 0.1)
            if ready:
                chunk = os.read(self._proc.stdout.fileno(), 4096)
                if not chunk:
                    break
                buf += chunk
                for line in buf.decode(errors="replace").splitlines():
                    if line.startswith("pty /"):
                        return line[4:].strip()
        err = self._proc.stderr.read().decode(errors="replace") if self._proc.poll() is not None else ""
        raise FirmwareBoxError(f"the harness did not print its pty within {self.options.start_timeout_s} s: {err.strip()}")

    def _kill(self) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        self._sock.close()
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for f in (proc.stdout, proc.stderr):
            if f is not None:
                f.close()

    def _run(self) -> None:
        try:
            self._serve()
        except BaseException as exc:  # kept for stop() and wait_cycles() to report
            self._error = exc

    def _serve(self) -> None:
        sim, sock = self.sim, self._sock
        per_u = self.options.duty_permille_per_u
        while True:
            data = _recv_exact(sock, _REPORT.size)
            if data is None:
                raise _HarnessEnded(self._harness_stderr())
            cycle, d1, d2, d3, off1, off2, off3, dropped, rt, req_end, resets = _REPORT.unpack(data)
            if self._stop.is_set():
                sock.sendall(_REPLY.pack(0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0))
                return
            t_s = cycle / F_CPU_HZ
            on_now = [off >= cycle - 2 * PWM_PERIOD_CYCLES for off in (off1, off2, off3)]
            u = [max(-1.0, min(1.0, d * 1000.0 / per_u)) for d in (d1, d2, d3)]
            faults = sim.faults
            for _ in range(dropped):
                faults.take_drop()
            if sim.latched:
                sim.clear()          # the firmware keeps the latches; the plant only follows the pins
            if not any(sim.enabled):
                sim.set_enabled(True)
            sim.command(u)
            sim.advance_to(t_s)
            if not all(on_now):
                sim.command([u[j] if on_now[j] else 0.0 for j in range(3)])  # what the pins drive now
            with self._lock:
                override = self._encoder_override
                counts = tuple(int(c) for c in override(t_s)) if override else sim.counts()
                cs = self._cs_mv
            switches = sum(1 << j for j, closed in enumerate(sim.switches()) if closed)
            drop = -1 if faults.drop_replies == "all" else int(faults.drop_replies)
            estop, amp = int(faults.estop_pressed), 0b111 if faults.amplifier_fault else 0
            for name, value in (("estop", estop), ("amp", amp), ("cs", cs)):
                if self._inputs_sent.get(name) != value:
                    self._inputs_sent[name] = value
                    self.input_changed_cycle[name] = cycle   # the harness drives them from this cycle
            sock.sendall(_REPLY.pack(*counts, switches, estop, amp, 0, *cs, 0, drop))
            self.pwm_off_cycle = (off1, off2, off3)
            self.rt_cycles = rt
            self.request_end_cycle = req_end
            self.resets = resets
            self.steps += 1
            self.avr_cycle = cycle

    def _harness_stderr(self) -> str:
        proc = self._proc
        if proc is None or proc.stderr is None:
            return ""
        try:
            proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            return "the harness closed its socket but did not exit"
        return proc.stderr.read().decode(errors="replace").strip()


class _HarnessEnded(RuntimeError):
    """The harness closed the socket (it exited; the text is its stderr)."""


def _recv_exact(sock: socket.socket, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


def start_firmware_box(arm: ArmConfig, sim_options: SimArmOptions | None = None,
                       **opts: Any) -> FirmwareBoxHandle:
    """The firmware in simavr on a new pty, over a new SimArm used as the plant.

    Args:
        arm: the arm config of the simulated arm.
        sim_options: the SimArm's options; its watchdog and over-current rule are pushed out of
            the way (the firmware's rules apply).
        **opts: :class:`FirmwareBoxOptions` keys.

    Raises:
        config.ConfigError: an unknown or invalid option, naming it.
        FirmwareBoxError: the ELF or the harness is missing, or the harness does not start.
    """
    options = build(FirmwareBoxOptions, opts, source="firmware box options")
    plant_options = dataclasses.replace(sim_options or SimArmOptions(), watchdog_timeout_s=10.0,
                                        overcurrent_after_s=60.0)
    return FirmwareBoxHandle(SimArm(arm, plant_options), options)
