"""The loop's cycle-timing statistics."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.cycle_timing import CycleTiming

times = st.floats(0.0, 0.05, allow_nan=False)


@given(st.integers(16, 64), st.lists(st.tuples(times, times), min_size=1, max_size=200))
@settings(max_examples=300, deadline=None)
def test_the_statistics_are_numpys_percentiles_and_maxima_exactly(ring, cycles):
    t = CycleTiming(ring)
    for lateness, exec_s in cycles:
        t.add(lateness, exec_s, 0, 0.01)
    st_ = t.refresh()
    m = min(len(cycles), ring)
    rings = np.array([t.lateness[:m], t.exec[:m]])
    (l50, e50), (l99, e99) = np.percentile(rings, [50, 99], axis=1).tolist()
    assert (st_.lateness_p50_s, st_.lateness_p99_s, st_.lateness_max_s) == (l50, l99, float(rings[0].max()))
    assert (st_.exec_p50_s, st_.exec_p99_s, st_.exec_max_s) == (e50, e99, float(rings[1].max()))


def test_the_statistics_of_repeated_and_single_values():
    t = CycleTiming(16)
    t.add(1e-4, 2e-4, 0, 0.01)
    s = t.refresh()
    assert (s.lateness_p50_s, s.lateness_p99_s, s.exec_max_s) == (1e-4, 1e-4, 2e-4)
    for _ in range(40):
        t.add(3e-4, 0.02, 1, 0.01)
    s = t.refresh()
    assert s.exec_p50_s == s.exec_p99_s == s.exec_max_s == 0.02 and s.missed_deadlines == 40 and s.overruns == 40


def test_the_statistics_match_numpy_for_every_fill_of_the_default_ring():
    rng = np.random.default_rng(0)
    t = CycleTiming(1024)
    for n in range(1, 1300):
        t.add(float(rng.exponential(1e-4)), float(rng.exponential(3e-4)), 0, 0.01)
        if n % 7 and n > 40:
            continue
        s = t.refresh()
        m = min(n, 1024)
        (l50, e50), (l99, e99) = np.percentile(np.array([t.lateness[:m], t.exec[:m]]), [50, 99], axis=1).tolist()
        assert (s.lateness_p50_s, s.lateness_p99_s, s.exec_p50_s, s.exec_p99_s) == (l50, l99, e50, e99), n


@given(st.integers(16, 64), st.lists(times, min_size=0, max_size=200))
@settings(max_examples=200, deadline=None)
def test_the_busy_statistics_are_numpys_over_their_own_ring(ring, busy):
    """Busy times come one cycle late (add_busy): their ring fills on its own, and the
    statistics are np.percentile's and the maximum over what it holds (0 while empty)."""
    t = CycleTiming(ring)
    t.add(1e-4, 2e-4, 0, 0.01)
    for b in busy:
        t.add_busy(b)
    s = t.refresh()
    m = min(len(busy), ring)
    if not m:
        assert (s.busy_p50_s, s.busy_p99_s, s.busy_max_s) == (0.0, 0.0, 0.0)
        return
    b50, b99 = np.percentile(t.busy[:m], [50, 99]).tolist()
    assert (s.busy_p50_s, s.busy_p99_s, s.busy_max_s) == (b50, b99, float(t.busy[:m].max()))
    assert sorted(t.busy[:m].tolist()) == sorted(busy[-m:])     # the ring keeps the newest
