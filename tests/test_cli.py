"""scorbotctl against a real scorbotd process on the loopback driver over a temporary socket:
every command, refusals in the wrong state, exit codes, and a daemon that is gone."""
from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from daemon import cli, cli_format
from daemon.cli import Client, DaemonUnreachable
from support.processes import wait_until

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]
#: A 2.3 s trajectory near the ready pose: short enough for tests, long enough to interrupt.
SHORT = """\
format: 1
name: short
points: {S: [0.0, 0.4, -0.9], G: [0.3, 0.5, -1.0]}
start: S
cycle:
  - {hold_s: 0.3}
  - {move_to: G, duration_s: 1.0}
  - {move_to: S, duration_s: 1.0}
"""


class Daemon:
    """A scorbotd subprocess on the shipped loopback deployment with absolute encoders (no homing)."""

    def __init__(self, tmp: Path, *extra: str, env: dict[str, str] | None = None,
                 launcher: tuple[str, ...] = ("-m", "daemon.service"), log_name: str = "scorbotd.log") -> None:
        self.socket = tmp / "run" / "scorbotd.sock"
        self.run_dir = tmp / "runs"
        self.stderr_path = tmp / log_name
        args = [sys.executable, *launcher, "--socket", str(self.socket), "--run-dir", str(self.run_dir),
                "--set", "driver.override.sim.absolute_encoders=true", *extra]
        full_env = {k: v for k, v in os.environ.items() if not k.startswith(("SCORBOT_", "NOTIFY_", "WATCHDOG_"))}
        full_env.update(env or {})
        self._err = open(self.stderr_path, "wb")
        self.proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=self._err, env=full_env)
        self.wait_until(lambda: self._ping(), "the daemon to answer ping")

    def _ping(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"scorbotd exited with {self.proc.returncode}: {self.log()}")
        try:
            with Client(self.socket, timeout_s=5.0) as c:
                return c.request("ping").ok
        except DaemonUnreachable:
            return False

    def status(self) -> dict:
        with Client(self.socket, timeout_s=5.0) as c:
            return c.request("status").data

    def wait_until(self, cond, what: str, limit_s: float = 60.0) -> None:
        wait_until(cond, what, limit_s, self.log)

    def log(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def log_events(self) -> list[dict]:
        return [json.loads(ln) for ln in self.log().splitlines() if ln.startswith("{")]

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout=60)
        finally:
            self._err.close()


def ctl(daemon: Daemon | None, *argv: str, socket: Path | None = None) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    path = socket or (daemon.socket if daemon else Path("/nonexistent.sock"))
    code = cli.main([*argv, "--socket", str(path)] if argv and argv[0] != "simulate" else list(argv), out, err)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory):
    d = Daemon(tmp_path_factory.mktemp("scorbotd"))
    yield d
    assert d.stop() == 0, d.log()


@pytest.fixture(scope="module")
def short_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("traj") / "short.yaml"
    path.write_text(SHORT)
    return path


def test_status_and_watch(daemon: Daemon) -> None:
    code, out, _ = ctl(daemon, "status")
    assert code == 0 and "state      DISABLED" in out
    # The loopback deployment asks for no priority: what the loop process runs with, said.
    assert "realtime   default scheduler, timer slack 1000 ns" in out and "NOT GRANTED" not in out
    code, out, _ = ctl(daemon, "status", "--json")
    assert code == 0 and json.loads(out)["data"]["state"] == "DISABLED"
    assert json.loads(out)["data"]["realtime"] == {"priority": None, "lock_memory": False, "cpu_affinity": None,
                                                   "timer_slack_ns": 1000, "spin_wait_s": 0.0, "not_granted": []}
    code, out, _ = ctl(daemon, "watch", "--count", "3", "--interval", "0.05")
    lines = out.splitlines()
    assert code == 0 and len(lines) == 3 and all(ln.startswith("DISABLED") for ln in lines)


def test_refusals_in_the_wrong_state_say_what_to_do(daemon: Daemon, short_file: Path) -> None:
    code, _, err = ctl(daemon, "run", str(short_file), "--controller", "pd")
    assert code == 1 and "refused" in err and "scorbotctl start" in err
    code, _, err = ctl(daemon, "home")
    assert code == 1 and "scorbotctl start" in err
    code, out, _ = ctl(daemon, "reset")          # nothing latched: the wanted state holds
    assert code == 0 and "nothing to reset" in out


