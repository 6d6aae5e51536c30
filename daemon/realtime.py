"""Real-time settings of the loop thread: SCHED_FIFO priority, CPU affinity, locked memory, timer
slack.

Each is applied only when asked for and only as far as the system permits (an unprivileged user,
a container, a non-Linux system).  :func:`apply_realtime` never raises for a refusal: it returns
one human-readable warning per setting that was not granted, which the service logs once.
Call it from the thread that runs the loop (on Linux, pid 0 means the calling thread).
"""
from __future__ import annotations

import ctypes
import ctypes.util
import os
from collections.abc import Sequence

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30     # <linux/prctl.h>


def apply_realtime(priority: int | None = None, cpu_affinity: Sequence[int] | None = None,
                   lock_memory: bool = False, timer_slack_ns: int | None = None) -> list[str]:
    """Apply what is asked; return warnings for what was not granted (empty: all granted).

    Args:
        priority: SCHED_FIFO priority 1..99, or None to keep the default scheduler.
        cpu_affinity: CPUs the thread may run on, or None to keep the current set.
        lock_memory: mlockall(MCL_CURRENT | MCL_FUTURE), so page faults never stall a cycle.
        timer_slack_ns: the thread's timer slack [ns] (prctl PR_SET_TIMERSLACK), or None to keep
            the kernel's (50 us for a normal thread).  The kernel may fire a sleep's timer up to
            the slack late to batch wake-ups; a loop that sleeps to a deadline every period wants
            it small.  Needs no privilege; a SCHED_FIFO thread has no slack anyway.

    Raises:
        ValueError: ``priority`` outside 1..99, an empty/negative CPU list or a timer slack below
            1 ns (a config error).
    """
    warnings: list[str] = []
    if priority is not None:
        if isinstance(priority, bool) or not isinstance(priority, int) or not 1 <= priority <= 99:
            raise ValueError(f"realtime_priority must be a whole number 1..99, got {priority!r}")
        setter = getattr(os, "sched_setscheduler", None)
        if setter is None:
            warnings.append("SCHED_FIFO not available on this system; running with the default scheduler")
        else:
            try:
                setter(0, os.SCHED_FIFO, os.sched_param(priority))
            except OSError as exc:
                warnings.append(f"SCHED_FIFO priority {priority} not granted ({exc.strerror or exc}); "
                                "give the service CAP_SYS_NICE or LimitRTPRIO in its unit")
    if cpu_affinity is not None:
        cpus = list(cpu_affinity)
        if not cpus or any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in cpus):
            raise ValueError(f"cpu_affinity must list CPU numbers >= 0, got {cpu_affinity!r}")
        setter = getattr(os, "sched_setaffinity", None)
        if setter is None:
            warnings.append("CPU affinity not available on this system")
        else:
            try:
                setter(0, cpus)
            except OSError as exc:
                warnings.append(f"CPU affinity {cpus} not granted ({exc.strerror or exc}); "
                                f"available CPUs: {sorted(os.sched_getaffinity(0))}")
    if lock_memory:
        warnings.extend(_mlockall())
    if timer_slack_ns is not None:
        if isinstance(timer_slack_ns, bool) or not isinstance(timer_slack_ns, int) or timer_slack_ns < 1:
            # 0 would not mean "none": prctl resets the slack to the thread's default for it.
            raise ValueError(f"timer_slack_ns must be a whole number >= 1, got {timer_slack_ns!r}")
        warnings.extend(_set_timer_slack(timer_slack_ns))
    return warnings


def timer_slack_ns() -> int | None:
    """The calling thread's timer slack [ns], or None where it cannot be read (not Linux)."""
    libc = _libc()
    if libc is None:
        return None
    value = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
    return None if value < 0 else int(value)


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    return None if name is None else ctypes.CDLL(name, use_errno=True)


def _set_timer_slack(ns: int) -> list[str]:
    libc = _libc()
    if libc is None or not hasattr(libc, "prctl"):
        return ["timer slack not available on this system (no prctl); sleeps keep the kernel's slack"]
    if libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) != 0:
        err = ctypes.get_errno()
        return [f"timer slack {ns} ns refused ({os.strerror(err)}); sleeps keep the kernel's slack"]
    return []


def _mlockall() -> list[str]:
    libc = _libc()
    if libc is None:
        return ["mlockall not available (no C library found); memory stays pageable"]
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return [f"mlockall refused ({os.strerror(err)}); raise LimitMEMLOCK in the service's unit"]
    return []
