"""Compiled numerics: numba's ``njit`` for the few hot kernels (the plant's RK4, the DHP step).

Why numba (a dependency the brief did not list): the offline scenario must run >= 100x real time,
i.e. a whole control cycle (plant, law, loop) in <= 100 us, and on Python floats the plant's RK4
alone took ~100 us and the DHP step ~80 us.  The alternatives were a hand-written C extension
(a compiler on every lab PC, a second language, a build step) or numba, which is well kept, ships
wheels for CPython 3.11+ and compiles the *same* Python source: with ``NUMBA_DISABLE_JIT=1`` these
kernels run as ordinary Python, so there is still one implementation of each formula.

Every kernel is declared with an explicit signature, so it is compiled when its module is
imported, never inside a control cycle (a first-call compile would be a multi-second overrun).
The machine code is cached on disk (``__pycache__`` beside the source, or ``NUMBA_CACHE_DIR``:
the systemd unit points it at the service's cache directory); where no cache location is writable
the kernel is compiled in memory instead, which only costs start-up time.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba
import numpy as np

F = TypeVar("F", bound=Callable[..., Any])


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
        try:
            return numba.njit(signature, cache=True)(fn)  # type: ignore[no-any-return]
        except RuntimeError:
            # numba raises RuntimeError("cannot cache function ...") when no cache directory is
            # writable (a read-only install without NUMBA_CACHE_DIR): compile without a cache.
            return numba.njit(signature, cache=False)(fn)  # type: ignore[no-any-return]
    return wrap


@kernel("float64(float64[::1])")
def _first(x: np.ndarray) -> float:
    return x[0]


# The first call of any compiled function initialises numba's runtime (~10 ms here): do it now, at
# import, so that it never lands in a control cycle (the first powered cycle would overrun).
_first(np.zeros(1))

__all__ = ["kernel"]