def test_bad_usage_exits_2(daemon: Daemon, tmp_path: Path) -> None:
    assert ctl(daemon, "fly")[0] == 2
    assert ctl(daemon, "run")[0] == 2
    code, _, err = ctl(daemon, "run", str(tmp_path / "missing.yaml"))
    assert code == 2 and "missing.yaml" in err
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: b\npoints: {A: [0, 0.4, -0.9]}\nstart: A\ncycle: [{hold_s: -1}]\n")
    code, _, err = ctl(daemon, "run", str(broken))        # refused for the state before it is read
    assert code == 1 and "state DISABLED" in err and "hold_s" not in err
    assert ctl(daemon, "start")[0] == 0
    try:
        code, _, err = ctl(daemon, "run", str(broken))    # a state that takes a run: now it is checked
        assert code == 2 and "hold_s" in err
    finally:
        assert ctl(daemon, "stop")[0] == 0


def test_start_run_wait_runs_report_stop(daemon: Daemon, short_file: Path, tmp_path: Path) -> None:
    code, out, err = ctl(daemon, "start")
    assert code == 0 and "ENABLED" in out, err
    code, out, err = ctl(daemon, "run", str(short_file), "--controller", "pd", "--wait")
    assert code == 0, err
    assert "run short with pd: finished" in out and "Table 1" in out and "s_rmse" in out
    assert "short/pd [" in err                                     # the progress bar went to stderr
    code, out, _ = ctl(daemon, "runs")
    assert code == 0 and "short" in out and "finished" in out
    code, out, _ = ctl(daemon, "runs", "--json")
    [run] = [r for r in json.loads(out)["data"]["runs"] if r["controller"] == "pd"]
    # Powered off before the figures: drawing them here takes the CPU for seconds, and on a
    # loaded 2-core host a powered daemon starved that long trips its device watchdog.
    code, out, err = ctl(daemon, "stop")
    assert code == 0, err
    daemon.wait_until(lambda: daemon.status()["state"] == "DISABLED", "DISABLED after stop")
    code, out, err = ctl(daemon, "report", run["name"], "--out", str(tmp_path / "fig"))
    assert code == 0, err
    [folder] = [p for p in (tmp_path / "fig").iterdir() if p.is_dir()]   # one report, its own subfolder
    assert "e_max" in out and (folder / "indices.csv").exists() and (tmp_path / "fig" / "index.html").exists()
    assert folder.name == "pd-seed0" and f"report {run['name']} --out" in (tmp_path / "fig" / "index.html").read_text()
    assert any(p.suffix == ".png" for p in folder.iterdir())
    # Every command that moves the arm was logged with the peer's uid.
    moves = [e for e in daemon.log_events() if e.get("event") == "motion_command"]
    assert {e["cmd"] for e in moves} >= {"start", "run"} and all(e["peer_uid"] == os.getuid() for e in moves)


def test_estop_latches_until_reset_and_reset_does_not_move(daemon: Daemon) -> None:
    assert ctl(daemon, "start")[0] == 0
    code, out, _ = ctl(daemon, "estop")
    assert code == 0 and "reset" in out
    code, _, err = ctl(daemon, "start")
    assert code == 1 and "ESTOP" in err and "scorbotctl reset" in err
    assert ctl(daemon, "reset")[0] == 0
    status = daemon.status()
    assert status["state"] == "DISABLED" and status["u"] == [0.0, 0.0, 0.0]


def test_fuzzed_socket_input_leaves_the_daemon_and_its_loop_running(daemon: Daemon) -> None:
    import random
    import socket

    rng = random.Random(6)
    before = daemon.status()["cycle"]
    for n in range(40):
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(5.0)
            s.connect(str(daemon.socket))
            blob = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 400))).replace(b"\n", b"")
            blob = blob if blob.strip() else b"x"
            if n % 4 == 0:
                blob = b'{"v":1,"cmd":"' + blob + b'"}'
            s.sendall(blob + b"\n")
            reply = b""
            while not reply.endswith(b"\n"):
                reply += s.recv(1 << 16)
            assert json.loads(reply)["ok"] is False
    daemon.wait_until(lambda: daemon.status()["cycle"] > before + 5, "the loop to keep turning")
    assert daemon.proc.poll() is None


def test_simulate_json_has_exactly_the_documented_keys() -> None:
    code, out, err = ctl(None, "simulate", "--scenario", "paper", "--controller", "pd", "--plant", "h1", "--json")
    assert code == 0, err
    envelope = json.loads(out)
    assert set(envelope) == {"ok", "code", "message", "data"} and envelope["ok"] is True
    data = envelope["data"]
    assert set(data) == {"scenario", "controller", "seed", "realism", "plant", "steps", "sim_time_s", "wall_s", "metrics",
                         "settings_changed"}
    assert data["plant"] == "h1" and data["settings_changed"] == {}      # the shipped, article's settings
    assert set(data["metrics"]) == {"e_max", "e_rmse", "s_max", "s_rmse"}
    assert all(len(v) == 3 for v in data["metrics"].values())


