"""The loopback driver: the daemon's driver contract over an in-process :class:`SimArm`.

A registered driver like the others (compare python-can's ``virtual`` bus or pyserial's
``loop://``), not a test helper: ``scorbotd`` runs on it with no hardware, and
``scorbotctl simulate`` and the tests run it on a simulated clock.

The plant advances with the driver's clock: every :meth:`LoopbackDriver.read` (and
:meth:`~LoopbackDriver.write`) first calls ``sim.advance_to(clock() - t_open)``, so a simulated
clock makes a run deterministic, the real clock makes it real time, and skipped cycles are
integrated correctly.  While the driver is closed the simulated device stands still.

Device rules (enable refused while latched, watchdog, e-stop latch) are SimArm's; the driver
only maps :class:`~drivers.base.Command` onto them.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from config.schema import spec
from controller.arm import ArmConfig
from drivers.base import Command, Driver, DriverIOError, DriverTimeout, Feedback, driver_options
from drivers.sim_arm import SimArm, SimArmOptions


@dataclass(frozen=True)
class LoopbackOptions:
    """Options of the loopback driver (``config/drivers/loopback.yaml``).  The plant variant is
    the arm config's ``plant_variant``."""

    sim: SimArmOptions = field(default_factory=SimArmOptions)
    report_velocity: bool = spec(False, doc="ideal velocity sensor: Feedback.qd_rad_s from the plant "
                                            "(false: None, the daemon differentiates)")
    actuator_delay_cycles: int = spec(0, ge=0, le=10, doc="commands take effect this many writes later")


def build_options(options: Mapping[str, Any] | LoopbackOptions | None) -> LoopbackOptions:
    """``LoopbackOptions`` from a plain mapping (or pass one through); see drivers.base.driver_options."""
    return driver_options(LoopbackOptions, options, "loopback")


class LoopbackDriver(Driver):
    """The driver contract over a simulated arm.

    Args:
        arm: the arm config (plant variant, encoders, switches, end stops).
        options: a mapping of :class:`LoopbackOptions` keys or a ``LoopbackOptions``.
        clock: seconds, monotonic (default ``time.monotonic``); the plant follows it.

    Extra methods beyond the contract: :attr:`sim` (fault injection, true state) and
    :meth:`set_payload` (the daemon calls it when the trajectory's load schedule says so).

    Raises:
        ValueError: bad options (``config.ConfigError``), naming the option.
    """

    name = "loopback"

    def __init__(self, arm: ArmConfig, options: Mapping[str, Any] | LoopbackOptions | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        super().__init__(arm, None, clock)
        self.options = build_options(options)
        self._sim = SimArm(arm, self.options.sim)
        self._t_open = 0.0
        self._pending: deque[tuple[float, float, float]] = deque()

    @property
    def measures_velocity(self) -> bool:
        return self.options.report_velocity

    @property
    def sim(self) -> SimArm:
        """The simulated arm behind this driver (fault injection via ``sim.faults``)."""
        return self._sim

    def set_payload(self, on: bool) -> None:
        """Carry the load (True) or not: switches the plant to ``plant_model.load_params``."""
        self._sim.set_payload(on)

    # -- lifecycle ------------------------------------------------------------------------------
    def open(self) -> None:
        """Connect to the simulated device: its time resumes where it stopped; outputs off."""
        if self._open:
            return
        self._t_open = self.clock() - self._sim.time_s
        self._pending.clear()
        self._open = True
        self._sim.set_enabled(False)
        self._sim.command((0.0, 0.0, 0.0))

    def close(self) -> None:
        """Outputs off and disconnect.  Safe to call twice."""
        if not self._open:
            return
        self._advance()
        self._sim.set_enabled(False)
        self._sim.command((0.0, 0.0, 0.0))
        self._pending.clear()
        self._open = False

    # -- the cycle --------------------------------------------------------------------------------
    def read(self) -> Feedback:
        """Advance the plant to the clock and sample it.

        Raises:
            DriverIOError: the driver is not open.
            DriverTimeout: ``sim.faults.drop_replies`` drops this reply.
        """
        self._require_open()
        self._advance()
        sim = self._sim
        if sim.faults.take_drop():
            self.stats.timeouts += 1
            raise DriverTimeout("loopback: the simulated device dropped its reply")
        counts, switches, estop_input, enabled, faults, t, applied, qd = sim.sample()
        self.stats.cycles += 1
        return Feedback(q_rad=self.counts_to_rad(counts), counts=counts, home_switch=switches, estop_input=estop_input,
                        enabled=enabled, faults=faults, device_time_s=t, output=self.from_device_u(applied),
                        qd_rad_s=qd if self.options.report_velocity else None,
                        referenced=self.options.sim.absolute_encoders)

    def write(self, command: Command) -> None:
        """``estop`` latches the e-stop; ``enable`` powers the axes on (refused by the device
        while a fault is latched: visible in the next Feedback) or off; ``u`` is clamped to
        ``u_limit`` and applied after ``actuator_delay_cycles`` writes.

        Raises:
            DriverIOError: the driver is not open.
        """
        self._require_open()
        self._advance()
        sim = self._sim
        if command.estop:
            sim.estop()
            self._pending.clear()
            return
        u = self.to_device_u(command.u)
        if not command.enable:
            sim.set_enabled(False)
            self._pending.clear()
            sim.command((0.0, 0.0, 0.0))
            return
        was_enabled = sim.enabled[0]
        if not sim.set_enabled(True):
            sim.command((0.0, 0.0, 0.0))
            return
        if not was_enabled:
            self._pending.clear()
        self._pending.append(u)
        if len(self._pending) > self.options.actuator_delay_cycles:
            sim.command(self._pending.popleft())
        else:
            sim.command((0.0, 0.0, 0.0))

    # -- explicit device operations -------------------------------------------------------------
    def clear_faults(self) -> None:
        """Clear latched device faults whose cause is gone (enables nothing)."""
        self._require_open()
        self._advance()
        self._sim.clear()

    def zero_encoders(self, joints: Sequence[int]) -> None:
        """Make the present position of ``joints`` (1-based) read as 0 counts.

        Raises:
            ValueError: a joint is not 1, 2 or 3.
        """
        self._require_open()
        self._advance()
        self._sim.zero(joints)

    # -- internals ------------------------------------------------------------------------------
    def _advance(self) -> None:
        self._sim.advance_to(self.clock() - self._t_open)

    def _require_open(self) -> None:
        if not self._open:
            raise DriverIOError("loopback driver is not open")
