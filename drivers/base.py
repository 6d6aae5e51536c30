"""The driver contract: the only way the daemon reads encoders and writes drive commands.

Shape after python-can's ``BusABC`` and ros2_control's ``SystemInterface``: a tiny surface,
SI units at the boundary, typed errors rooted in built-ins.

Per control cycle the daemon calls :meth:`Driver.read` at the start and :meth:`Driver.write` at
the end.  ``read`` returns angles in rad (counts / counts_per_rad * direction, relative to the
encoder zero); ``write`` takes the controller's normalised command u [-] per joint, which the
driver converts with its configured gain and saturation (duty per mille, millivolts, ...).

Errors:
    TimeoutError  a device did not answer in time (after the driver's configured retries);
    OSError       any other I/O failure (pyserial's SerialException and python-can's
                  CanOperationError are wrapped or already subclass it);
    ValueError    a bad or unknown driver option, naming the option (``config.ConfigError``).
"""
from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, TypeVar

import numpy as np

from controller.arm import ArmConfig

Vec3 = tuple[float, float, float]
OptionsT = TypeVar("OptionsT")

#: Names of latched device faults that a :class:`Feedback` may carry.
DEVICE_FAULTS = frozenset({"estop", "watchdog", "amplifier", "overcurrent", "encoder", "heartbeat"})


class DriverTimeout(TimeoutError):
    """The device did not answer within the deadline ``consecutive`` times in a row."""


class DriverIOError(OSError):
    """The device link failed (port gone, bus down, protocol violation that cannot be resynced)."""


@dataclass(frozen=True)
class Feedback:
    """One sample of the device, in SI units.

    Attributes:
        q_rad: joint angles [rad] relative to the encoder zero (the daemon adds the homing offset).
        counts: the raw encoder counts behind ``q_rad``.
        qd_rad_s: joint velocities [rad/s] when the device measures them exactly (an ideal
            simulated sensor); ``None`` means the daemon must estimate them from ``q_rad``.
        home_switch: home microswitch closed, per joint.
        estop_input: the EMERGENCY button chain is open (pressed) right now.
        enabled: axis power as the device reports it, per joint.
        faults: latched device faults, a subset of :data:`DEVICE_FAULTS`.
        device_time_s: the device's own clock [s] (may wrap; differences are meaningful).
        output: the command the device is applying, in the u scale [-].
        referenced: the encoders are absolute (angles are already in the paper's frame), so no
            homing is needed.  Only a simulated plant can say this.
    """

    q_rad: Vec3
    counts: tuple[int, int, int]
    home_switch: tuple[bool, bool, bool]
    estop_input: bool
    enabled: tuple[bool, bool, bool]
    faults: frozenset[str]
    device_time_s: float
    output: Vec3 = (0.0, 0.0, 0.0)
    qd_rad_s: Vec3 | None = None
    referenced: bool = False


@dataclass(frozen=True)
class Command:
    """What the device should do until the next cycle.

    ``u`` is the normalised drive command per joint [-]; the driver clamps it to ``u_limit`` and
    applies 0 to any axis that is not enabled.  ``enable`` powers all three axes (False powers
    them off).  ``estop`` asks the device to latch its emergency stop (outputs to zero at once).
    """

    u: Vec3 = (0.0, 0.0, 0.0)
    enable: bool = False
    estop: bool = False


def driver_options(cls: type[OptionsT], options: Mapping[str, Any] | OptionsT | None, driver_name: str) -> OptionsT:
    """A driver's options dataclass ``cls`` from a plain mapping (or an instance passed through).

    Raises:
        config.ConfigError (a ValueError): an unknown option, a wrong type or a value out of range,
            naming the option and the driver.
    """
    if isinstance(options, cls):
        return options
    from config.schema import build

    return build(cls, dict(options or {}), source=f"{driver_name} driver options")


