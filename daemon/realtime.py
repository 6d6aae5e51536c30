"""Real-time settings of the loop thread: SCHED_FIFO priority, CPU affinity, locked memory.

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


def apply_realtime(priority: int | None = None, cpu_affinity: Sequence[int] | None = None,
                   lock_memory: bool = False) -> list[str]:
    """Apply what is asked; return warnings for what was not granted (empty: all granted).

    Args:
        priority: SCHED_FIFO priority 1..99, or None to keep the default scheduler.
        cpu_affinity: CPUs the thread may run on, or None to keep the current set.
        lock_memory: mlockall(MCL_CURRENT | MCL_FUTURE), so page faults never stall a cycle.

    Raises:
        ValueError: ``priority`` outside 1..99 or an empty/negative CPU list (a config error).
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
    return warnings


def _mlockall() -> list[str]:
    name = ctypes.util.find_library("c")
    if name is None:
        return ["mlockall not available (no C library found); memory stays pageable"]
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        err = ctypes.get_errno()
        return [f"mlockall refused ({os.strerror(err)}); raise LimitMEMLOCK in the service's unit"]
    return []
