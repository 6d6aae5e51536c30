"""What the tests that drive a real scorbotd process share: waiting for a condition with the
daemon's log in the failure, and finding its loop process."""
from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path


def wait_until(cond: Callable[[], object], what: str, limit_s: float, log: Callable[[], str], *,
               poll_s: float = 0.05, log_chars: int = 2000) -> None:
    """Poll ``cond`` every ``poll_s`` until it is true.  ``limit_s`` is a generous bound on a
    loaded machine, not a timing test.

    Raises:
        AssertionError: after ``limit_s`` [s], naming ``what`` and ending with the log's tail.
    """
    deadline = time.monotonic() + limit_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}; log: {log()[-log_chars:]}")
        time.sleep(poll_s)


def loop_process_pid(service_pid: int) -> int:
    """The pid of scorbotd's loop process: the service's one child (Linux /proc)."""
    children = Path(f"/proc/{service_pid}/task/{service_pid}/children").read_text().split()
    assert len(children) == 1, f"scorbotd should have one child (the loop process), has {children}"
    return int(children[0])
