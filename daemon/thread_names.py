"""OS-level thread names, so that ``top -H`` / ``ps -L`` tell the daemon's threads apart.

Python's ``threading.Thread(name=...)`` names a thread for Python only (3.11 does not pass it to
the kernel): every thread showed as "scorbotd".  :func:`name_os_thread` sets the calling
thread's kernel name (``prctl(PR_SET_NAME)``, at most 15 bytes), best effort.  The main thread
keeps the process's name "scorbotd" (``pidof scorbotd`` reads it) in the server process; the loop
process names itself "scorbotd-loop".
"""
from __future__ import annotations

import ctypes
import ctypes.util
import sys
from collections.abc import Callable
from typing import Any

PR_SET_NAME = 15          # prctl(2)
MAX_NAME_BYTES = 15       # the kernel's TASK_COMM_LEN is 16 with the NUL

_libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True) if sys.platform.startswith("linux") else None


def name_os_thread(name: str) -> bool:
    """Give the calling thread the kernel name ``name`` (cut to 15 bytes).  False where the
    platform has no prctl or it refused (the thread keeps its old name; nothing else changes)."""
    if _libc is None:
        return False
    raw = name.encode("ascii", "replace")[:MAX_NAME_BYTES]
    return _libc.prctl(PR_SET_NAME, ctypes.c_char_p(raw), 0, 0, 0) == 0


def named(target: Callable[..., Any], name: str) -> Callable[..., Any]:
    """``target`` run under the kernel thread name ``name`` (for ``threading.Thread(target=...)``)."""
    def run(*args: Any, **kwargs: Any) -> Any:
        name_os_thread(name)
        return target(*args, **kwargs)
    return run
