"""scorbotd processes on the device drivers, for the end-to-end bring-up tests (issue 11).

:func:`deployment` writes an entry file for the serial box or the CAN DAQ with the options the
shared test machine needs (long reply deadlines, a long miss span, a long device watchdog, no
overrun faults: these tests are about the protocol, never about timing).  :class:`DeviceDaemon`
starts scorbotd on it: directly for the serial box (the emulator runs in the test process on a
pty), through ``tests/support/can_daemon.py`` for the CAN DAQ (python-can's virtual bus is
in-process, so the node runs in the daemon's process).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path
from typing import Any

import yaml

from test_cli import ROOT, Daemon

SHIPPED = ROOT / "config"

#: The settings every deployment here gets (see the module docstring).
TOLERANT_SAFETY = {"driver_miss_span_s": 0.5}
TOLERANT_LOOP = {"period_s": 0.01, "overrun_fault_count": 100000, "gc_freeze": False}
SERIAL_OVERRIDE = {"reply_timeout_s": 0.05, "watchdog_ms": 1000, "duty_permille_per_u": 1000.0,
                   "duty_limit_permille": 1000, "write_timeout_s": 1.0}
CAN_OVERRIDE = {"interface": "virtual", "sync_reply_timeout_s": 0.05, "heartbeat_timeout_s": 2.0}
#: The CAN node's simulated arm: a long output watchdog (the serial box gets its own by SET_WATCHDOG).
CAN_SIM = {"watchdog_timeout_s": 1.0}


def deployment(path: Path, driver: str, override: dict[str, Any], *, arm: Path | None = None,
               motor_direction: tuple[int, int, int] | None = None, safety: dict[str, Any] | None = None) -> Path:
    """Write an entry file for ``driver`` (scorbot-serial or daq-can) at ``path``; returns it."""
    options = {"scorbot-serial": SHIPPED / "drivers" / "scorbot-serial.yaml",
               "daq-can": SHIPPED / "drivers" / "daq-can.yaml"}[driver]
    base = SERIAL_OVERRIDE if driver == "scorbot-serial" else CAN_OVERRIDE
    tree: dict[str, Any] = {
        "format": 1,
        "description": f"bring-up test on {driver}",
        "arm": str(arm or SHIPPED / "arm" / "scorbot-er4pc.yaml"),
        "driver": {"name": driver, "options": str(options), "override": {**base, **override}},
        "controllers": {name: str(SHIPPED / "controllers" / f"{name}.yaml") for name in ("pd", "dhp", "mnn", "hold")},
        "loop": TOLERANT_LOOP,
        "safety": {**TOLERANT_SAFETY, **(safety or {})},
        "service": {"socket_group": None, "log_level": "info"},
    }
    if motor_direction is not None:
        tree["motor_direction"] = list(motor_direction)
    path.write_text("# written by tests/support/device_daemon.py\n" + yaml.safe_dump(tree, sort_keys=False))
    return path


class DeviceDaemon(Daemon):
    """scorbotd on ``config`` (an entry file from :func:`deployment`); with ``can_channel`` the
    CAN node runs in the daemon's process (``sim``, ``peer``: its options).  ``send(line)``
    acts on that node (``silent_stop``, ``reboot``)."""

    def __init__(self, tmp: Path, config: Path, *, can_channel: str | None = None,
                 sim: dict[str, Any] | None = None, peer: dict[str, Any] | None = None,
                 arm: Path | None = None, wait_ready: bool = True) -> None:
        self.socket = tmp / "run" / "scorbotd.sock"
        self.run_dir = tmp / "runs"
        self.stderr_path = tmp / f"scorbotd-{uuid.uuid4().hex[:6]}.log"
        service = ["--config", str(config), "--socket", str(self.socket), "--run-dir", str(self.run_dir)]
        if can_channel is None:
            args = [sys.executable, "-m", "daemon.service", *service]
        else:
            args = [sys.executable, str(ROOT / "tests" / "support" / "can_daemon.py"), "--channel", can_channel,
                    "--sim", json.dumps({**CAN_SIM, **(sim or {})}), "--peer", json.dumps(peer or {}),
                    *(["--arm", str(arm)] if arm else []), "--", *service,
                    "--set", f"driver.override.channel={can_channel}"]
        env = {k: v for k, v in os.environ.items() if not k.startswith(("SCORBOT_", "NOTIFY_", "WATCHDOG_"))}
        self._err = open(self.stderr_path, "wb")
        self.proc = subprocess.Popen(args, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                     stderr=self._err, env=env)
        if wait_ready:
            self.wait_until(lambda: self._ping(), "the daemon to answer ping")

    def send(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write((line + "\n").encode())
        self.proc.stdin.flush()

    def state(self) -> str:
        return self.status()["state"]

    def faults(self) -> list[dict[str, Any]]:
        return self.status()["faults"]
