"""Python's garbage collector kept out of the powered cycles."""
from __future__ import annotations

import gc


class GcGuard:
    """Freezes and disables the collector while the arm is powered, collects when it is not.

    Args:
        enabled: False leaves the collector alone (``LoopConfig.gc_freeze``).
    """

    def __init__(self, enabled: bool) -> None:
        self._enabled = enabled
        self._frozen = False

    def update(self, powered: bool) -> None:
        """After each cycle: ``powered`` is whether the arm is powered now."""
        if not self._enabled:
            return
        if powered and not self._frozen:
            # No collect here: a full collection can take longer than the device watchdog.
            # Collections happen while DISABLED, where nothing moves.
            gc.freeze()
            gc.disable()
            self._frozen = True
        elif not powered and self._frozen:
            self.release()
            gc.collect()   # nothing moves now: a long cycle is harmless

    def release(self) -> None:
        """The collector back to normal (at close, or when the arm is no longer powered)."""
        if self._frozen:
            gc.unfreeze()
            gc.enable()
            self._frozen = False
