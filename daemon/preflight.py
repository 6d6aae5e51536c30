"""Checks scorbotd makes before it starts (and ``scorbotd --check`` reports): the device the
driver will open exists, and the run directory can be created and written.

Each check returns plain sentences naming the path, the key that set it and what to do, so a
wrong path is blamed on itself (``--run-dir /etc/passwd/runs`` used to be reported as "cannot
listen on ...sock: Not a directory").
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: Where Linux lists network interfaces (a socketcan channel is one).
SYS_CLASS_NET = Path("/sys/class/net")


def device_problems(driver: str, options: Mapping[str, Any], *, sys_class_net: Path = SYS_CLASS_NET) -> list[str]:
    """What is missing for ``driver`` to open: the serial box's port (a device path; pyserial
    URLs such as ``loop://`` are not checked) or the socketcan interface.  Empty: nothing known
    to be missing (the loopback driver needs no device)."""
    if driver == "scorbot-serial":
        port = str(options.get("port", ""))
        if "://" in port or Path(port).exists():
            return []
        return [f"the serial port {port} does not exist (driver scorbot-serial, option port): plug in the box, "
                "check the udev rule (systemd/99-scorbot.rules names it /dev/scorbot-box) or set driver.override.port"]
    if driver == "daq-can" and options.get("interface", "socketcan") == "socketcan":
        channel = str(options.get("channel", ""))
        if (sys_class_net / channel).exists():
            return []
        return [f"the CAN interface {channel} does not exist (driver daq-can, option channel): plug in the adapter, "
                "check the udev rule (systemd/99-scorbot.rules names it scorbotcan0) or set driver.override.channel"]
    return []


@dataclass(frozen=True)
class RunDirCheck:
    """``error``: the run directory cannot be created (the daemon does not start); ``warning``:
    it exists but cannot be written (the daemon starts; every home and run will be refused)."""

    error: str | None = None
    warning: str | None = None


def check_run_dir(run_dir: Path, *, create: bool) -> RunDirCheck:
    """Create ``run_dir`` (with ``create``) and check that it is a writable directory."""
    where = f"the run directory {run_dir} (service.run_dir, --run-dir or SCORBOT_RUN_DIR)"
    try:
        if create:
            run_dir.mkdir(parents=True, exist_ok=True)
        elif not run_dir.exists():
            parent = next((p for p in run_dir.parents if p.exists()), None)
            if parent is not None and not parent.is_dir():
                return RunDirCheck(error=f"cannot create {where}: {parent} is not a directory")
            return RunDirCheck()
    except OSError as exc:
        return RunDirCheck(error=f"cannot create {where}: {exc.strerror or exc}")
    if not run_dir.is_dir():
        return RunDirCheck(error=f"{where} is not a directory")
    if not os.access(run_dir, os.W_OK | os.X_OK):
        return RunDirCheck(warning=f"{where} is not writable by this user (uid {os.geteuid()}): every home and "
                                   "run will be refused until it is (chown/chmod it, or point service.run_dir elsewhere)")
    return RunDirCheck()
