"""Compiled numerics: numba's ``njit`` for the few hot kernels (the plant's RK4, the DHP step).

Why numba (a dependency the brief did not list): the offline scenario must run >= 100x real time,
i.e. a whole control cycle (plant, law, loop) in <= 100 us, and on Python floats the plant's RK4
alone took ~100 us and the DHP step ~80 us.  The alternatives were a hand-written C extension
(a compiler on every lab PC, a second language, a build step) or numba, which is well kept, ships
wheels for CPython 3.11+ and compiles the *same* Python source: with ``NUMBA_DISABLE_JIT=1`` these
kernels run as ordinary Python, so there is still one implementation of each formula.

Every kernel is declared with an explicit signature, so it is compiled when its module is
imported, never inside a control cycle (a first-call compile would be a multi-second overrun).
The machine code is cached on disk, in a directory named after a hash of every kernel module's
source and the numba version (:data:`CACHE_DIR`, under ``NUMBA_CACHE_DIR`` where that is set, as
the systemd unit does, else under ``controller/__pycache__``).  numba itself judges a cache entry
only by its own file's size and time stamp, so a kernel that calls another module's kernel (DHP
and PD call the plant model's) would keep running the old machine code after that module
changed; a new directory for every change of any kernel source rules that out.  Where no cache
directory is writable the kernels are compiled in memory instead, which only costs start-up time.
Old directories are not removed (a few hundred kB each).
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numba
import numpy as np

F = TypeVar("F", bound=Callable[..., Any])

#: The modules that define kernels (or that kernels call): their sources name the cache directory.
KERNEL_SOURCES = ("jit.py", "plant_model.py", "pd.py", "dhp.py", "mnn.py")


def _cache_dir() -> Path | None:
    """The writable cache directory for this exact set of kernel sources, or None (no cache)."""
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256(numba.__version__.encode())
    for name in KERNEL_SOURCES:
        digest.update((here / name).read_bytes())
    base = Path(os.environ["NUMBA_CACHE_DIR"]) if os.environ.get("NUMBA_CACHE_DIR") else here / "__pycache__"
    path = base / f"scorbot-kernels-{digest.hexdigest()[:16]}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=path).close()       # writable, as numba will need it
    except OSError:
        return None
    return path


#: Where the kernels' machine code is cached (None: compiled in memory at every start).
CACHE_DIR = _cache_dir()
if CACHE_DIR is not None:
    numba.config.CACHE_DIR = str(CACHE_DIR)   # numba's first cache locator: "user provided"


def kernel(signature: str) -> Callable[[F], F]:
    """``numba.njit(signature)``, cached on disk where possible.

    The kernels keep the GIL (numba's ``nogil`` is off on purpose): they run for microseconds, too
    short for another thread to use, and a control cycle that let go of the GIL in the middle would
    have to wait to get it back from the socket server (up to the interpreter's switch interval,
    5 ms) before it could write the outputs.

    Raises:
        numba.core.errors.TypingError: the function does not compile for ``signature`` (at import).
    """
    def wrap(fn: F) -> F:
        if CACHE_DIR is not None:
            # numba raises RuntimeError("cannot cache function ...") when no cache location works
            # after all: then compile without a cache, below.
            with contextlib.suppress(RuntimeError):
                return numba.njit(signature, cache=True)(fn)  # type: ignore[no-any-return]
        return numba.njit(signature, cache=False)(fn)  # type: ignore[no-any-return]
    return wrap


@kernel("float64(float64[::1])")
def _first(x: np.ndarray) -> float:
    return x[0]


# The first call of any compiled function initialises numba's runtime (~10 ms here): do it now, at
# import, so that it never lands in a control cycle (the first powered cycle would overrun).
_first(np.zeros(1))

__all__ = ["CACHE_DIR", "KERNEL_SOURCES", "kernel"]
