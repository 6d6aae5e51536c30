"""The systemd files: the unit passes `systemd-analyze verify` without a single warning, keeps the
settings the daemon relies on, and the sysusers file is accepted by systemd-sysusers."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SYSTEMD = Path(__file__).resolve().parents[1] / "systemd"
UNIT = SYSTEMD / "scorbotd.service"


def unit_settings(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        if line and not line.startswith(("#", "[")) and "=" in line:
            key, _, value = line.partition("=")
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def verifiable_copy(tmp_path: Path) -> Path:
    """The unit with ExecStart pointing at this venv's scorbotd (the installed path
    /opt/scorbot-dhp/.venv/bin/scorbotd does not exist on a build machine, and verify checks it)."""
    exe = Path(sys.executable).parent / "scorbotd"
    if not exe.exists():
        pytest.skip(f"{exe} is not installed (pip install -e .)")
    text = re.sub(r"(?m)^ExecStart=\S+", f"ExecStart={exe}", UNIT.read_text())
    copy = tmp_path / "scorbotd.service"
    copy.write_text(text)
    return copy


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_unit_verifies_without_warnings(tmp_path: Path) -> None:
    copy = verifiable_copy(tmp_path)
    proc = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip() == "" and proc.stdout.strip() == "", proc.stderr + proc.stdout


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
def test_verify_would_catch_a_misspelled_setting(tmp_path: Path) -> None:
    copy = verifiable_copy(tmp_path)
    copy.write_text(copy.read_text().replace("WatchdogSec=", "WatchdogSecs="))
    proc = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)
    assert "WatchdogSecs" in proc.stderr


def test_unit_keeps_the_settings_the_daemon_relies_on() -> None:
    s = unit_settings(UNIT.read_text())
    assert s["Type"] == ["notify"] and s["Restart"] == ["on-failure"]
    assert float(s["WatchdogSec"][0].rstrip("s")) > 0
    assert s["StartLimitIntervalSec"] and s["StartLimitBurst"]
    assert s["User"] == ["scorbot"] and "dialout" in s["SupplementaryGroups"][0]
    assert s["RuntimeDirectory"] == ["scorbot"] and s["StateDirectory"] == ["scorbot"]
    assert s["LimitRTPRIO"] and s["LimitMEMLOCK"] == ["infinity"]
    assert s["RestrictAddressFamilies"] == ["AF_UNIX AF_CAN AF_NETLINK"]
    assert {"char-ttyACM rw", "/dev/scorbot-box rw"} <= set(s["DeviceAllow"])
    for key in ("ProtectSystem", "ProtectHome", "PrivateTmp", "NoNewPrivileges"):
        assert s[key] in (["strict"], ["yes"]), key
    # Settings that would break the real-time loop or the hardware must stay off.
    assert "RestrictRealtime" not in s and "PrivateDevices" not in s and "PrivateNetwork" not in s
    # The compiled kernels: executable memory allowed, a writable cache for their machine code.
    assert "MemoryDenyWriteExecute" not in s
    assert s["CacheDirectory"] == ["scorbot"]
    assert s["Environment"] == ["NUMBA_CACHE_DIR=/var/cache/scorbot/numba"]


PR_SET_MDWE = 65   # prctl(2), Linux >= 6.3: what MemoryDenyWriteExecute=yes applies to the service


def test_the_jit_needs_what_memory_deny_write_execute_forbids() -> None:
    """Why the unit leaves MemoryDenyWriteExecute off: a process under the same restriction cannot
    even load the compiled controller (so the daemon would crash-loop at start)."""
    probe = ("import ctypes, sys\n"
             f"if ctypes.CDLL(None, use_errno=True).prctl({PR_SET_MDWE}, 1, 0, 0, 0) != 0:\n"
             "    sys.exit(3)\n"
             "import controller.dhp\n")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    if proc.returncode == 3:
        pytest.skip("this kernel has no PR_SET_MDWE (Linux < 6.3)")
    assert proc.returncode != 0 and "executable memory" in proc.stderr, proc.stderr[-2000:]


@pytest.mark.skipif(shutil.which("systemd-sysusers") is None, reason="systemd-sysusers is not installed")
def test_sysusers_file_creates_the_user_in_dialout(tmp_path: Path) -> None:
    (tmp_path / "etc").mkdir()
    proc = subprocess.run(["systemd-sysusers", f"--root={tmp_path}", "--dry-run",
                           str(SYSTEMD / "scorbotd.sysusers.conf")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "Creating user 'scorbot'" in proc.stderr + proc.stdout


def test_udev_rule_names_the_box_by_vid_pid() -> None:
    rules = [ln for ln in (SYSTEMD / "99-scorbot.rules").read_text().splitlines() if ln and not ln.startswith("#")]
    box = [r for r in rules if 'SYMLINK+="scorbot-box"' in r]
    assert len(box) == 1
    assert re.search(r'ATTRS\{idVendor\}=="[0-9a-f]{4}"', box[0]) and re.search(r'ATTRS\{idProduct\}=="[0-9a-f]{4}"', box[0])
    for rule in rules:                       # every clause is KEY==value, KEY=value or KEY+=value
        for clause in rule.split(", "):
            assert re.fullmatch(r'[A-Z]+(\{[a-zA-Z]+\})?(==|\+=|=)"[^"]*"', clause), clause
