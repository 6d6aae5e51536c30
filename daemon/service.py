"""scorbotd: the service entry point.

Loads the configuration (config/loader.py), takes the single-instance locks (daemon/locks.py:
one daemon per socket and per device), closes the runs a dead daemon left without a result
(daemon/interrupted_runs.py), opens the driver, runs the control loop in the main
thread on the real clock, serves the operator socket from its own threads, and talks to systemd
(READY, WATCHDOG while the loop's cycle counter advances, STATUS, STOPPING).  SIGTERM or SIGINT
ask the loop for a controlled stop; the process exits when the loop has zeroed the outputs and
flushed the telemetry.

Exit codes: 0 clean stop, 1 fatal runtime error (driver, socket, loop), 2 bad configuration or
usage (a one-line message naming what is wrong, no traceback).
"""
from __future__ import annotations

import argparse
import faulthandler
import json
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import structlog

from config.loader import ENV_CONFIG, Override, ServiceConfig, load_service_config, parse_set_option
from config.schema import ConfigError
from daemon.locks import AlreadyRunning, InstanceLock, service_locks
from daemon.sdnotify import Notifier
from daemon.server import CommandHandler, OperatorServer
from daemon.thread_names import named

EXIT_OK, EXIT_RUNTIME, EXIT_CONFIG = 0, 1, 2
log = structlog.get_logger("scorbotd")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="scorbotd", description="Real-time DHP tracking-control daemon for the "
                                "Scorbot-ER 4pc (see docs/operations.md).")
    p.add_argument("--config", help=f"entry YAML of the deployment (default ${ENV_CONFIG}, else the shipped "
                                    "config/service/loopback.yaml)")
    p.add_argument("--socket", help="operator socket path (overrides service.socket_path)")
    p.add_argument("--run-dir", help="telemetry run directory (overrides service.run_dir)")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any entry-file key, e.g. --set loop.period_s=0.02 (repeatable)")
    p.add_argument("--check", action="store_true", help="load and check the configuration, then exit")
    p.add_argument("--print-config", action="store_true", help="print the resolved configuration as JSON")
    return p.parse_args(argv)


def command_line_overrides(args: argparse.Namespace) -> list[Override]:
    """The command line's overrides, in precedence order (later wins)."""
    out = [parse_set_option(text) for text in args.set]
    for flag, key in (("socket", "service.socket_path"), ("run_dir", "service.run_dir"),
                      ("log_level", "service.log_level")):
        value = getattr(args, flag)
        if value is not None:
            out.append(Override(key, value, f"command line --{flag.replace('_', '-')}"))
    return out


