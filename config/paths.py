"""Where scorbotd listens and records by default: cheap to import (no numpy), so that
``scorbotctl estop`` finds the socket without loading the numerical layers."""
from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

SOCKET_NAME = "scorbotd.sock"
SYSTEM_SOCKET = Path("/run/scorbot") / SOCKET_NAME
SYSTEM_RUN_DIR = Path("/var/lib/scorbot/runs")


def _env(env: Mapping[str, str] | None) -> Mapping[str, str]:
    return os.environ if env is None else env


def default_socket_path(env: Mapping[str, str] | None = None) -> Path:
    """$RUNTIME_DIRECTORY (systemd), else $XDG_RUNTIME_DIR/scorbot for a non-root user, else /run/scorbot."""
    e = _env(env)
    if e.get("RUNTIME_DIRECTORY"):
        return Path(e["RUNTIME_DIRECTORY"].split(":")[0]) / SOCKET_NAME
    if os.geteuid() != 0 and e.get("XDG_RUNTIME_DIR"):
        return Path(e["XDG_RUNTIME_DIR"]) / "scorbot" / SOCKET_NAME
    return SYSTEM_SOCKET


def client_socket_path(env: Mapping[str, str] | None = None) -> Path:
    """The socket scorbotctl talks to without --socket: $SCORBOT_SOCKET, else the user's own
    daemon's socket if it exists, else the system daemon's."""
    e = _env(env)
    if e.get("SCORBOT_SOCKET"):
        return Path(e["SCORBOT_SOCKET"])
    mine = default_socket_path(e)
    return mine if mine.exists() else SYSTEM_SOCKET


def default_run_dir(env: Mapping[str, str] | None = None) -> Path:
    """$STATE_DIRECTORY/runs (systemd), else $XDG_STATE_HOME (or ~/.local/state)/scorbot/runs for a
    non-root user, else /var/lib/scorbot/runs."""
    e = _env(env)
    if e.get("STATE_DIRECTORY"):
        return Path(e["STATE_DIRECTORY"].split(":")[0]) / "runs"
    if os.geteuid() != 0:
        base = e.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
        return Path(base) / "scorbot" / "runs"
    return SYSTEM_RUN_DIR
