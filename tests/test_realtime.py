"""daemon/realtime.py: the loop thread's timer slack (the other settings need privileges and are
covered where the service applies them: their refusal is a warning, tests/test_service_e2e.py)."""
from __future__ import annotations

import sys
import threading
from typing import Any

import pytest

from daemon.loop import LoopConfig
from daemon.realtime import apply_realtime, timer_slack_ns

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl timer slack is Linux's")


def _in_thread(fn: Any) -> Any:
    """Run ``fn`` on a thread of its own: the slack is per thread, the test runner's stays as it is."""
    out: list[Any] = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join(10)
    return out[0]


@linux_only
@pytest.mark.parametrize("ns", [1, 1000, 250_000])
def test_the_timer_slack_asked_for_is_the_threads_slack(ns: int) -> None:
    warnings, after = _in_thread(lambda: (apply_realtime(timer_slack_ns=ns), timer_slack_ns()))
    assert warnings == [] and after == ns


@linux_only
def test_no_slack_asked_for_keeps_the_kernels() -> None:
    before, warnings, after = _in_thread(lambda: (timer_slack_ns(), apply_realtime(), timer_slack_ns()))
    assert warnings == [] and after == before


@pytest.mark.parametrize("bad", [0, -5, 1.5, True, "1000"])
def test_a_timer_slack_that_is_not_a_positive_whole_number_is_a_config_error(bad: Any) -> None:
    with pytest.raises(ValueError, match="timer_slack_ns"):
        apply_realtime(timer_slack_ns=bad)


def test_the_loops_default_slack_is_small_and_none_keeps_the_kernels() -> None:
    # 1 us: a sleep to the deadline may end up to this much late instead of the kernel's 50 us.
    assert LoopConfig().timer_slack_ns == 1000
    assert LoopConfig(timer_slack_ns=None).timer_slack_ns is None
