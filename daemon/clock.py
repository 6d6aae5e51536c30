"""The loop's clocks: one interface, a real monotonic clock and a simulated one.

The control loop never calls ``time`` itself; it holds a :class:`Clock` and, once per cycle, calls
:meth:`Clock.wait_next` (sleep to the next deadline) and :meth:`Clock.now` (seconds since the
clock's epoch, also handed to the driver so that a simulated plant advances with loop time).

- :class:`RealClock`: absolute deadlines on ``time.monotonic_ns`` (``due += period``).  A deadline
  already passed when the loop asks for it is *missed*: it is counted and the clock skips to the
  next deadline still in the future, so the loop never drifts and never bursts to catch up.
- :class:`SimClock`: never sleeps; ``now()`` advances exactly one period per ``wait_next``.
  Deterministic, so tests and ``scorbotctl simulate`` are reproducible bit for bit.
"""
from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass


@dataclass(frozen=True)
class Tick:
    """What one :meth:`Clock.wait_next` observed.

    Attributes:
        lateness_s: how long after its deadline the loop woke [s] (0 on the simulated clock).
        missed: deadlines skipped since the previous tick (0 when on time).
    """

    lateness_s: float
    missed: int


#: The simulated clock's every tick (frozen: one object serves all).
_ON_TIME = Tick(0.0, 0)


class Clock(ABC):
    """Time source of the loop.  ``period_s`` is the cycle period [s]."""

    def __init__(self, period_s: float) -> None:
        if not (period_s > 0.0):
            raise ValueError(f"clock period must be > 0 s, got {period_s!r}")
        self.period_s = float(period_s)

    @abstractmethod
    def now(self) -> float:
        """Seconds since the clock started (monotonic)."""

    @abstractmethod
    def wait_next(self) -> Tick:
        """Block until the next cycle's deadline (the simulated clock just advances)."""

    @property
    def sleeps(self) -> bool:
        """True when :meth:`wait_next` really waits (the real clock)."""
        return False


class SimClock(Clock):
    """A clock that advances exactly ``period_s`` per cycle and never sleeps.

    ``now()`` is ``cycles * period_s`` computed from the integer cycle count, so it never
    accumulates rounding error over long runs.
    """

    def __init__(self, period_s: float) -> None:
        super().__init__(period_s)
        self._cycles = 0

    def now(self) -> float:
        return self._cycles * self.period_s

    def wait_next(self) -> Tick:
        self._cycles += 1
        return _ON_TIME


class RealClock(Clock):
    """Absolute deadlines on ``time.monotonic_ns``; missed deadlines are counted and skipped.

    ``spin_s`` > 0: sleep until ``spin_s`` before the deadline, then busy-wait for it (a core
    is spent spinning for that long every period; ``loop.spin_wait_s``, docs/operations.md).

    The first :meth:`wait_next` sets the first deadline one period after the call.
    """

    def __init__(self, period_s: float, spin_s: float = 0.0) -> None:
        super().__init__(period_s)
        if not 0.0 <= spin_s < period_s:
            raise ValueError(f"spin_s must be >= 0 and shorter than the period {period_s} s, got {spin_s!r}")
        self._spin_ns = int(round(spin_s * 1e9))
        self._period_ns = int(round(self.period_s * 1e9))
        self._t0_ns = time.monotonic_ns()
        self._due_ns: int | None = None
        self.missed_total = 0

    @property
    def sleeps(self) -> bool:
        return True

    def now(self) -> float:
        return (time.monotonic_ns() - self._t0_ns) * 1e-9

    def wait_next(self) -> Tick:
        now_ns = time.monotonic_ns()
        if self._due_ns is None:
            self._due_ns = now_ns + self._period_ns
        else:
            self._due_ns += self._period_ns
        missed = 0
        if now_ns > self._due_ns:
            # The deadline has passed already: skip to the next one still in the future (never
            # drift, never run several cycles back to back to catch up).
            behind = (now_ns - self._due_ns) // self._period_ns + 1
            missed = int(behind)
            self._due_ns += missed * self._period_ns
            self.missed_total += missed
        remaining = self._due_ns - time.monotonic_ns() - self._spin_ns
        if remaining > 0:
            time.sleep(remaining * 1e-9)
        if self._spin_ns:
            # Sleep-then-spin: the last spin_s of the period busy-waits on the clock, so the
            # wake-up does not depend on the scheduler's timer slack (costs that much CPU).
            due = self._due_ns
            while time.monotonic_ns() < due:
                pass
        woke_ns = time.monotonic_ns()
        return Tick(max(0.0, (woke_ns - self._due_ns) * 1e-9), missed)
