"""The two processes of scorbotd, as an operator sees them (real daemon processes on the
loopback plant): estop is taken during every flood of the operator socket, a request the state
cannot take is refused before its trajectory is looked at, and killing either process gives the
documented outcome (docs/safety.md, "The two processes").  No wall-clock thresholds: outcomes,
exit codes, status fields and log lines."""
from __future__ import annotations

import json
import os
import signal
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from daemon import protocol
from daemon.cli import Client, DaemonUnreachable
from daemon.ipc import stop_datagram
from support.processes import loop_process_pid
from test_cli import ROOT, SHORT, Daemon, ctl

sys.path.insert(0, str(ROOT / "bench"))
from operator_load import big_trajectory, start_load  # noqa: E402  (the bench's floods and its 380 kB request)

pytestmark = pytest.mark.slow

#: A long, slow trajectory (about 60 s) so the floods happen while it runs.
LONG = {"format": 1, "name": "long", "points": {"S": [0.0, 0.4, -0.9], "G": [0.15, 0.45, -0.95]}, "start": "S",
        "cycle": [{"hold_s": 1.0}, {"move_to": "G", "duration_s": 14.0}, {"hold_s": 1.0},
                  {"move_to": "S", "duration_s": 14.0}], "repeat": 2}


def loop_pid(d: Daemon) -> int:
    return loop_process_pid(d.proc.pid)


def request(d: Daemon, cmd: str, args: dict | None = None) -> protocol.Reply:
    with Client(d.socket, timeout_s=30.0) as c:
        return c.request(cmd, args)


def running(d: Daemon) -> None:
    """Power on and start the long run (waits until the loop says RUNNING).  Setup only: on a
    loaded host the daemon can fault (overruns) between ``start`` and ``run``; such a fault is
    not what these tests are about, so setup waits for the stop to end and tries again (3 times)."""
    for _ in range(3):
        d.wait_until(lambda: d.status()["state"] != "STOPPING", "a stop in progress to end")
        if d.status()["state"] in ("FAULT", "ESTOP"):
            assert ctl(d, "reset")[0] == 0
        if d.status()["state"] == "DISABLED":
            assert ctl(d, "start")[0] == 0
        reply = request(d, "run", {"trajectory": LONG, "controller": "pd"})
        if reply.ok:
            break
    assert reply.ok, reply.message
    d.wait_until(lambda: d.status()["state"] == "RUNNING", "RUNNING")


def estop_is_taken(d: Daemon) -> None:
    code, out, err = ctl(d, "estop", "--json")
    assert code == 0, err
    answer = json.loads(out)
    assert answer["ok"] and answer["data"]["state"] == "ESTOP" and answer["data"]["via"] == "stop socket"
    assert d_status_state(d) == "ESTOP"


def reset_when_a_slot_is_free(d: Daemon) -> None:
    """``reset`` during a flood of 15 clients: the daemon promises only stop, estop and status a
    way in while its 16 slots are full, and the slot of the status just asked for may not be
    free yet when reset connects (seen once: exit 1).  Retried while that is the refusal."""
    def accepted() -> bool:
        code, out, err = ctl(d, "reset")
        if code == 0:
            return True
        assert "too many clients" in out + err, (code, out, err)    # no other refusal is acceptable
        return False
    d.wait_until(accepted, "a reset to find a free slot")


def d_status_state(d: Daemon) -> str:
    """The state, asking again while a flood holds every slot (the reserved one serves status)."""
    got: list[str] = []

    def served() -> bool:
        try:
            with Client(d.socket, timeout_s=30.0) as c:
                reply = c.request("status")
        except DaemonUnreachable:
            return False
        if reply.ok:
            got.append(reply.data["state"])
        return reply.ok

    d.wait_until(served, "a status reply")
    return got[0]


@pytest.fixture
def daemon(tmp_path: Path) -> Iterator[Daemon]:
    """A daemon per test, its arm at the park pose.  One shared by the module once failed CI: each
    test ends in ESTOP, the unpowered simulated arm sags meanwhile, and after the hogs' test (3 s in
    ESTOP on a slow day) joint 2 had fallen past its soft limit, so every start of the next test
    faulted (soft_limit, still moving outward) and its setup gave up."""
    d = Daemon(tmp_path)
    yield d
    d.stop()


def test_the_loop_runs_in_a_process_of_its_own(daemon: Daemon) -> None:
    child = loop_pid(daemon)
    assert child != daemon.proc.pid
    comm = Path(f"/proc/{child}/status").read_text()
    threads = int(next(ln.split()[1] for ln in comm.splitlines() if ln.startswith("Threads:")))
    assert threads == 1, "nothing but the loop runs Python code in the loop process"
    stop_sock = stop_datagram.stop_socket_path(daemon.socket)
    assert stop_sock.exists() and oct(stop_sock.stat().st_mode & 0o777) == oct(daemon.socket.stat().st_mode & 0o777)


