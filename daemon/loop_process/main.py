"""The loop process's life: open the driver, say hello, cycle until the shutdown, exit.

Runs in the child the service forks (:func:`run` never returns to the service's code: the
caller ``os._exit``\\ s with its result).  SIGTERM and SIGINT ask the loop for its controlled stop
(systemd signals every process of the unit).  Exit codes: :data:`EXIT_OK` after a requested
shutdown, :data:`EXIT_SERVER_LOST` after the category-1 stop for a lost server process,
:data:`EXIT_OPEN_FAILED` when the driver did not open, :data:`EXIT_FAILED` when the loop raised.
"""
from __future__ import annotations

import marshal
import os
import signal
from typing import Any

import structlog

from daemon.ipc import frames
from daemon.loop_process.endpoint import LoopEndpoint
from daemon.thread_names import name_os_thread

EXIT_OK, EXIT_FAILED, EXIT_SERVER_LOST, EXIT_OPEN_FAILED = 0, 1, 4, 3
log = structlog.get_logger("scorbotd.loop")


def run(loop: Any, endpoint: LoopEndpoint) -> int:
    """The child's whole life (see the module docstring)."""
    name_os_thread("scorbotd-loop")   # top -H / ps tell the loop process from the server (15 bytes max)
    endpoint.prepare_child()

    def on_signal(_signum: int, _frame: Any) -> None:
        loop.request_shutdown()      # flags only (runs between two bytecodes of the loop)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        loop.open()
    except (OSError, TimeoutError) as exc:
        endpoint.send_now(frames.OPEN_FAILED, marshal.dumps((f"{type(exc).__name__}: {exc}",)))
        return EXIT_OPEN_FAILED
    endpoint.send_now(frames.HELLO, marshal.dumps((os.getpid(),)))
    code = EXIT_OK
    try:
        loop.run(until=endpoint.after_cycle)
    except Exception as exc:  # noqa: BLE001 - the loop's last line: outputs off below, then exit 1
        log.exception("loop_failed", error=f"{type(exc).__name__}: {exc}")
        code = EXIT_FAILED
    finally:
        loop.close()
    if endpoint.server_lost:
        code = EXIT_SERVER_LOST
        # Nobody is left to log for us: one line on the unit's stderr (journal).
        applied = getattr(getattr(loop.driver, "sim", None), "applied", None)
        log.error("server_process_lost", cause=endpoint.server_lost, state=loop.state.name,
                  u=list(loop.status().u), applied=None if applied is None else [float(x) for x in applied])
    endpoint.close()
    return code
