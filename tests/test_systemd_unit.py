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
    """(and, at debug level, one in a drop-in: see the drop-in test)"""
    copy = verifiable_copy(tmp_path)
    copy.write_text(copy.read_text().replace("WatchdogSec=", "WatchdogSecs="))
    proc = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)
    assert "WatchdogSecs" in proc.stderr


def test_unit_keeps_the_settings_the_daemon_relies_on() -> None:
    s = unit_settings(UNIT.read_text())
    assert s["Type"] == ["notify"] and s["Restart"] == ["on-failure"]
    assert float(s["WatchdogSec"][0].rstrip("s")) > 0
    # A box that appears late is retried for ever (no start limit), a bad configuration never.
    assert s["StartLimitIntervalSec"] == ["0"] and "StartLimitBurst" not in s
    assert s["RestartPreventExitStatus"] == ["2"] and float(s["RestartSec"][0].rstrip("s")) > 0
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


def test_udev_rules_match_only_our_devices_and_start_the_unit() -> None:
    rules = [ln for ln in (SYSTEMD / "99-scorbot.rules").read_text().splitlines() if ln and not ln.startswith("#")]
    box = [r for r in rules if 'SYMLINK+="scorbot-box"' in r]
    can = [r for r in rules if 'NAME="scorbotcan0"' in r]
    assert len(box) == 1 and len(can) == 1
    for rule in (box[0], can[0]):
        assert re.search(r'ATTRS\{idVendor\}=="[0-9a-f]{4}"', rule) and re.search(r'ATTRS\{idProduct\}=="[0-9a-f]{4}"', rule)
        # vid:pid alone is every Arduino Uno / every candleLight: the device's own serial too.
        assert re.search(r'ATTRS\{serial\}=="[^"*?]+"', rule), rule
        assert 'TAG+="systemd"' in rule and 'ENV{SYSTEMD_WANTS}+="scorbotd.service"' in rule
    for rule in rules:                       # every clause is KEY==value, KEY=value or KEY+=value
        for clause in rule.split(", "):
            assert re.fullmatch(r'[A-Z]+(\{[a-zA-Z_]+\})?(==|\+=|=)"[^"]*"', clause), clause


DROP_INS = sorted((SYSTEMD / "scorbotd.service.d").glob("*.conf"))


def escaped_device_unit(path: str) -> str:
    """`systemd-escape --path --suffix=device PATH`, by its rules for the names we use."""
    return path.strip("/").replace("-", "\\x2d").replace("/", "-") + ".device"


def test_each_drop_in_binds_the_unit_to_its_device() -> None:
    devices = {"serial-box.conf": escaped_device_unit("/dev/scorbot-box"),
               "can-daq.conf": escaped_device_unit("/sys/subsystem/net/devices/scorbotcan0")}
    assert [p.name for p in DROP_INS] == sorted(devices)
    for path in DROP_INS:
        s = unit_settings(path.read_text())
        assert s["BindsTo"] == [devices[path.name]] and s["After"] == [devices[path.name]], path.name


def test_every_after_has_a_dependency_that_pulls_the_unit_in() -> None:
    """After= only orders: without Wants=/Requires=/BindsTo= of the same unit it does nothing
    when that unit is not started anyway (the old After=systemd-udev-settle.service)."""
    for text in (UNIT.read_text(), *(p.read_text() for p in DROP_INS)):
        s = unit_settings(text)
        pulled = {u for key in ("Wants", "Requires", "BindsTo") for v in s.get(key, []) for u in v.split()}
        for after in (u for v in s.get("After", []) for u in v.split()):
            assert after in pulled, after


def test_the_serial_config_opens_the_udev_name_by_default() -> None:
    from config.files import read_yaml, shipped

    rule = next(r for r in (SYSTEMD / "99-scorbot.rules").read_text().splitlines() if "SYMLINK+=" in r)
    name = re.search(r'SYMLINK\+="([^"]+)"', rule).group(1)
    assert read_yaml(shipped("drivers/scorbot-serial.yaml"))["port"] == f"/dev/{name}"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze is not installed")
@pytest.mark.parametrize("drop_in", DROP_INS, ids=lambda p: p.name)
def test_unit_with_each_drop_in_verifies_without_warnings(tmp_path: Path, drop_in: Path) -> None:
    copy = verifiable_copy(tmp_path)
    (tmp_path / "scorbotd.service.d").mkdir()
    (tmp_path / "scorbotd.service.d" / drop_in.name).write_text(drop_in.read_text())
    # systemd 252 reports a drop-in's parse problems only at debug level: read them there.
    proc = subprocess.run(["systemd-analyze", "verify", str(copy)], capture_output=True, text=True, timeout=60,
                          cwd=tmp_path, env={"SYSTEMD_LOG_LEVEL": "debug", "PATH": "/usr/bin:/bin"})
    assert proc.returncode == 0, proc.stderr
    out = proc.stderr + proc.stdout
    assert f"scorbotd.service.d/{drop_in.name}" in out                    # it was loaded
    # (the unit itself is checked at the normal level above; at debug level this libseccomp
    # also lists system calls of the @system-service group it does not know)
    problems = [ln for ln in out.splitlines() if re.search(rf"scorbotd\.service\.d/{re.escape(drop_in.name)}:\d+:", ln)]
    assert problems == [], problems