def test_a_run_the_state_cannot_take_is_refused_before_its_trajectory_is_read(daemon: Daemon) -> None:
    running(daemon)
    illegal = dict(LONG, points={"S": [0.0, 0.4, -0.9], "G": [9.0, 0.4, -0.9]})   # far beyond joint 1's limits
    reply = request(daemon, "run", {"trajectory": illegal, "controller": "pd"})
    assert not reply.ok and reply.code == protocol.REFUSED and "busy" in reply.message
    assert "limit" not in reply.message                    # its limits were never checked
    estop_is_taken(daemon)


def test_estop_is_taken_during_a_flood_of_large_run_requests(daemon: Daemon) -> None:
    running(daemon)
    big = big_trajectory()
    assert len(protocol.encode_request("run", {"trajectory": big})) > 350_000     # bytes on the wire
    flood = start_load("large_runs", daemon.socket, big)          # 5 clients, over and over
    try:
        daemon.wait_until(lambda: len(flood.replies) >= 5, "five large run requests answered")
        estop_is_taken(daemon)
    finally:
        flood.stop()
    assert all(not r.ok and r.code == protocol.REFUSED for r in flood.replies)


def test_estop_is_taken_during_a_flood_of_status_pollers_and_clients_that_never_read(daemon: Daemon) -> None:
    running(daemon)
    flood = start_load("status_pollers", daemon.socket, {})      # 12 pollers, 3 that never read
    try:
        daemon.wait_until(lambda: flood.done >= 50, "the pollers to be served")
        for _ in range(3):
            estop_is_taken(daemon)
            reset_when_a_slot_is_free(daemon)
    finally:
        flood.stop()


def test_estop_is_taken_with_every_slot_held_and_hogs_reconnecting(daemon: Daemon) -> None:
    running(daemon)
    flood = start_load("idle_hogs", daemon.socket, {})           # 200 idle connections, 4 hogs
    try:
        assert len(flood.held) > 16
        daemon.wait_until(lambda: flood.done >= 20, "the hogs to reconnect")
        for _ in range(3):
            estop_is_taken(daemon)
            code, out, _err = ctl(daemon, "stop", "--json")     # a stop in ESTOP: outputs are off already
            reply = json.loads(out)
            assert code == 0 and reply["data"]["state"] == "ESTOP" and "already stopped" in reply["message"]
    finally:
        flood.stop()
    assert ctl(daemon, "reset")[0] == 0


def test_a_flood_of_stop_datagrams_costs_the_loop_a_bounded_time_and_estop_still_gets_through(daemon: Daemon) -> None:
    running(daemon)
    path = str(stop_datagram.stop_socket_path(daemon.socket))
    sent = 0
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.setblocking(False)
        for _ in range(5000):
            try:
                s.sendto(b"noise that is not a request", path)
                sent += 1
            except BlockingIOError:
                break
    before = daemon.status()["cycle"]
    estop_is_taken(daemon)
    assert sent > 0 and daemon.status()["cycle"] > before


def _started(tmp: Path) -> Daemon:
    d = Daemon(tmp)
    short = tmp / "short.yaml"
    short.write_text(SHORT)
    assert ctl(d, "start")[0] == 0
    return d


def test_killing_the_loop_process_makes_the_service_report_fault_and_exit_1(tmp_path: Path) -> None:
    d = _started(tmp_path)
    os.kill(loop_pid(d), signal.SIGKILL)
    code = d.stop(signal.SIGCONT)          # no stop asked for: it must end by itself
    assert code == 1
    died = [e for e in d.log_events() if e["event"] == "loop_process_died"]
    assert died and died[0]["why"] == "killed by signal SIGKILL" and died[0]["state"] == "FAULT"
    assert not Path(d.socket).exists() and not stop_datagram.stop_socket_path(d.socket).exists()


def test_killing_the_server_process_makes_the_loop_stop_power_off_and_exit(tmp_path: Path) -> None:
    d = _started(tmp_path)
    assert request(d, "run", {"trajectory": LONG, "controller": "pd"}).ok
    d.wait_until(lambda: d.status()["state"] == "RUNNING", "RUNNING")
    child = loop_pid(d)
    d.proc.kill()
    d.proc.wait(timeout=60)
    d.wait_until(lambda: any(e["event"] == "server_process_lost" for e in d.log_events()),
                 "the loop process to stop and say so")
    lost = next(e for e in d.log_events() if e["event"] == "server_process_lost")
    assert lost["state"] == "FAULT" and lost["u"] == [0.0, 0.0, 0.0]
    assert lost["applied"] == [0.0, 0.0, 0.0]          # what the (loopback) plant last got: zero
    assert "server process" in lost["cause"]
    d.wait_until(lambda: _gone(child), "the loop process to exit")
    d.stop()


def _gone(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"
