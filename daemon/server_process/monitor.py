"""The service's watcher of the loop, in the server process: systemd and the log.

READY once the loop cycles; WATCHDOG=1 only while the published cycle counter advances (the
status comes from the loop process's shared memory, so a stuck or dead loop process, or a stuck
server process, lets systemd's watchdog fire); STATUS lines; a log line per state change and per
fault; a periodic loop-statistics summary.  Never a line per cycle.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import structlog

from daemon.sdnotify import Notifier
from daemon.thread_names import named

log = structlog.get_logger("scorbotd")


class Monitor:
    """A thread that watches the loop from outside: systemd readiness and watchdog, state-change
    and fault log lines, and a periodic loop-statistics summary.  Never a line per cycle."""

    def __init__(self, loop: Any, notifier: Notifier, server: Any = None, *,
                 summary_interval_s: float = 60.0, poll_s: float = 0.1,
                 on_poll: Callable[[], None] | None = None) -> None:
        self.loop, self.notifier, self.server = loop, notifier, server
        self.on_poll = on_poll
        self.summary_interval_s, self.poll_s = summary_interval_s, poll_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.ready_sent = False
        self.watchdog_pings = 0

    def start(self) -> None:
        self._thread = threading.Thread(target=named(self._run, "systemd-monitor"), name="scorbotd-monitor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        last_state, seen_faults, warned = None, set(), 0
        last_cycle, last_ping, last_summary, last_missed = -1, 0.0, time.monotonic(), 0
        wd_interval = self.notifier.watchdog_s
        while not self._stop.wait(self.poll_s):
            if self.on_poll is not None:
                self.on_poll()
            cycle, snap, now = self.loop.cycle_count, self.loop.status(), time.monotonic()
            if cycle > 0 and not self.ready_sent:
                self.ready_sent = True
                self.notifier.ready(f"state {snap.state}")
                log.info("ready", state=snap.state, cycle=cycle)
            if self.ready_sent:
                # The loop process reports them once it runs (they may come after READY).
                warnings = getattr(self.loop, "realtime_warnings", [])
                for warning in warnings[warned:]:
                    log.warning("realtime_not_granted", detail=warning)
                warned = len(warnings)
            if snap.state != last_state:
                log.info("state_change", old=last_state, new=snap.state, cycle=snap.cycle)
                self.notifier.status(_status_line(snap))
                last_state = snap.state
            for fault in snap.faults:
                key = (fault.kind, fault.cycle)
                if key not in seen_faults:
                    seen_faults.add(key)
                    log.warning("fault", **fault.to_dict(), state=snap.state, q=snap.q, u=snap.u)
            # The watchdog is kept only while the loop turns: a stuck loop lets systemd kill us.
            if wd_interval and cycle > last_cycle and now - last_ping >= wd_interval:
                self.notifier.watchdog()
                self.watchdog_pings += 1
                last_cycle, last_ping = cycle, now
            if now - last_summary >= self.summary_interval_s:
                last_summary = now
                last_missed = self._summary(snap, cycle, last_missed)

    def _summary(self, snap: Any, cycle: int, last_missed: int) -> int:
        stats = snap.loop.to_dict()
        clients = self.server.client_count if self.server else 0
        log.info("loop_stats", cycle=cycle, state=snap.state, clients=clients, **stats)
        missed = stats.get("missed_deadlines", 0)
        if missed > last_missed:
            log.warning("deadlines_missed", since_last_summary=missed - last_missed, total=missed)
        self.notifier.status(_status_line(snap))
        return missed


def _status_line(snap: Any) -> str:
    text = f"state {snap.state}, cycle {snap.cycle}"
    if snap.run is not None:
        text += f", {snap.run.trajectory} with {snap.run.controller} {100 * snap.run.progress:.0f}%"
    if snap.faults:
        text += f", fault {snap.faults[-1].describe()}"
    return text