def test_simulate_names_an_unknown_plant() -> None:
    code, _, err = ctl(None, "simulate", "--plant", "h3")
    assert code == 2 and "'h3'" in err and "rigid-body" in err


def test_a_killed_daemon_gives_exit_2_with_a_clear_message(tmp_path: Path) -> None:
    d = Daemon(tmp_path)
    d.stop(signal.SIGKILL)
    code, _, err = ctl(d, "status")
    assert code == 2 and "no scorbotd is listening" in err and str(d.socket) in err
    code, _, err = ctl(None, "start", socket=tmp_path / "never.sock")
    assert code == 2 and "--socket" in err


def test_format_helpers() -> None:
    assert cli_format.progress_bar(0.5, "x", width=10) == "x [#####.....]  50%"
    assert cli_format.progress_bar(float("nan"), width=4) == " [....]   0%"
    assert cli_format.format_runs([]) == "no runs recorded yet"
    text = cli_format.format_status({"state": "FAULT", "homed": [True, False, True], "q": [0.0, None, 1.0],
                                     "faults": [{"kind": "following_error", "joint": 2, "category": 1,
                                                 "time_s": 1.0, "cause": "e2 = 0.3 rad > 0.25"}]})
    assert "yes no yes" in text and "nan" in text and "following_error, joint 2 (category 1" in text


@pytest.mark.parametrize("value", ["nan", "-1", "inf", "0", "soon"])
def test_timeout_and_interval_take_only_finite_positive_seconds(value: str) -> None:
    for argv in (["--timeout", value, "status"], ["status", "--timeout", value], ["watch", "--interval", value]):
        code, _, usage = ctl(None, *argv)
        assert code == 2
        assert "usage: scorbotctl" in usage and repr(value) in usage and "Traceback" not in usage
    assert cli.build_parser().parse_args(["--timeout", "2.5", "status"]).timeout == 2.5


def test_run_reads_a_file_itself_and_refuses_a_fifo(tmp_path: Path) -> None:
    import os

    fifo = tmp_path / "t.yaml"
    os.mkfifo(fifo)                      # reading it would block scorbotctl for ever
    code, _, err = ctl(None, "run", str(fifo), socket=tmp_path / "never.sock")
    assert code == 2 and str(fifo) in err and "a FIFO" in err


# --------------------------------------------------------------------------- one envelope, idempotent exits

def envelope(out: str) -> dict:
    data = json.loads(out)                                  # exactly one JSON document on stdout
    assert set(data) == {"ok", "code", "message", "data"}, data
    return data


def test_the_wanted_state_already_holding_is_success_with_a_message_saying_so(daemon: Daemon) -> None:
    assert daemon.status()["state"] == "DISABLED"
    code, out, _ = ctl(daemon, "stop")
    assert code == 0 and "already DISABLED" in out
    assert ctl(daemon, "start")[0] == 0
    code, out, _ = ctl(daemon, "start", "--json")
    env = envelope(out)
    assert code == 0 and env["ok"] and "already ENABLED" in env["message"] and env["data"]["changed"] is False
    first, second = ctl(daemon, "estop", "--json"), ctl(daemon, "estop", "--json")
    assert first[0] == second[0] == 0
    assert "latched" in envelope(first[1])["message"] and "already in ESTOP" in envelope(second[1])["message"]
    code, out, _ = ctl(daemon, "stop")
    assert code == 0 and "already stopped" in out and "reset" in out
    assert ctl(daemon, "reset")[0] == 0 and daemon.status()["state"] == "DISABLED"


def test_run_wait_json_and_prune_are_envelopes(daemon: Daemon, short_file: Path) -> None:
    assert ctl(daemon, "start")[0] == 0
    code, out, err = ctl(daemon, "run", str(short_file), "--controller", "pd", "--wait", "--json")
    env = envelope(out)
    assert code == 0 and env["ok"] and env["code"] == "ok", err
    assert env["data"]["end_reason"] == "finished" and set(env["data"]["indices"]) >= {"e_max", "s_rmse"}
    assert "100%" in err                                    # the bar ends full when the run finished
    assert ctl(daemon, "stop")[0] == 0
    daemon.wait_until(lambda: daemon.status()["state"] == "DISABLED", "DISABLED after stop")
    for n in range(3):                                      # older runs, as scorbotd writes them
        old = daemon.run_dir / f"2000010{n + 1}-000000-paper-dhp"
        old.mkdir()
        (old / "header.json").write_text(json.dumps({"trajectory": "paper", "controller": "dhp"}))
    (daemon.run_dir / "notes").mkdir()                      # not a run: never touched
    before = envelope(ctl(daemon, "runs", "--json")[1])["data"]["runs"]
    assert len(before) >= 4
    code, out, _ = ctl(daemon, "runs", "--prune", "--keep", "1", "--json")
    env = envelope(out)
    assert code == 0 and env["data"]["kept"] == 1 and len(env["data"]["removed"]) == len(before) - 1
    after = envelope(ctl(daemon, "runs", "--json")[1])["data"]["runs"]
    assert [r["name"] for r in after] == [before[-1]["name"]]          # the newest survives
    assert (daemon.run_dir / "notes").is_dir()


