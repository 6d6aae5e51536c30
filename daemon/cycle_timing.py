"""Timing of the loop's cycles: lateness, execution and busy time, and the overrun count."""
from __future__ import annotations

import math

import numpy as np

from daemon.operator import LoopStats


class CycleTiming:
    """Rings of recent lateness and execution times [s]; statistics recomputed on :meth:`refresh`.

    Attributes:
        lateness, exec: the rings (``n`` entries written so far, oldest overwritten first).
        busy: the ring of whole cycles, wake-up to the next wait (``n_busy`` entries: a cycle's
            busy time is known only when the next one begins).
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
        self.busy = np.zeros(n)
        self.n_busy = 0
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

    def add_busy(self, busy_s: float) -> None:
        """The previous cycle's busy time [s]: from its wake-up to this cycle's wait."""
        self.busy[self.n_busy % len(self.busy)] = busy_s
        self.n_busy += 1

    def refresh(self) -> LoopStats:
        """Percentiles and maxima over the rings (kept in ``stats``): the values of
        ``np.percentile(rings, [50, 99], axis=1)`` ("linear" method) and ``rings.max(axis=1)``,
        computed from one sort (np.percentile's own machinery cost ~50-250 us a call)."""
        m = min(self.n, len(self.lateness))
        if m:
            s = np.sort(self._rings[:, :m], axis=1)
            (l50, e50), (l99, e99), (lmax, emax) = (_percentile(s, m, 0.5), _percentile(s, m, 99 / 100),
                                                   s[:, m - 1].tolist())
            if math.isnan(lmax) or math.isnan(emax):    # never from the clocks; numpy's NaN rules then
                (l50, e50), (l99, e99) = np.percentile(self._rings[:, :m], [50, 99], axis=1).tolist()
            b50 = b99 = bmax = 0.0
            mb = min(self.n_busy, len(self.busy))
            if mb:
                sb = np.sort(self.busy[:mb])[None, :]
                (b50,), (b99,), bmax = _percentile(sb, mb, 0.5), _percentile(sb, mb, 99 / 100), float(sb[0, mb - 1])
                if math.isnan(bmax):
                    b50, b99 = np.percentile(self.busy[:mb], [50, 99]).tolist()
            self.stats = LoopStats(l50, l99, lmax, e50, e99, emax, self.missed, self.overruns, b50, b99, bmax)
        return self.stats


def _percentile(s: np.ndarray, m: int, q: float) -> list[float]:
    """The ``q`` quantile (0..1) of each row of ``s`` (rows sorted, ``m`` values each), by
    np.percentile's "linear" method operation for operation: the virtual index (m - 1) q, its
    floor and the next one (the last value at or past the end), and numpy's _lerp."""
    vi = (m - 1) * q
    if vi >= m - 1:
        return s[:, m - 1].tolist()
    lo = math.floor(vi)
    gamma = vi - lo
    out = []
    for a, b in s[:, lo:lo + 2].tolist():
        diff = b - a
        out.append(b - diff * (1 - gamma) if gamma >= 0.5 else a + diff * gamma)
    return out


def run_timing(lateness_s: np.ndarray, exec_s: np.ndarray, period_s: float | None) -> dict[str, float | int]:
    """The loop timing of one recorded run (result.json's ``loop_timing``): how many cycles,
    wake-up lateness and execution time p50/p99/max [s] (np.percentile, "linear"), and, given
    the period, the cycles that woke a whole period late (a deadline missed) and that ran
    longer than the period (overruns)."""
    n = int(min(len(lateness_s), len(exec_s)))
    out: dict[str, float | int] = {"cycles": n}
    if n == 0:
        return out
    (l50, l99), (e50, e99) = np.percentile(np.stack([lateness_s[:n], exec_s[:n]]), [50, 99], axis=1).T.tolist()
    out.update({"lateness_p50_s": l50, "lateness_p99_s": l99, "lateness_max_s": float(np.max(lateness_s[:n])),
                "exec_p50_s": e50, "exec_p99_s": e99, "exec_max_s": float(np.max(exec_s[:n]))})
    if period_s:
        out.update({"period_s": float(period_s), "late_cycles": int(np.count_nonzero(lateness_s[:n] >= period_s)),
                    "overruns": int(np.count_nonzero(exec_s[:n] > period_s))})
    return out