def log_kernel_cache() -> None:
    """Say where the compiled kernels are cached, or warn that none is writable, before anything
    imports them: loading the configuration builds the driver, whose plant model compiles its
    kernels at import (seconds without a cache, in silence otherwise)."""
    from controller import jit        # imports numba, compiles nothing

    if jit.CACHE_DIR is None:
        # Not an error: every start compiles the kernels in memory (a few seconds before READY).
        log.warning("kernel_cache_unwritable", detail="no writable NUMBA_CACHE_DIR or controller/__pycache__: "
                    "compiling the kernels now, a few seconds on every start")
    else:
        log.info("kernel_cache", path=str(jit.CACHE_DIR))


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    starting = not (args.check or args.print_config)
    if starting:
        from daemon import logging_setup

        logging_setup.configure("info")        # until the configured level is known (below)
        log_kernel_cache()
    try:
        cfg = load_service_config(args.config, command_line_overrides(args))
    except ConfigError as exc:
        print(f"scorbotd: bad configuration: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    if args.print_config:
        print(json.dumps(cfg.snapshot(), indent=2, default=str))
        return EXIT_OK
    if args.check:
        from daemon.preflight import check_run_dir, device_problems

        rd = check_run_dir(cfg.run_dir(), create=False)
        problems = [*device_problems(cfg.driver, cfg.driver_options), *([rd.error] if rd.error else [])]
        for text in [*problems, *([rd.warning] if rd.warning else [])]:
            print(f"scorbotd: {text}", file=sys.stderr)
        if problems:
            print(f"scorbotd: configuration OK ({cfg.sources['entry']}, driver {cfg.driver}), but it cannot "
                  "start as things are", file=sys.stderr)
            return EXIT_RUNTIME
        print(f"scorbotd: configuration OK ({cfg.sources['entry']}, driver {cfg.driver})")
        return EXIT_OK
    from daemon import logging_setup

    logging_setup.configure(cfg.service.log_level)
    faulthandler.register(signal.SIGUSR1, all_threads=True)   # kill -USR1: every thread's stack to the log
    return Service(cfg).run()


class Service:
    """One daemon process: build everything from ``cfg``, run until a signal, tear down."""

    def __init__(self, cfg: ServiceConfig) -> None:
        self.cfg = cfg
        self.notifier = Notifier()
        self._stop_requested = threading.Event()
        self._stop_signal = ""                  # the first stop signal's name (set by the handler)
        self._signals = 0
        self._stop_announced = False
        self._announce_lock = threading.Lock()
        self._locks: list[InstanceLock] = []

    def _release_locks(self) -> None:
        while self._locks:
            self._locks.pop().release()

    def run(self) -> int:
        from daemon.clock import RealClock
        from daemon.interrupted_runs import close_interrupted_runs
        from daemon.loop import ControlLoop
        from drivers.registry import create_driver

        cfg = self.cfg
        run_dir = cfg.run_dir()
        try:
            clock = RealClock(cfg.loop.period_s)
            driver = create_driver(cfg.driver, cfg.arm, cfg.driver_options, clock=clock.now)
            loop = ControlLoop(arm=cfg.arm, driver=driver, controllers=cfg.controllers, loop=cfg.loop,
                               safety=cfg.safety, clock=clock, run_root=run_dir, config_snapshot=cfg.snapshot())
        except (ConfigError, ValueError) as exc:
            print(f"scorbotd: bad configuration: {exc}", file=sys.stderr)
            return EXIT_CONFIG
        svc = cfg.service
        handler = CommandHandler(loop, arm=cfg.arm, run_root=run_dir, reply_timeout_s=svc.reply_timeout_s,
                                 status_period_s=cfg.loop.period_s, telemetry=loop.telemetry_writer)
        server = OperatorServer(cfg.socket_path(), handler, mode=svc.socket_mode_bits, group=svc.socket_group,
                                max_clients=svc.max_clients, idle_timeout_s=svc.client_idle_timeout_s)
        self._install_signals(loop)
        # One daemon per socket and per device: the locks before the socket, the driver or the
        # runs are touched (a second daemon must not close the first one's run as cut short).
        try:
            for lock in service_locks(server.path, cfg.driver, cfg.driver_options):
                lock.acquire()
                self._locks.append(lock)
        except OSError as exc:
            log.error("already_running" if isinstance(exc, AlreadyRunning) else "lock_failed", error=str(exc))
            print(f"scorbotd: {exc}", file=sys.stderr)
            self._release_locks()
            return EXIT_RUNTIME
        from daemon.preflight import check_run_dir

        rd = check_run_dir(run_dir, create=True)   # blamed on the run directory, not on the socket
        if rd.error:
            log.error("run_dir_failed", path=str(run_dir), error=rd.error)
            print(f"scorbotd: {rd.error}", file=sys.stderr)
            self._release_locks()
            loop.close()
            return EXIT_CONFIG
        if rd.warning:
            log.warning("run_dir_not_writable", path=str(run_dir), detail=rd.warning)
        try:                                  # the socket first: a second daemon fails before the driver
            close_interrupted_runs(run_dir)   # before any client can list them; logs each it closes
            server.start()
        except OSError as exc:
            log.error("socket_failed", path=str(server.path), error=str(exc))
            print(f"scorbotd: cannot listen on {server.path}: {exc}", file=sys.stderr)
            self._release_locks()
            return EXIT_RUNTIME
        try:
            loop.open()
        except (OSError, TimeoutError) as exc:
            log.error("driver_open_failed", driver=cfg.driver, error=str(exc))
            print(f"scorbotd: cannot open the {cfg.driver} driver: {exc}", file=sys.stderr)
            server.close()
            loop.close()
            self._release_locks()
            return EXIT_RUNTIME
        log.info("driver_open", driver=cfg.driver, period_s=cfg.loop.period_s, run_dir=str(run_dir),
                 config=cfg.sources.get("entry"))
        return self._serve(loop, server)

    def _serve(self, loop: Any, server: OperatorServer) -> int:
        monitor = Monitor(loop, self.notifier, server, summary_interval_s=self.cfg.service.status_summary_interval_s,
                          on_poll=self._announce_stop)
        monitor.start()       # before loop.run() applies the real-time settings: threads inherit them
        code = EXIT_OK
        try:
            loop.run()
            if not self._stop_requested.is_set():
                log.error("loop_ended_unexpectedly", cycle=loop.cycle_count)
                code = EXIT_RUNTIME
        except Exception as exc:  # noqa: BLE001 - the daemon's last line: log it, stop cleanly, exit 1
            log.exception("loop_failed", error=f"{type(exc).__name__}: {exc}")
            code = EXIT_RUNTIME
        finally:
            loop.close()          # outputs off first: closing the server and the monitor takes time
            self._announce_stop()     # if the monitor has not polled since the signal
            server.close()
            monitor.stop()
            self.notifier.close()
            self._release_locks()
        final = loop.status()
        log.info("stopped", exit_code=code, cycles=loop.cycle_count, state=final.state, u=list(final.u))
        return code

    def _install_signals(self, loop: Any) -> None:
        def on_signal(signum: int, _frame: Any) -> None:
            # Runs in the loop thread between two bytecodes: flags only.  No logging or socket
            # I/O here (a log handler's lock may be held by the code it interrupted); the
            # monitor thread announces the stop (:meth:`_announce_stop`).
            self._signals += 1
            if not self._stop_requested.is_set():
                self._stop_signal = signal.Signals(signum).name
                self._stop_requested.set()
                loop.request_shutdown()

        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)

    def _announce_stop(self) -> None:
        """Once a stop signal came: tell systemd STOPPING and log it (once; any thread but the
        signal handler)."""
        if not self._stop_requested.is_set():
            return
        with self._announce_lock:
            if self._stop_announced:
                return
            self._stop_announced = True
        self.notifier.stopping("controlled stop")
        log.info("shutdown_requested", signal=self._stop_signal, signals=self._signals)


class Monitor:
    """A thread that watches the loop from outside: systemd readiness and watchdog, state-change
    and fault log lines, and a periodic loop-statistics summary.  Never a line per cycle."""

    def __init__(self, loop: Any, notifier: Notifier, server: OperatorServer | None = None, *,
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
        self._thread = threading.Thread(target=named(self._run, "systemd-monitor"), name="scorbotd-monitor",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        last_state, seen_faults = None, set()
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
                for warning in getattr(self.loop, "realtime_warnings", []):   # set by run() before cycle 1
                    log.warning("realtime_not_granted", detail=warning)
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


if __name__ == "__main__":
    sys.exit(main())
