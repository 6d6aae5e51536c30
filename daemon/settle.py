"""The settled start: when the approach to a trajectory's first pose counts as done.

A run's tracking begins only once the arm rests at the trajectory's start: every joint's position
error |q - q_start| and velocity |q'| inside their tolerances, continuously for ``settled_s``.
The velocity tolerance is judged above the noise of differenced counts: a joint at rest whose
angle flickers by one encoder count shows |q'| = one count over the sample interval, which at
1 kHz (0.154 rad/s on joints 2 and 3 of the Scorbot) is three times the shipped 0.05 rad/s, so a
rule without that allowance never lets a 1 kHz run start.  The allowance is the velocity of one
count as the estimate shows it (``qd_resolution_rad_s``: the velocity filter's share of it when
one is set, 0 where the device measures velocity itself).
If that has not happened ``timeout_s`` after the approach's planned end, the run is refused with
the reason (the joint and the error that was still outside), not started from a sagging pose.
Pure logic on the loop's time: daemon/activity.py feeds it one sample per cycle.
"""
from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass


class Settle(enum.Enum):
    """The verdict of one sample."""

    WAITING = "waiting"
    SETTLED = "settled"
    TIMED_OUT = "timed_out"


@dataclass(frozen=True)
class SettleVerdict:
    """``state``; ``reason``: for TIMED_OUT, what was still outside (else "")."""

    state: Settle
    reason: str = ""


class SettleRule:
    """The rule of the module docstring, from ``t0_s`` on (the approach's planned end).

    Args:
        position_tolerance_rad, velocity_tolerance_rad_s: per-joint bounds of |e| and |q'|.
        settled_s: how long both must hold without a break [s] (0: the first sample inside).
        timeout_s: after t0_s, the time the arm has to settle before the run is refused [s].
        t0_s: loop time from which the rule judges [s].
    """

    def __init__(self, position_tolerance_rad: float, velocity_tolerance_rad_s: float, settled_s: float,
                 timeout_s: float, t0_s: float) -> None:
        self.position_tolerance_rad = float(position_tolerance_rad)
        self.velocity_tolerance_rad_s = float(velocity_tolerance_rad_s)
        self.settled_s = float(settled_s)
        self.timeout_s = float(timeout_s)
        self.t0_s = float(t0_s)
        self._inside_since: float | None = None
        self._outside = "no sample yet"

    def update(self, now_s: float, e_rad: Sequence[float], qd_rad_s: Sequence[float],
               qd_resolution_rad_s: Sequence[float] = (0.0, 0.0, 0.0)) -> SettleVerdict:
        """Judge the sample at ``now_s`` (position errors ``e_rad``, velocities ``qd_rad_s``;
        ``qd_resolution_rad_s``: per joint, the velocity one encoder count makes over the last
        sample interval, added to the velocity tolerance)."""
        if now_s < self.t0_s:
            return SettleVerdict(Settle.WAITING)
        outside = self._first_outside(e_rad, qd_rad_s, qd_resolution_rad_s)
        if outside:
            self._inside_since = None
            self._outside = outside
        elif self._inside_since is None:
            self._inside_since = now_s
        if self._inside_since is not None and now_s - self._inside_since >= self.settled_s - 1e-9:
            return SettleVerdict(Settle.SETTLED)
        if now_s - self.t0_s > self.timeout_s:
            return SettleVerdict(Settle.TIMED_OUT,
                                 f"the arm did not settle at the start within {self.timeout_s:g} s "
                                 f"(last outside: {self._outside})")
        return SettleVerdict(Settle.WAITING)

    def _first_outside(self, e_rad: Sequence[float], qd_rad_s: Sequence[float],
                       qd_resolution_rad_s: Sequence[float]) -> str:
        for j in range(3):
            e, v = abs(float(e_rad[j])), abs(float(qd_rad_s[j]))
            if not e <= self.position_tolerance_rad:          # (a NaN is outside too)
                return f"joint {j + 1} |e| = {e:.5f} rad > {self.position_tolerance_rad:g} rad"
            count = float(qd_resolution_rad_s[j])
            if not v <= self.velocity_tolerance_rad_s + count:
                noise = f" + {count:.4f} rad/s (one encoder count)" if count else ""
                return f"joint {j + 1} |q'| = {v:.4f} rad/s > {self.velocity_tolerance_rad_s:g} rad/s{noise}"
        return ""
