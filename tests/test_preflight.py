"""What scorbotd checks before it starts and `scorbotd --check` reports: the driver's device
exists, and the run directory can be created and written (a wrong path is blamed on itself)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from daemon import preflight
from daemon.preflight import check_run_dir, device_problems

ROOT = Path(__file__).resolve().parents[1]


def test_a_missing_serial_port_is_named_and_a_pyserial_url_is_not_checked(tmp_path: Path) -> None:
    [problem] = device_problems("scorbot-serial", {"port": str(tmp_path / "scorbot-box")})
    assert str(tmp_path / "scorbot-box") in problem and "udev rule" in problem
    (tmp_path / "scorbot-box").touch()
    assert device_problems("scorbot-serial", {"port": str(tmp_path / "scorbot-box")}) == []
    assert device_problems("scorbot-serial", {"port": "loop://"}) == []
    assert device_problems("loopback", {}) == []


def test_a_missing_can_interface_is_named(tmp_path: Path) -> None:
    [problem] = device_problems("daq-can", {"interface": "socketcan", "channel": "scorbotcan0"},
                                sys_class_net=tmp_path)
    assert "scorbotcan0" in problem and "CAN interface" in problem
    (tmp_path / "scorbotcan0").mkdir()
    assert device_problems("daq-can", {"interface": "socketcan", "channel": "scorbotcan0"}, sys_class_net=tmp_path) == []
    assert device_problems("daq-can", {"interface": "virtual", "channel": "x"}, sys_class_net=tmp_path) == []


def test_a_run_dir_under_a_file_is_blamed_on_the_run_dir(tmp_path: Path) -> None:
    (tmp_path / "passwd").write_text("root:x:0:0\n")
    for create in (True, False):
        check = check_run_dir(tmp_path / "passwd" / "runs", create=create)
        assert check.error is not None and "run directory" in check.error and "passwd" in check.error
    assert check_run_dir(tmp_path / "fresh" / "runs", create=True) == preflight.RunDirCheck()
    assert (tmp_path / "fresh" / "runs").is_dir()


def test_a_read_only_run_dir_is_a_warning(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # As root every directory is writable, so the refusal the kernel would give is stood in for.
    monkeypatch.setattr(preflight.os, "access", lambda path, mode: Path(path) != tmp_path)
    check = check_run_dir(tmp_path, create=True)
    assert check.error is None and "not writable" in check.warning and "refused" in check.warning


def scorbotd(*args: str, **extra_env: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SCORBOT_", "NOTIFY_", "WATCHDOG_"))}
    env.update(extra_env)
    return subprocess.run([sys.executable, "-m", "daemon.service", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)


def test_check_reports_a_missing_box_with_exit_1(tmp_path: Path) -> None:
    proc = scorbotd("--config", str(ROOT / "config" / "service" / "scorbot-serial.yaml"),
                    "--set", f"driver.override.port={tmp_path / 'scorbot-box'}", "--check")
    assert proc.returncode == 1, proc.stderr
    assert f"the serial port {tmp_path / 'scorbot-box'} does not exist" in proc.stderr
    ok = scorbotd("--check", "--run-dir", str(tmp_path / "runs"))        # loopback: no device
    assert ok.returncode == 0 and "configuration OK" in ok.stdout


@pytest.mark.slow
def test_a_run_dir_under_a_file_stops_the_daemon_naming_the_run_dir(tmp_path: Path) -> None:
    (tmp_path / "passwd").write_text("root:x:0:0\n")
    proc = scorbotd("--socket", str(tmp_path / "s.sock"), "--run-dir", str(tmp_path / "passwd" / "runs"))
    assert proc.returncode == 2
    assert f"cannot create the run directory {tmp_path / 'passwd' / 'runs'}" in proc.stderr
    assert "cannot listen" not in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_no_writable_kernel_cache_is_warned_before_the_compile(tmp_path: Path) -> None:
    """The warning is the first line, before the configuration (whose driver compiles the
    kernels at import) is loaded; the daemon then stops at the bad run directory."""
    import json

    (tmp_path / "file").write_text("")
    proc = scorbotd("--socket", str(tmp_path / "s.sock"), "--run-dir", str(tmp_path / "file" / "runs"),
                    NUMBA_CACHE_DIR=str(tmp_path / "file" / "numba"))      # under a file: not writable
    assert proc.returncode == 2, proc.stderr
    events = [json.loads(ln)["event"] for ln in proc.stderr.splitlines() if ln.startswith("{")]
    assert events[0] == "kernel_cache_unwritable" and "run_dir_failed" in events, events


def test_check_warns_of_a_velocity_too_noisy_for_the_period(tmp_path: Path) -> None:
    """1 kHz on differenced counts with no filter: --check names the setting (exit 0: the daemon
    would start); with the recommended 50 Hz filter, or at the shipped 100 Hz, it says nothing."""
    runs = ("--run-dir", str(tmp_path / "runs"))
    noisy = scorbotd("--check", *runs, "--set", "loop.period_s=0.001")
    assert noisy.returncode == 0 and "configuration OK" in noisy.stdout
    assert "warning: loop.velocity_filter_hz is 0 at a 1 ms period" in noisy.stderr and "50 at 1 kHz" in noisy.stderr
    for extra in (("--set", "loop.period_s=0.001", "--set", "loop.velocity_filter_hz=50"), ()):
        quiet = scorbotd("--check", *runs, *extra)
        assert quiet.returncode == 0 and "velocity_filter_hz" not in quiet.stderr, quiet.stderr
