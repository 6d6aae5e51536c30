"""scorbotd: the service entry point.

Loads the configuration (config/loader.py), takes the single-instance locks (daemon/locks.py:
one daemon per socket and per device), closes the runs a dead daemon left without a result
(daemon/interrupted_runs.py), builds the control loop, binds the operator socket and the stop
socket, and forks: the child is the loop process (driver, controllers, safety
machine, limit chain, telemetry ring: daemon/loop_process/), the parent the server process
(operator socket, request parsing and trajectory validation, telemetry writer, log, systemd:
daemon/server_process/).  Between them only bounded channels (docs/architecture.md, "Two
processes").  SIGTERM or SIGINT ask the loop for a controlled stop; the service exits when the
loop process has zeroed the outputs and ended and the telemetry is written.  The loop process
ending unasked is a FAULT: logged, and the service exits 1 (systemd restarts it); the server
process ending makes the loop process stop (category 1), power off and exit.

Exit codes: 0 clean stop, 1 fatal runtime error (driver, socket, loop process), 2 bad
configuration or usage (a one-line message naming what is wrong, no traceback).
"""
from __future__ import annotations

import argparse
import faulthandler
import json
import os
import signal
import socket
import sys
import threading
from collections.abc import Sequence
from typing import Any

import structlog

from config.loader import ENV_CONFIG, Override, ServiceConfig, load_service_config, parse_set_option
from config.schema import ConfigError
from daemon.locks import AlreadyRunning, InstanceLock, service_locks
from daemon.sdnotify import Notifier
from daemon.server_process.monitor import Monitor
from daemon.server_process.operator_server import CommandHandler, OperatorServer

EXIT_OK, EXIT_RUNTIME, EXIT_CONFIG = 0, 1, 2
#: Niceness the server process adds to itself after the fork (the loop process keeps its own):
#: on a machine without SCHED_FIFO for the loop, the operator side's work (JSON of a 380 kB
#: request, telemetry files, floods of clients) then takes CPU from the loop only when the loop
#: does not want it (CFS weights: nice 10 is a tenth of nice 0).
SERVER_NICE = 10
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
        for text in [*problems, *([rd.warning] if rd.warning else []), *setup_warnings(cfg)]:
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


def setup_warnings(cfg: ServiceConfig) -> list[str]:
    """``--check``'s warnings about settings that start but will not work well (the loop logs the
    same ones at start: ``ControlLoop.setup_warnings``)."""
    from daemon.velocity import velocity_setup_warnings
    from drivers.registry import create_driver

    driver = create_driver(cfg.driver, cfg.arm, cfg.driver_options)     # built, not opened
    return [f"warning: {text}" for _, text in velocity_setup_warnings(
        cfg.arm.encoders.counts_per_rad, cfg.loop.period_s, cfg.loop.velocity_filter_hz,
        cfg.safety.start_velocity_tolerance_rad_s, driver.measures_velocity)]