#: The period a driver assumes until the loop tells it its own (set_cycle_period) [s].
DEFAULT_CYCLE_PERIOD_S = 0.01
#: A reply deadline derived from the period is this fraction of it: with three tries a failed
#: call lasts about 1.2 periods, and the loop's miss tolerance (safety.driver_miss_span_s) rides
#: out a call or two that fail on a loaded host (docs/drivers.md "Deadlines").
REPLY_DEADLINE_FRACTION = 0.4
#: The shortest derived deadline [s] (a fast loop must still leave a USB round trip time).
MIN_REPLY_DEADLINE_S = 0.001

#: A command that powers everything off.
SAFE_COMMAND = Command()


@dataclass
class DriverStats:
    """Counters a driver keeps for status and benchmarks."""

    cycles: int = 0
    timeouts: int = 0
    dropped_frames: int = 0
    retries: int = 0
    extra: dict[str, float] = field(default_factory=dict)


class Driver(ABC):
    """Base class of the three drivers.

    Construction validates options but touches no hardware; :meth:`open` connects (and imports
    the driver's library).  :meth:`close` is idempotent and always leaves the outputs at zero
    when the link still works.  Instances are context managers (open on enter, close on exit).

    Args:
        arm: the arm's static description (counts per rad, directions, switch angles).
        options: the driver's own options (unknown keys are a ``ValueError`` naming them).
        clock: seconds, monotonic; the daemon passes its (real or simulated) clock so that a
            simulated plant advances with the loop's time.  Defaults to ``time.monotonic``.
    """

    #: The registry name: "loopback", "scorbot-serial" or "daq-can".
    name: ClassVar[str] = ""

    def __init__(self, arm: ArmConfig, options: Mapping[str, Any] | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        import time

        self.arm = arm
        self.clock = clock or time.monotonic
        self.stats = DriverStats()
        self._open = False
        #: a motor direction other than +1 somewhere (else the sign is skipped: the loopback hot path)
        self._motor_flip = tuple(arm.motors.direction) != (1, 1, 1)
        #: the control loop's period [s], for deadlines derived from it (set_cycle_period)
        self.cycle_period_s = DEFAULT_CYCLE_PERIOD_S

    # -- lifecycle ----------------------------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self._open

    @abstractmethod
    def open(self) -> None:
        """Connect to the device, check its protocol version, power everything off.

        Raises:
            OSError: the device cannot be reached or answers with the wrong protocol.
            TimeoutError: the device does not answer.
        """

    @abstractmethod
    def close(self) -> None:
        """Power off (best effort) and release the link.  Safe to call twice."""

    # -- the cycle ------------------------------------------------------------------------------
    @abstractmethod
    def read(self) -> Feedback:
        """Sample the device (start of a cycle).  Raises TimeoutError or OSError."""

    @abstractmethod
    def write(self, command: Command) -> None:
        """Apply a command (end of a cycle).  Raises TimeoutError or OSError."""

    # -- explicit device operations -------------------------------------------------------------
    @abstractmethod
    def clear_faults(self) -> None:
        """Ask the device to clear its latched faults (enables nothing; a cause still present stays)."""

    @abstractmethod
    def zero_encoders(self, joints: Sequence[int]) -> None:
        """Make the present position of the given joints (1-based) read as 0 counts."""

    @property
    def measures_velocity(self) -> bool:
        """True when :attr:`Feedback.qd_rad_s` is a measured velocity; False (every real encoder
        device) means the daemon differentiates positions, which gives the velocity at the
        middle of the last period."""
        return False

    @property
    def u_limit(self) -> Vec3:
        """The largest |u| per joint this driver will pass on (the limit chain's saturation)."""
        return self.arm.limits.u_max

    # -- context manager ----------------------------------------------------------------------
    def __enter__(self) -> "Driver":
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- helpers shared by the drivers --------------------------------------------------------
    def counts_to_rad(self, counts: Sequence[int]) -> Vec3:
        enc = self.arm.encoders
        d, k = enc.direction, enc.counts_per_rad
        return counts[0] * d[0] / k[0], counts[1] * d[1] / k[1], counts[2] * d[2] / k[2]

    def rad_to_counts(self, q_rad: Sequence[float]) -> tuple[int, int, int]:
        enc = self.arm.encoders
        return tuple(int(round(q_rad[j] * enc.counts_per_rad[j] * enc.direction[j])) for j in range(3))  # type: ignore[return-value]

    def clamp_u(self, u: Sequence[float]) -> Vec3:
        """Saturate u to ``u_limit``; a non-finite entry becomes 0 (never full output)."""
        lim = self.u_limit
        return clamp_finite(float(u[0]), lim[0]), clamp_finite(float(u[1]), lim[1]), clamp_finite(float(u[2]), lim[2])

    # -- motor polarity: the one place every driver applies it ----------------------------------
    def to_device_u(self, u: Sequence[float]) -> Vec3:
        """The device's output [-] for the controller's u: ``clamp_u(u)`` times the arm's motor
        direction (``arm.motors.direction``: +1 where a positive device output turns the joint
        toward a positive angle).  Every driver converts u with this, nothing else flips signs."""
        clamped = self.clamp_u(u)
        if not self._motor_flip:
            return clamped
        d = self.arm.motors.direction
        return clamped[0] * d[0], clamped[1] * d[1], clamped[2] * d[2]

    def from_device_u(self, output: Sequence[float]) -> Vec3:
        """The inverse of :meth:`to_device_u`'s sign: what the device applies, in the controller's u."""
        if not self._motor_flip:
            return float(output[0]), float(output[1]), float(output[2])
        d = self.arm.motors.direction
        return float(output[0]) * d[0], float(output[1]) * d[1], float(output[2]) * d[2]

    # -- timing -------------------------------------------------------------------------------------
    def set_cycle_period(self, period_s: float) -> None:
        """The control loop's period [s]: drivers derive their reply deadlines from it
        (:data:`REPLY_DEADLINE_FRACTION` of it, unless an option sets the deadline explicitly).
        The loop calls it before :meth:`open`.

        Raises:
            ValueError: ``period_s`` is not a positive finite number.
        """
        if not (isinstance(period_s, (int, float)) and math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"cycle period must be a positive number of seconds, got {period_s!r}")
        self.cycle_period_s = float(period_s)

    def timeout_settings(self) -> str:
        """The options that set this driver's deadlines and their values now, for the text of a
        driver_timeout fault ("" for a driver without deadlines)."""
        return ""

    def describe_deadline(self, option: str, configured_s: float | None, max_misses: int) -> str:
        """``timeout_settings`` text of a driver whose deadline option is ``option``."""
        derived = "" if configured_s is not None else " (derived from the period)"
        return (f"driver options {option} = {self.reply_deadline_s(configured_s):g} s{derived}, "
                f"max_consecutive_misses = {max_misses}")

    def reply_deadline_s(self, configured_s: float | None) -> float:
        """One reply's deadline [s]: ``configured_s`` when set, else :data:`REPLY_DEADLINE_FRACTION`
        of the loop period (at least :data:`MIN_REPLY_DEADLINE_S`)."""
        if configured_s is not None:
            return configured_s
        return max(MIN_REPLY_DEADLINE_S, REPLY_DEADLINE_FRACTION * self.cycle_period_s)


def floats3(v: Any) -> Vec3:
    """A 3-sequence (tuple, list, numpy array) as a tuple of Python floats (a copy nothing else
    changes; an ndarray goes through tolist: 3 Python numbers at once, cheaper than 3 numpy scalars)."""
    if v.__class__ is np.ndarray:
        v = v.tolist()
    a, b, c = v
    return float(a), float(b), float(c)


def clamp_finite(v: float, lim: float) -> float:
    """max(-lim, min(lim, v)) for a finite v (the same float, signed zeros included: min and max
    keep their first argument unless a later one is strictly smaller/larger), else 0."""
    if not math.isfinite(v):
        return 0.0
    w = v if v < lim else lim
    nl = -lim
    return w if w > nl else nl