def test_a_bad_file_run_names_the_file_and_line(daemon: Daemon) -> None:
    path = ROOT / "tests" / "data" / "bad-unknown-key.yaml"
    assert ctl(daemon, "start")[0] == 0    # a run the state cannot take is refused before its content is read
    code, _, err = ctl(daemon, "run", str(path))           # found by the daemon in the content sent
    assert code == 2 and f"{path}:8: repeats = 3: unknown key" in err, err
    assert ctl(daemon, "stop")[0] == 0


def test_client_side_errors_are_envelopes_too(tmp_path: Path) -> None:
    never = tmp_path / "never.sock"
    code, out, err = ctl(None, "status", "--json", socket=never)
    env = envelope(out)
    assert code == 2 and env["code"] == "unreachable" and str(never) in env["message"] and err == ""
    code, out, _ = ctl(None, "fly", "--json", socket=never)
    assert code == 2 and envelope(out)["code"] == "usage"
    code, out, _ = ctl(None, "run", str(tmp_path / "missing.yaml"), "--json", socket=never)
    env = envelope(out)
    assert code == 2 and env["code"] == "bad_file" and "missing.yaml" in env["message"]


def test_an_infinite_duration_is_named_with_its_line_before_anything_is_sent(tmp_path: Path) -> None:
    path = tmp_path / "inf.yaml"
    path.write_text(SHORT.replace("{move_to: G, duration_s: 1.0}", "{move_to: G, duration_s: .inf}"))
    code, _, err = ctl(None, "run", str(path), socket=tmp_path / "never.sock")   # no daemon needed
    assert code == 2 and f"{path}:7: cycle[1].duration_s = inf: expected a finite number" in err, err


def test_scorbotctl_refuses_an_alias_bomb_as_the_daemon_does(tmp_path: Path) -> None:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 9)]
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text("\n".join(lines) + "\n")
    code, _, err = ctl(None, "run", str(bomb), socket=tmp_path / "never.sock")
    assert code == 2 and str(bomb) in err and "aliases" in err


@pytest.mark.parametrize("seed", ["-5", "4294967296", "x"])
def test_simulate_seed_out_of_numpy_range_is_a_usage_error(seed: str) -> None:
    code, out, err = ctl(None, "simulate", "--seed", seed)
    assert code == 2 and "--seed" in err and "Traceback" not in err and out == ""


def test_exit_codes_follow_the_documented_table() -> None:
    assert cli.exit_code("ok") == 0
    for code in ("refused", "internal", "not_finished", "interrupted", "failed"):
        assert cli.exit_code(code) == 1, code
    for code in ("usage", "bad_file", "unreachable", "bad_request", "bad_json", "unknown_command", "too_large"):
        assert cli.exit_code(code) == 2, code
    documented = (ROOT / "docs" / "operations.md").read_text()
    for code in (*cli.CLIENT_CODES, "refused", "internal"):
        assert f"`{code}`" in documented, code


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="no /proc thread names here")
def test_each_daemon_thread_is_named_for_what_it_does(daemon: Daemon) -> None:
    with Client(daemon.socket, timeout_s=5.0) as c:      # a client thread exists while connected
        c.request("ping")
        names = {p.read_text().strip() for p in Path(f"/proc/{daemon.proc.pid}/task").glob("*/comm")}
    assert {"telemetry-write", "systemd-monitor", "socket-accept", "socket-client"} <= names, names


def test_simulate_realism_is_in_the_envelope_and_the_report_title(short_file: Path, tmp_path: Path) -> None:
    code, out, err = ctl(None, "simulate", "--scenario", str(short_file), "--controller", "pd", "--realism",
                         "--report", str(tmp_path / "rep"), "--json")
    assert code == 0, err
    data = envelope(out)["data"]
    assert data["realism"] is True
    folder = Path(data["report_dir"])                     # each report in a folder of its own
    assert folder.parent == tmp_path / "rep" and "realism" in folder.name
    assert json.loads((folder / "report.json").read_text())["context"].startswith("realism")  # the titles' context
    [run] = list((tmp_path / "rep" / "runs").iterdir())
    assert json.loads((run / "header.json").read_text())["realism"]["noise_counts"] == 0.5