class Service:
    """One daemon: build everything from ``cfg``, fork the loop process, serve until a signal.

    The parent process is the server process (the unit's main pid: sd_notify, the operator
    socket, the telemetry writer, the log); the child is the loop process
    (:mod:`daemon.loop_process`).  The loop object is built here, before the fork, so a bad
    configuration is reported (exit 2) before anything starts, and the child inherits it
    built; the parent keeps its copy only to build trackers the same way (never cycles it).
    """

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
        from daemon.ipc import status_shm, stop_datagram
        from daemon.loop import ControlLoop
        from daemon.loop_process.endpoint import LoopEndpoint
        from drivers.registry import create_driver

        cfg = self.cfg
        run_dir = cfg.run_dir()
        svc = cfg.service
        status_map = status_shm.new_mapping()
        server_end, loop_end = socket.socketpair()
        try:
            clock = RealClock(cfg.loop.period_s, spin_s=cfg.loop.spin_wait_s)
            driver = create_driver(cfg.driver, cfg.arm, cfg.driver_options, clock=clock.now)
            endpoint = LoopEndpoint(loop_end, None, status_shm.StatusWriter(status_map, driver.name))
            loop = ControlLoop(arm=cfg.arm, driver=driver, controllers=cfg.controllers, loop=cfg.loop,
                               safety=cfg.safety, clock=clock, run_root=run_dir, config_snapshot=cfg.snapshot(),
                               telemetry=endpoint.telemetry, status_sink=endpoint.status.write,
                               cycle_inputs=endpoint.cycle_inputs)
            endpoint.loop = loop
            endpoint.telemetry.ring = ring_for(loop)
        except (ConfigError, ValueError) as exc:
            print(f"scorbotd: bad configuration: {exc}", file=sys.stderr)
            return EXIT_CONFIG
        server = OperatorServer(cfg.socket_path(), lambda request, peer: handler(request, peer),
                                mode=svc.socket_mode_bits, group=svc.socket_group,
                                max_clients=svc.max_clients, idle_timeout_s=svc.client_idle_timeout_s)
        stop_path = stop_datagram.stop_socket_path(server.path)
        # One daemon per socket and per device: the locks before the socket, the driver or the
        # runs are touched (a second daemon must not close the first one's run as cut short).
        # The forked loop process inherits them: the device stays locked while it runs.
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
            server.bind()
            endpoint.stop_socket = stop_datagram.bind(stop_path, svc.socket_mode_bits, svc.socket_group)
        except OSError as exc:
            log.error("socket_failed", path=str(server.path), error=str(exc))
            print(f"scorbotd: cannot listen on {server.path}: {exc}", file=sys.stderr)
            server.close()
            self._release_locks()
            return EXIT_RUNTIME
        # The server's reader takes the loop's first status (published when the loop was built)
        # before the fork: a loop process killed in the middle of a later write then leaves it
        # that snapshot to fall back on, never a reader with none.
        status_reader = status_shm.StatusReader(status_map)
        if status_reader.read() is None:
            raise RuntimeError("internal: the control loop published no status before the fork")
        pid = os.fork()
        if pid == 0:                          # the loop process: nothing of the server side runs here
            server.forget_listener()
            server_end.close()
            code = EXIT_RUNTIME
            try:
                from daemon.loop_process import main as loop_main

                code = loop_main.run(loop, endpoint)
            finally:                          # never back into the server's code below
                os._exit(code)
        loop_end.close()
        endpoint.stop_socket.close()
        # The server process yields the CPU to the loop process: its threads (parsing large
        # requests, writing telemetry, serving floods) inherit this niceness, the loop keeps 0.
        try:
            os.nice(SERVER_NICE)
        except OSError as exc:
            log.warning("server_nice_not_set", nice=SERVER_NICE, error=str(exc))
        from daemon.server_process.loop_proxy import LoopProxy
        from daemon.server_process.telemetry_drain import TelemetryDrain
        from daemon.telemetry import TelemetryWriter

        writer = TelemetryWriter(run_dir, cfg.loop.telemetry_chunk_cycles, cfg.loop.telemetry_buffer_cycles)
        drain = TelemetryDrain(endpoint.telemetry.ring, writer, loop.sessions.header)
        proxy = LoopProxy(server_end, status_reader, drain, loop, pid, svc.reply_timeout_s)
        handler = CommandHandler(proxy, arm=cfg.arm, run_root=run_dir, reply_timeout_s=svc.reply_timeout_s,
                                 status_period_s=cfg.loop.period_s * cfg.loop.status_every_cycles,
                                 telemetry=writer, loop_config=cfg.loop)
        self._install_signals(proxy)
        why = proxy.wait_hello()
        if why is not None:
            log.error("driver_open_failed", driver=cfg.driver, error=why)
            print(f"scorbotd: cannot open the {cfg.driver} driver: {why}", file=sys.stderr)
            server.close()
            stop_path.unlink(missing_ok=True)
            os.waitpid(pid, 0)
            self._release_locks()
            return EXIT_RUNTIME
        log.info("driver_open", driver=cfg.driver, period_s=cfg.loop.period_s, run_dir=str(run_dir),
                 config=cfg.sources.get("entry"), loop_pid=pid)
        for event, detail in loop.setup_warnings:
            log.warning(event, detail=detail)
        try:
            return self._serve(proxy, server, drain)
        finally:
            stop_path.unlink(missing_ok=True)
            self._release_locks()

    def _serve(self, proxy: Any, server: OperatorServer, drain: Any) -> int:
        monitor = Monitor(proxy, self.notifier, server, summary_interval_s=self.cfg.service.status_summary_interval_s,
                          on_poll=self._announce_stop)
        drain.start()
        proxy.start()
        server.serve()
        monitor.start()
        while not proxy.ended.wait(0.2):
            pass                              # signals are handled in this thread between the waits
        _pid, status = os.waitpid(proxy.pid, 0)
        code = EXIT_OK
        exit_code = os.waitstatus_to_exitcode(status)
        if not (self._stop_requested.is_set() and exit_code == 0):
            why = (f"killed by signal {signal.Signals(-exit_code).name}" if exit_code < 0
                   else f"exit code {exit_code}")
            proxy.mark_died(f"the loop process ended unexpectedly ({why})")
            log.error("loop_process_died", pid=proxy.pid, why=why, state="FAULT",
                      detail="the device's own watchdog zeroes the outputs; systemd restarts the service")
            self.notifier.status(f"FAULT: the loop process ended ({why})")
            code = EXIT_RUNTIME
        self._announce_stop()
        server.close()
        drain.stop()
        monitor.stop()
        self.notifier.close()
        final = proxy.status()
        log.info("stopped", exit_code=code, cycles=final.cycle, state=final.state, u=list(final.u))
        return code

    def _install_signals(self, loop: Any) -> None:
        def on_signal(signum: int, _frame: Any) -> None:
            # Runs in the main thread between two bytecodes: flags and a signal to the loop
            # process only.  No logging or socket I/O here (a log handler's lock may be held by
            # the code it interrupted); the monitor thread announces the stop (:meth:`_announce_stop`).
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


def ring_for(loop: Any) -> Any:
    """The telemetry ring for ``loop``: as many chunk slots as its telemetry buffer holds (plus
    one being filled), each wide enough for the widest controller it may run."""
    from daemon.ipc.telemetry_ring import TelemetryRing
    from daemon.protocol import CONTROLLERS

    laws = [loop.new_tracker(name) for name in CONTROLLERS] + [loop.activity.holder]
    k_max = max(c.n_networks for c in laws)
    m_max = max(len(c.weight_trace()) for c in laws)
    cfg = loop.config
    slots = max(2, -(-cfg.telemetry_buffer_cycles // cfg.telemetry_chunk_cycles)) + 1
    return TelemetryRing(slots, cfg.telemetry_chunk_cycles, k_max, m_max)


if __name__ == "__main__":
    sys.exit(main())
