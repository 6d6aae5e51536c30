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
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.filter_hz * dt)
            self._qd = [v + alpha * (r - v) for v, r in zip(self._qd, raw)]
        else:
            self._qd = raw
        self._q_prev = qa
        return np.array(self._qd)


def count_noise_warning(counts_per_rad: Sequence[float], period_s: float, filter_hz: float,
                        tolerance_rad_s: float) -> str | None:
    """A sentence for the log when differenced counts are too noisy for this period, else None.

    One encoder count of flicker at rest reads as ``1 / (counts_per_rad * period_s)`` rad/s (at
    1 kHz 0.154 rad/s on the Scorbot's joints 2 and 3, at 100 Hz 0.015).  Unfiltered, above the
    settled start's velocity tolerance ``tolerance_rad_s``, the hold law hunts by several counts
    after a move (measured at 1 kHz: the start settled 1-3 s after the approach instead of at its
    end, and now and then not within the timeout), and every command carries K_D times that noise.
    ``filter_hz`` > 0 (``loop.velocity_filter_hz``) is the remedy, so it silences the warning.
    """
    if filter_hz > 0.0:
        return None
    noise = max(1.0 / abs(c) for c in counts_per_rad) / period_s
    if noise <= tolerance_rad_s:
        return None
    return (f"loop.velocity_filter_hz is 0 at a {period_s * 1e3:g} ms period: one encoder count reads as "
            f"{noise:.3f} rad/s of velocity, above the settled start's {tolerance_rad_s:g} rad/s, and K_D times it "
            f"goes into every command; set loop.velocity_filter_hz (100 at 1 kHz, docs/operations.md)")
