"""scorbotd as a process: sd_notify (READY, WATCHDOG, STATUS, STOPPING), SIGTERM while RUNNING
(controlled stop, zero output, complete telemetry), bad configuration -> exit 2; and the
sd_notify client and the monitor on their own."""
from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from daemon.sdnotify import Notifier
from daemon.service import Monitor
from test_cli import ROOT, SHORT, Daemon

# --------------------------------------------------------------------------- sd_notify client


def notify_socket(path: Path | str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(path) if isinstance(path, Path) else path)
    s.settimeout(0.05)
    return s


def received(sock: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.extend(sock.recv(4096).decode().splitlines())
        except (TimeoutError, BlockingIOError):
            return out


def test_notifier_is_a_no_op_without_systemd() -> None:
    n = Notifier(env={})
    assert not n.enabled and n.ready() is False and n.watchdog_s is None


def test_notifier_sends_datagrams_to_a_path_and_an_abstract_name(tmp_path: Path) -> None:
    with notify_socket(tmp_path / "notify") as s:
        n = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "3000000"})
        assert n.ready("state DISABLED") and n.watchdog() and n.stopping("controlled\nstop")
        assert received(s) == ["READY=1", "STATUS=state DISABLED", "WATCHDOG=1", "STOPPING=1",
                               "STATUS=controlled stop"]
        assert n.watchdog_s == pytest.approx(1.5)
        n.close()
    name = f"scorbot-test-{time.monotonic_ns()}"
    with notify_socket("\0" + name) as s:
        n = Notifier(env={"NOTIFY_SOCKET": "@" + name})
        assert n.status("hello")
        assert received(s) == ["STATUS=hello"]
        n.close()


def test_watchdog_for_another_pid_is_off() -> None:
    assert Notifier(env={"WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"}).watchdog_s is None


def test_a_vanished_manager_is_counted_not_raised(tmp_path: Path) -> None:
    n = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "gone")})
    assert n.ready() is False and n.errors == 1


# --------------------------------------------------------------------------- the monitor


@dataclass
class Snap:
    state: str = "DISABLED"
    cycle: int = 0
    faults: tuple = ()
    run: object = None
    q: tuple = (0.0, 0.0, 0.0)
    u: tuple = (0.0, 0.0, 0.0)
    loop: object = field(default_factory=lambda: type("L", (), {"to_dict": lambda self: {"missed_deadlines": 0}})())


class StuckableLoop:
    """cycle_count advances while ``turning``; status() reflects it."""

    def __init__(self) -> None:
        self.turning = True
        self._cycle = 0
        self.realtime_warnings = ["SCHED_FIFO priority 50 not granted"]

    @property
    def cycle_count(self) -> int:
        if self.turning:
            self._cycle += 1
        return self._cycle

    def status(self) -> Snap:
        return Snap(cycle=self._cycle)


def test_monitor_pings_the_watchdog_only_while_the_loop_turns(tmp_path: Path) -> None:
    with notify_socket(tmp_path / "n") as s:
        loop = StuckableLoop()
        mon = Monitor(loop, Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "n"), "WATCHDOG_USEC": "20000"}),
                      summary_interval_s=3600.0, poll_s=0.005)
        mon.start()
        deadline = time.monotonic() + 30.0
        while mon.watchdog_pings < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert mon.ready_sent and mon.watchdog_pings >= 3
        loop.turning = False
        time.sleep(0.1)                       # let an in-flight poll finish
        stuck_at = mon.watchdog_pings
        time.sleep(0.2)                       # ten watchdog intervals with a frozen cycle counter
        mon.stop()
        assert mon.watchdog_pings == stuck_at
        lines = received(s)
        assert lines[0] == "READY=1" and "WATCHDOG=1" in lines


# --------------------------------------------------------------------------- the process


def test_bad_config_exits_2_with_a_message_and_no_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text((ROOT / "config/service/loopback.yaml").read_text().replace("period_s: 0.01", "period_s: 5"))
    proc = subprocess.run([sys.executable, "-m", "daemon.service", "--config", str(bad)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "loop.period_s" in proc.stderr and str(bad) in proc.stderr and "Traceback" not in proc.stderr
    proc = subprocess.run([sys.executable, "-m", "daemon.service", "--bogus"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr


def test_sigterm_while_running_stops_under_control_with_complete_telemetry(tmp_path: Path) -> None:
    from daemon.cli import Client
    from daemon.telemetry import load_run

    with notify_socket(tmp_path / "notify") as ns:
        d = Daemon(tmp_path, env={"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "400000"})
        with Client(d.socket) as c:
            assert c.request("start").ok
            traj = __import__("yaml").safe_load(SHORT.replace("duration_s: 1.0", "duration_s: 4.0"))
            assert c.request("run", {"trajectory": traj, "controller": "pd"}).ok
        lines: list[str] = []

        def under_way() -> bool:
            lines.extend(received(ns))          # keep the datagram queue drained, as systemd does
            status = d.status()
            return status["state"] == "RUNNING" and status["run"]["progress"] > 0.1

        d.wait_until(under_way, "the run to be under way")
        assert d.stop(signal.SIGTERM) == 0, d.log()
        lines.extend(received(ns))
    assert lines[0] == "READY=1" and "WATCHDOG=1" in lines and "STOPPING=1" in lines
    assert not d.socket.exists()                                   # the socket is removed on exit
    [run_dir] = [p for p in d.run_dir.iterdir() if p.name.endswith("-short-pd")]
    run = load_run(run_dir)
    assert run.result is not None and run.result["end_reason"] == "shutdown"
    n = len(run.data["cycle"])
    assert n == run.result["samples"] and np.array_equal(run.data["cycle"], np.arange(run.data["cycle"][0],
                                                                                      run.data["cycle"][0] + n))
    states = list(run.data["state"])
    assert 3 in states and 4 in states[states.index(3):]            # RUNNING, then the controlled STOPPING
    assert (run.data["phase"] == 2).any()
    events = d.log_events()
    names = [e["event"] for e in events]
    assert names.index("shutdown_requested") < names.index("stopped")
    [cache] = [e for e in events if e["event"] == "kernel_cache"]     # where the compiled kernels live
    assert "scorbot-kernels-" in cache["path"]
    [stopped] = [e for e in events if e["event"] == "stopped"]
    assert stopped["state"] == "DISABLED" and stopped["u"] == [0.0, 0.0, 0.0]   # powered off, zero output


def test_a_manager_that_does_not_read_never_blocks_the_sender(tmp_path: Path) -> None:
    with notify_socket(tmp_path / "n"):
        n = Notifier(env={"NOTIFY_SOCKET": str(tmp_path / "n")})
        results = [n.watchdog() for _ in range(2000)]     # far more than a datagram queue holds
        assert results[0] is True and results[-1] is False and n.errors > 0
        n.close()
