"""Through real scorbotd processes on the loopback plant: one daemon per socket and per device,
a socket file that disappears is re-created, ``run --wait`` after an estop prints the final
result (not an early read of it), and a SIGKILLed daemon's run is closed as cut short by the next
start and shown so by ``runs``, ``report`` and the figures."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from daemon.locks import InstanceLock, device_name, service_locks
from daemon.telemetry import load_run
from test_cli import ROOT, SHORT, Daemon, ctl

pytestmark = pytest.mark.slow
LONGER = SHORT.replace("duration_s: 1.0", "duration_s: 3.0")


@pytest.fixture
def longer_file(tmp_path: Path) -> Path:
    path = tmp_path / "longer.yaml"
    path.write_text(LONGER)
    return path


def _scorbotd(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "daemon.service", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_a_second_daemon_refuses_the_socket_and_a_lost_socket_file_comes_back(tmp_path: Path,
                                                                               longer_file: Path) -> None:
    d = Daemon(tmp_path)
    try:
        second = _scorbotd("--socket", str(d.socket), "--run-dir", str(tmp_path / "other-runs"))
        assert second.returncode == 1
        assert f"pid {d.proc.pid}" in second.stderr and str(d.socket) in second.stderr
        assert "Traceback" not in second.stderr
        assert d.proc.poll() is None and ctl(d, "status")[0] == 0          # the first one is untouched

        d.socket.unlink()                                                   # deleted by hand
        d.wait_until(d.socket.exists, "the socket file to be re-created")
        d.wait_until(lambda: ctl(d, "status")[0] == 0, "the daemon to answer on the new socket")
        assert [e["path"] for e in d.log_events() if e["event"] == "socket_recreated"] == [str(d.socket)]

        # run --wait after an estop: the final result with its indices, never an early read.
        assert ctl(d, "start")[0] == 0
        outcome: dict[str, tuple[int, str, str]] = {}
        waiter = threading.Thread(target=lambda: outcome.update(r=ctl(d, "run", str(longer_file), "--controller",
                                                                      "pd", "--wait")))
        waiter.start()
        d.wait_until(lambda: (d.status()["run"] or {}).get("progress", 0) > 0.3, "the run to be under way")
        assert ctl(d, "estop")[0] == 0
        waiter.join(timeout=300)
        code, out, err = outcome["r"]
        assert code == 1 and "estop: operator_estop" in out
        assert "no trajectory samples" not in out and "Table 1" in out and "s_rmse" in out
        result = json.loads((Path(d.status()["last_result"]["run_dir"]) / "result.json").read_text())
        assert f"({result['samples']} samples)" in out
        assert ctl(d, "reset")[0] == 0
    finally:
        assert d.stop() == 0, d.log()


def test_device_locks_name_the_port_and_refuse_a_second_holder(tmp_path: Path) -> None:
    port = tmp_path / "ttyBOX"
    port.write_text("")
    alias = tmp_path / "by-id-box"
    alias.symlink_to(port)
    assert device_name("scorbot-serial", {"port": str(alias)}) == device_name("scorbot-serial", {"port": str(port)})
    assert device_name("daq-can", {"interface": "socketcan", "channel": "can0"}) == "can-socketcan-can0"
    assert device_name("loopback", {}) is None
    socket_path = tmp_path / "run" / "a.sock"
    # A daemon on another socket in the same runtime directory, on the same serial port: refused
    # by the device lock, before it opens the port, with the holder's pid.
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from pathlib import Path; from daemon.locks import service_locks\n"
        f"locks = service_locks(Path({str(socket_path)!r}), 'scorbot-serial', {{'port': {str(port)!r}}})\n"
        "[lock.acquire() for lock in locks]; print('held', flush=True); time.sleep(600)")],
        cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        second = _scorbotd("--config", str(ROOT / "config/service/scorbot-serial.yaml"),
                           "--socket", str(tmp_path / "run" / "b.sock"), "--run-dir", str(tmp_path / "runs"),
                           "--set", f"driver.override.port={alias}")
        assert second.returncode == 1, second.stderr
        assert f"pid {holder.pid}" in second.stderr and "scorbot-serial device" in second.stderr
        assert "Traceback" not in second.stderr
    finally:
        holder.kill()
        holder.wait()
    # The kernel dropped the dead holder's locks: they can be taken again.
    for lock in service_locks(socket_path, "scorbot-serial", {"port": str(port)}):
        with lock:
            pass
    with InstanceLock(tmp_path / "x.lock", "x"), pytest.raises(OSError, match=r"pid \d+"):
        InstanceLock(tmp_path / "x.lock", "x").acquire()


def test_a_sigkilled_run_is_closed_as_cut_short_at_the_next_start(tmp_path: Path, longer_file: Path) -> None:
    d = Daemon(tmp_path, "--set", "loop.telemetry_chunk_cycles=50")
    assert ctl(d, "start")[0] == 0
    assert ctl(d, "run", str(longer_file), "--controller", "pd")[0] == 0
    d.wait_until(lambda: (d.status()["run"] or {}).get("progress", 0) > 0.4, "the run to be well under way")
    run_dir = Path(d.status()["run"]["run_dir"])
    d.wait_until(lambda: len(list(run_dir.glob("telemetry-*.npz"))) >= 3, "a few chunks on disk")
    d.stop(signal.SIGKILL)
    assert not (run_dir / "result.json").exists()

    again = Daemon(tmp_path, log_name="scorbotd-2.log")
    try:
        [closed] = [e for e in again.log_events() if e["event"] == "run_cut_short"]
        assert closed["run"] == str(run_dir)
        run = load_run(run_dir)
        result = run.result
        assert result["end_reason"] == "interrupted" and result["samples"] == len(run.data["cycle"]) >= 150
        assert result["last_record_cycle"] == int(run.data["cycle"][-1])
        t_cut = float(run.data["t_s"][-1] - run.data["t_s"][0])
        assert result["cut_short_at_s"] == pytest.approx(t_cut)
        note = f"cut short at t = {t_cut:.2f} s"
        code, out, _ = ctl(again, "runs")
        assert code == 0 and "interrupted" in out and note in out
        code, out, err = ctl(again, "report", run_dir.name, "--out", str(tmp_path / "fig"))
        assert code == 0, err
        assert note in out and "e_max" in out
        figures = json.loads((tmp_path / "fig" / "indices.json").read_text())
        assert note in json.dumps(figures)                                  # the figures' title says so too
    finally:
        assert again.stop() == 0, again.log()
