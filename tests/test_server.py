"""The socket server against a fake loop: commands, refusals, limits, many clients, fuzzing."""
from __future__ import annotations

import concurrent.futures
import json
import os
import socket
import threading
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.arm import ArmConfig
from daemon import protocol
from daemon.operator import OperatorReply, OperatorRequest
from daemon.server_process.operator_server import CommandHandler, OperatorServer, Peer


@dataclass
class FakeSnapshot:
    cycle: int
    state: str = "ENABLED"            # the state the handler checks a run against first
    faults: tuple = ()
    homed: tuple = (True, True, True)
    unhomed_why: tuple = ()

    def to_dict(self) -> dict:
        return {"state": "DISABLED", "cycle": self.cycle, "q": [0.0, float("nan"), 0.0]}


@dataclass
class FakeLoop:
    """submit() answers at once like a loop that refuses everything but start; status() counts calls."""

    requests: list[OperatorRequest] = field(default_factory=list)
    answer: bool = True
    polls: int = 0
    futures: list[concurrent.futures.Future] = field(default_factory=list)
    late_s: float | None = None        # take the request at once but answer after this long
    state: str = "ENABLED"             # the published state

    def submit(self, request: OperatorRequest) -> concurrent.futures.Future[OperatorReply]:
        self.requests.append(request)
        fut: concurrent.futures.Future[OperatorReply] = concurrent.futures.Future()
        self.futures.append(fut)
        if self.late_s is not None:
            assert fut.set_running_or_notify_cancel()
            threading.Timer(self.late_s, fut.set_result, [OperatorReply.success("late but done")]).start()
        elif self.answer:
            if request.kind == "start":
                fut.set_result(OperatorReply.success("enabled"))
            else:
                fut.set_result(OperatorReply.refused(f"{request.kind} needs ENABLED: run scorbotctl start"))
        return fut

    def status(self) -> FakeSnapshot:
        self.polls += 1
        return FakeSnapshot(self.polls, self.state)


@pytest.fixture
def served(tmp_path: Path):
    loop = FakeLoop()
    handler = CommandHandler(loop, arm=ArmConfig(), run_root=None, reply_timeout_s=0.3)
    server = OperatorServer(tmp_path / "s" / "d.sock", handler, max_clients=4, idle_timeout_s=5.0,
                            max_line_bytes=4096)
    server.start()
    yield server, loop
    server.close()


def connect(server: OperatorServer) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5.0)
    s.connect(str(server.path))
    return s


def ask(sock: socket.socket, line: bytes) -> dict:
    sock.sendall(line)
    buf = b""
    while not buf.endswith(b"\n"):
        chunk = sock.recv(65536)
        if not chunk:
            raise ConnectionError("closed")
        buf += chunk
    return json.loads(buf)


def test_socket_mode_and_status_reply(served) -> None:
    server, _ = served
    assert os.stat(server.path).st_mode & 0o777 == 0o660
    with connect(server) as s:
        reply = ask(s, protocol.encode_request("status", request_id=1))
        assert reply["ok"] and reply["id"] == 1 and reply["data"]["state"] == "DISABLED"
        assert reply["data"]["q"][1] is None
        assert ask(s, protocol.encode_request("ping", request_id=2))["message"] == "pong"


def test_commands_reach_the_loop_with_the_peer_uid(served) -> None:
    server, loop = served
    with connect(server) as s:
        assert ask(s, protocol.encode_request("start"))["ok"]
        refused = ask(s, protocol.encode_request("home", request_id="h"))
    assert refused == {"v": 1, "id": "h", "ok": False, "code": "refused",
                       "message": "home needs ENABLED: run scorbotctl start", "data": {}}
    assert [r.kind for r in loop.requests] == ["start", "home"]
    assert all(r.peer_uid == os.getuid() and r.source == "socket" for r in loop.requests)


def test_run_validates_the_trajectory_before_submitting(served) -> None:
    server, loop = served
    bad_limits = {"name": "far", "points": {"A": [0.0, 0.4, -0.9], "B": [3.0, 0.4, -0.9]},
                  "start": "A", "cycle": [{"move_to": "B", "duration_s": 10.0}]}
    with connect(server) as s:
        r1 = ask(s, protocol.encode_request("run", {"trajectory": bad_limits}))
        r2 = ask(s, protocol.encode_request("run", {"trajectory": {"name": "x", "pionts": {}}}))
        r3 = ask(s, protocol.encode_request("run", {"trajectory": "no-such-trajectory"}))
        r4 = ask(s, protocol.encode_request("run", {"trajectory": "paper", "controller": "pd"}))
    assert r1["code"] == "refused" and "joint 1" in r1["message"]
    assert r2["code"] == "bad_request" and "pionts" in r2["message"]
    assert r3["code"] == "bad_request" and "paper" in r3["message"]
    assert r4["code"] == "refused"                    # the fake loop refuses; but it was submitted
    assert [(r.kind, r.controller, r.trajectory.name) for r in loop.requests] == [("run", "pd", "paper")]


