"""The bumpless hand-over from the daemon's hold law to a tracking controller.

When a trajectory's tracking begins, the hold law (controller/hold.py) has been holding the start
pose with its model feed-forward and its integrator: its last command u_h is what the arm needs
to stay there.  A tracking law whose networks start at zero weights does not have that command
(the PD law has no gravity term at all), so without a hand-over the arm drops in the first
sample.  The hand-over adds an offset outside the networks, in the u scale:

    U_O(0) = u_h - (U_PD + U_D)(0),    U_O(k) = U_O(0) exp(-k h / decay_s)

(U_PD + U_D: the shared PD law terms of the tracking controller's first step, controller/pd.py),
so the first tracking command continues the hold law's last one: exactly for PD and for the MNN
(whose first command uses W = 0), and up to the actor's output after its first internal loop for
DHP.  The offset then decays: the learners take the load over as they learn (their weights still
start at zero: the offset is no network's), and PD ends as the article's PD baseline.  DHP's
predictive model counts the offset as the known part of the command it is (controller/dhp.py).
The offset is reported inside U_D (the signals the law computes without learning), so the parts
still add up to u.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


class HandOverOffset:
    """U_O(k) of the module docstring.

    Args:
        u_last: the last command of the law before [-], three joints.
        decay_s: the offset's time constant [s].

    Raises:
        ValueError: u_last is not three finite values, or decay_s is not positive and finite.
    """

    def __init__(self, u_last: Sequence[float], decay_s: float) -> None:
        u = np.array(u_last, dtype=np.float64)
        if u.shape != (3,) or not np.isfinite(u).all():
            raise ValueError(f"the hand-over needs the last command of three joints, finite, got {u_last!r}")
        if not (math.isfinite(decay_s) and decay_s > 0.0):
            raise ValueError(f"the hand-over's decay time must be a positive number of seconds, got {decay_s!r}")
        self.u_last = u
        self.decay_s = float(decay_s)
        self._value: np.ndarray | None = None
        self._factor = 1.0

    @property
    def started(self) -> bool:
        """The first tracking step has fixed U_O(0)."""
        return self._value is not None

    def take(self, pd_part: np.ndarray, h: float) -> np.ndarray:
        """U_O of this step (a new array); ``pd_part`` (U_PD + U_D of this step) is used by the
        first call only, ``h`` [s] is the sample time."""
        if self._value is None:
            self._value = self.u_last - pd_part
            self._factor = math.exp(-h / self.decay_s)
        now = self._value.copy()
        self._value *= self._factor
        return now

    def running(self) -> tuple[np.ndarray, float]:
        """Once :attr:`started`: U_O of the next step (the array itself) and the per-step factor,
        for a compiled step that uses the value and then advances it in place (value *= factor),
        which gives the same floats as :meth:`take` without its two small-array operations.

        Raises:
            RuntimeError: the first step has not fixed U_O(0) yet (call :meth:`take`).
        """
        if self._value is None:
            raise RuntimeError("the hand-over offset has not started: its first step needs take()")
        return self._value, self._factor
