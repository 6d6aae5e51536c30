"""Timing of the loop's cycles: lateness and execution time, and the overrun count."""
from __future__ import annotations

import numpy as np

from daemon.operator import LoopStats


class CycleTiming:
    """Rings of recent lateness and execution times [s]; statistics recomputed on :meth:`refresh`.

    Attributes:
        lateness, exec: the rings (``n`` entries written so far, oldest overwritten first).
        missed: deadlines missed in total; overruns: cycles longer than the period in total.
        consecutive_bad: cycles in a row that missed their deadline or overran (the loop's
            overrun fault looks at it, and clears it when it latches).
        stats: the statistics of the last :meth:`refresh`.
    """

    def __init__(self, n: int) -> None:
        self._rings = np.zeros((2, n))   # both rings in one array: refresh is one percentile call
        self.lateness = self._rings[0]
        self.exec = self._rings[1]
        self.n = 0
        self.missed = 0
        self.overruns = 0
        self.consecutive_bad = 0
        self.stats = LoopStats()

    def add(self, lateness_s: float, exec_s: float, missed: int, period_s: float) -> None:
        """One cycle: how late it woke [s], how long it ran [s], deadlines it missed."""
        i = self.n % len(self.lateness)
        self.lateness[i] = lateness_s
        self.exec[i] = exec_s
        self.n += 1
        self.missed += missed
        over = exec_s > period_s
        self.overruns += over
        self.consecutive_bad = self.consecutive_bad + 1 if (missed or over) else 0

    def refresh(self) -> LoopStats:
        """Percentiles and maxima over the rings (kept in ``stats``)."""
        m = min(self.n, len(self.lateness))
        if m:
            rings = self._rings[:, :m]
            (lp50, ep50), (lp99, ep99) = np.percentile(rings, [50, 99], axis=1).tolist()
            lmax, emax = rings.max(axis=1).tolist()
            self.stats = LoopStats(lp50, lp99, lmax, ep50, ep99, emax, self.missed, self.overruns)
        return self.stats