@pytest.mark.parametrize("state, says", [("RUNNING", "busy"), ("DISABLED", "scorbotctl start"),
                                         ("FAULT", "scorbotctl reset")])
def test_a_run_the_state_cannot_take_is_refused_before_the_trajectory_is_read(served, state: str, says: str) -> None:
    server, loop = served
    loop.state = state
    beyond = {"name": "far", "points": {"A": [0.0, 0.4, -0.9], "B": [3.0, 0.4, -0.9]},
              "start": "A", "cycle": [{"move_to": "B", "duration_s": 10.0}]}
    with connect(server) as s:
        reply = ask(s, protocol.encode_request("run", {"trajectory": beyond}))
        misspelt = ask(s, protocol.encode_request("run", {"trajectory": {"name": "x", "pionts": {}}}))
    assert reply["code"] == "refused" and says in reply["message"] and "joint 1" not in reply["message"]
    assert misspelt["code"] == "refused" and "pionts" not in misspelt["message"]    # not even parsed
    assert reply["data"]["state"] == state and loop.requests == []


@pytest.mark.parametrize("kind", ["/dev/zero", "fifo", "file"])
def test_run_never_opens_a_path_a_client_names(served, tmp_path: Path, kind: str) -> None:
    server, loop = served
    target = tmp_path / "t.fifo"
    if kind == "fifo":
        os.mkfifo(target)              # reading it would block the client's thread for ever
    elif kind == "file":
        target = Path(__file__).resolve().parents[1] / "config" / "trajectories" / "paper.yaml"
    path = "/dev/zero" if kind == "/dev/zero" else str(target)
    with connect(server) as s, connect(server) as other:
        reply = ask(s, protocol.encode_request("run", {"trajectory": path}, request_id=3))
        assert reply["code"] == "bad_request" and reply["id"] == 3
        assert path in reply["message"] and "mapping" in reply["message"]
        assert ask(other, protocol.encode_request("status"))["ok"]      # the others are still served
        assert ask(s, protocol.encode_request("ping"))["ok"]
    assert loop.requests == []


def test_a_loop_that_never_answers_gives_internal(served) -> None:
    server, loop = served
    loop.answer = False
    with connect(server) as s:
        reply = ask(s, protocol.encode_request("start"))
        assert reply["code"] == "internal" and "cancelled and will not run" in reply["message"]
        assert ask(s, protocol.encode_request("ping"))["ok"]
    # The request is cancelled, so a loop that resumes skips it (set_running_or_notify_cancel).
    [fut] = loop.futures
    assert fut.cancelled() and not fut.set_running_or_notify_cancel()


def test_a_request_the_loop_took_late_gets_the_loops_answer(served) -> None:
    server, loop = served
    loop.late_s = 0.4                   # past the 0.3 s reply timeout; whichever wins, not cancelled
    with connect(server) as s:
        reply = ask(s, protocol.encode_request("start"))
    assert reply["ok"] and reply["message"] == "late but done"
    assert not loop.futures[0].cancelled()


def test_errors_keep_the_connection_and_oversize_closes_it(served) -> None:
    server, _ = served
    with connect(server) as s:
        assert ask(s, b"{nope\n")["code"] == "bad_json"
        assert ask(s, b'{"v": 9, "id": 5, "cmd": "status"}\n')["code"] == "unsupported_version"
        assert ask(s, b"\n" + protocol.encode_request("ping"))["ok"]        # blank lines are skipped
        assert ask(s, b"x" * 5000)["code"] == "too_large"
        assert s.recv(10) == b""                                            # then closed
    with connect(server) as s:                                              # the server lives on
        assert ask(s, protocol.encode_request("ping"))["ok"]


def test_pipelined_requests_are_answered_in_order(served) -> None:
    server, _ = served
    with connect(server) as s:
        s.sendall(b"".join(protocol.encode_request("ping", request_id=i) for i in range(20)))
        buf = b""
        while buf.count(b"\n") < 20:
            buf += s.recv(65536)
    assert [json.loads(x)["id"] for x in buf.splitlines()] == list(range(20))


