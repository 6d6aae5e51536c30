"""Joint velocity from encoder angles when the device does not measure it.

``Feedback.qd_rad_s`` is None for every real device: the loop differentiates q over the time
between samples (the device's own clock when it advances, else the loop's) and smooths the
result with a first-order low-pass filter of cutoff ``filter_hz`` (0 = no filter).  With an
ideal simulated sensor (qd given) the estimator passes the value through unchanged.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


class VelocityEstimator:
    """Backward difference of q with an optional first-order low-pass [rad/s].

    The history is kept as Python floats (three joints: per-joint float arithmetic is cheaper
    than numpy calls and gives the same IEEE results); :meth:`update` returns a new array."""

    def __init__(self, nominal_dt_s: float, filter_hz: float = 0.0) -> None:
        if not (nominal_dt_s > 0.0) or filter_hz < 0.0:
            raise ValueError("need nominal_dt_s > 0 and filter_hz >= 0")
        self.nominal_dt_s = nominal_dt_s
        self.filter_hz = filter_hz
        self._q_prev: list[float] | None = None
        self._qd = [0.0, 0.0, 0.0]
        #: The time step [s] the last estimate was differentiated over (None: passed through or no history).
        self.last_dt_s: float | None = None
        #: The share of the last raw difference that reached the estimate (the filter's gain over
        #: ``last_dt_s``: 1 unfiltered): one count's flicker reads as at most this x count / dt.
        self.last_gain = 1.0

    def reset(self, joints: Sequence[int] | None = None) -> None:
        """Forget the history (all joints, or the 0-based ``joints`` whose zero just moved)."""
        if joints is None or self._q_prev is None:
            self._q_prev = None
            self._qd = [0.0, 0.0, 0.0]
            return
        for j in joints:
            self._q_prev[j] = math.nan
            self._qd[j] = 0.0

    def update(self, q: Sequence[float], qd_measured: Sequence[float] | None, dt_s: float) -> np.ndarray:
        """The velocity estimate for the sample ``q`` taken ``dt_s`` seconds after the previous one."""
        qa = [float(v) for v in q]
        if qd_measured is not None:
            self._q_prev = qa
            self._qd = [float(v) for v in qd_measured]
            self.last_dt_s = None
            return np.array(self._qd)
        if self._q_prev is None:
            self._q_prev = qa
            self.last_dt_s = None
            return np.array(self._qd)
        dt = dt_s
        if not (dt > 0.0) or dt > 100.0 * self.nominal_dt_s:
            dt = self.nominal_dt_s   # a device clock that wrapped, stood still or jumped
        self.last_dt_s = dt
        raw = [(a - b) / dt for a, b in zip(qa, self._q_prev)]
        raw = [r if math.isfinite(r) else 0.0 for r in raw]   # a joint just re-zeroed has no history
        if self.filter_hz > 0.0:
            alpha = self.last_gain = filter_gain(self.filter_hz, dt)
            self._qd = [v + alpha * (r - v) for v, r in zip(self._qd, raw)]
        else:
            self._qd = raw
        self._q_prev = qa
        return np.array(self._qd)


def filter_gain(filter_hz: float, dt_s: float) -> float:
    """The first-order low-pass's gain over one step: the share of a new raw sample that reaches
    the estimate (``1 - exp(-2 pi f dt)``; 1 for ``filter_hz`` = 0, no filter)."""
    return 1.0 - math.exp(-2.0 * math.pi * filter_hz * dt_s) if filter_hz > 0.0 else 1.0


def count_noise_warning(counts_per_rad: Sequence[float], period_s: float, filter_hz: float,
                        tolerance_rad_s: float) -> str | None:
    """A sentence for the log when one count's flicker reads as more velocity than the settled
    start's tolerance at this period and filter, else None.

    One encoder count of flicker at rest reads as ``gain / (counts_per_rad * period_s)`` rad/s
    (:func:`filter_gain`; unfiltered, at 1 kHz 0.154 rad/s on the Scorbot's joints 2 and 3, at
    100 Hz 0.015).  Above ``tolerance_rad_s`` the hold law hunts by several counts after a move
    (measured at 1 kHz unfiltered: the start settled 1-3 s after the approach instead of at its
    end, and now and then not within the timeout), and every command carries K_D times that noise.
    A low enough ``filter_hz`` (``loop.velocity_filter_hz``: 50 Hz at 1 kHz reads 0.042 rad/s) is
    the remedy.
    """
    noise = filter_gain(filter_hz, period_s) * max(1.0 / abs(c) for c in counts_per_rad) / period_s
    if noise <= tolerance_rad_s:
        return None
    setting = (f"loop.velocity_filter_hz = {filter_hz:g}" if filter_hz > 0.0 else "loop.velocity_filter_hz is 0")
    return (f"{setting} at a {period_s * 1e3:g} ms period: one encoder count reads as {noise:.3f} rad/s of velocity, "
            f"above the settled start's {tolerance_rad_s:g} rad/s, and K_D times it goes into every command; "
            f"set loop.velocity_filter_hz lower (50 at 1 kHz, docs/operations.md)")


def velocity_setup_warnings(counts_per_rad: Sequence[float], period_s: float, filter_hz: float,
                            tolerance_rad_s: float, measures_velocity: bool) -> list[tuple[str, str]]:
    """The start-up warnings about the velocity estimate, as (log event, sentence): the loop's
    ``setup_warnings`` and ``scorbotd --check``.  None when the device measures velocity."""
    if measures_velocity:
        return []
    noisy = count_noise_warning(counts_per_rad, period_s, filter_hz, tolerance_rad_s)
    return [("velocity_count_noise", noisy)] if noisy else []