def test_a_full_server_still_serves_stop_estop_status_on_its_reserved_slot(served, monkeypatch) -> None:
    server, loop = served
    monkeypatch.setattr("daemon.server_process.operator_server.RESERVED_WAIT_S", 0.3)      # a silent client is not waited for long
    held = [connect(server) for _ in range(4)]                       # every ordinary slot, idle
    try:
        for s in held:
            assert ask(s, protocol.encode_request("ping"))["ok"]
        code, out, err = _ctl("stop", server.path)                   # scorbotctl gets through
        assert code == 1 and "needs ENABLED" in err and "too many" not in err
        assert [r.kind for r in loop.requests] == ["stop"]
        assert _ctl("status", server.path)[0] == 0
        with connect(server) as extra:                               # anything else: refused, closed
            reply = ask(extra, protocol.encode_request("start", request_id=9))
            assert reply["code"] == "refused" and reply["id"] == 9 and "too many clients" in reply["message"]
            assert "estop" in reply["message"] and extra.recv(10) == b""
        assert [r.kind for r in loop.requests] == ["stop"]
        with connect(server) as camper:                              # the reserved slot taken...
            with connect(server) as third:                           # ...a further client: refused at once
                reply = json.loads(third.makefile("rb").readline())
                assert reply["code"] == "refused" and "too many clients" in reply["message"]
            reply = json.loads(camper.makefile("rb").readline())     # the silent one: refused after the wait
            assert reply["code"] == "refused"
        assert _ctl("estop", server.path)[0] == 1                    # and the slot is free again
        assert [r.kind for r in loop.requests] == ["stop", "estop"]
    finally:
        for s in held:
            s.close()


def _ctl(command: str, path: Path) -> tuple[int, str, str]:
    import io

    from daemon import cli

    out, err = io.StringIO(), io.StringIO()
    return cli.main([command, "--socket", str(path)], out, err), out.getvalue(), err.getvalue()


def test_many_clients_at_once(served) -> None:
    server, _ = served
    errors: list[BaseException] = []

    def client() -> None:
        try:
            with connect(server) as s:
                for _ in range(25):
                    assert ask(s, protocol.encode_request("status"))["ok"]
        except BaseException as exc:  # noqa: BLE001 - collected and asserted below
            errors.append(exc)

    threads = [threading.Thread(target=client) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []


def test_stale_socket_is_replaced_and_a_live_one_is_not(tmp_path: Path) -> None:
    path = tmp_path / "d.sock"
    dead = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    dead.bind(str(path))
    dead.close()                                   # the file stays, nobody listens
    handler = CommandHandler(FakeLoop(), arm=ArmConfig(), run_root=None)
    with OperatorServer(path, handler) as first:
        with pytest.raises(OSError, match="another daemon"):
            OperatorServer(path, handler).start()
        assert first.path.exists()
    assert not path.exists()
    path.write_text("not a socket")
    with pytest.raises(OSError, match="not a socket"):
        OperatorServer(path, handler).start()


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.binary(max_size=200), min_size=1, max_size=5))
def test_fuzzed_input_never_kills_the_server(served, chunks: list[bytes]) -> None:
    server, _ = served
    with connect(server) as s:
        for c in chunks:
            s.sendall(c)
        s.sendall(b"\n")
    with connect(server) as s:
        assert ask(s, protocol.encode_request("ping"))["ok"]


def test_status_says_which_real_time_settings_the_system_refused() -> None:
    """A real-arm deployment relies on SCHED_FIFO: when it was not granted, status says so (the
    log says it once at start; the status says it every time an operator looks)."""
    from daemon.cli_format import format_realtime
    from daemon.loop import LoopConfig

    loop = FakeLoop()
    loop.realtime_warnings = ["SCHED_FIFO priority 70 not granted (Operation not permitted); give the service "
                              "CAP_SYS_NICE or LimitRTPRIO in its unit"]
    handler = CommandHandler(loop, arm=ArmConfig(), run_root=None,
                             loop_config=LoopConfig(realtime_priority=70, lock_memory=True, cpu_affinity=(1,)))
    rt = handler(protocol.Request("status", {}, 1), Peer(1, 0, 0)).data["realtime"]
    assert rt == {"priority": 70, "lock_memory": True, "cpu_affinity": [1], "timer_slack_ns": 1000,
                  "spin_wait_s": 0.0, "not_granted": loop.realtime_warnings}
    line = format_realtime(rt)
    assert line.startswith("SCHED_FIFO 70, memory locked, CPUs 1, timer slack 1000 ns; NOT GRANTED: SCHED_FIFO")
    assert "LimitRTPRIO" in line
    assert CommandHandler(FakeLoop(), arm=ArmConfig(), run_root=None)(
        protocol.Request("status", {}, 2), Peer(1, 0, 0)).data.get("realtime") is None   # no config: no claim
