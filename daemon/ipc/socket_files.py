"""Socket files of the service (the operator socket and the stop socket): their group."""
from __future__ import annotations

import grp
import os
from pathlib import Path

import structlog

log = structlog.get_logger("scorbotd.server")


def set_socket_group(path: Path, group: str | None) -> None:
    """Give the socket file at ``path`` the group ``group`` (a warning in the log when it cannot)."""
    if not group:
        return
    try:
        gid = grp.getgrnam(group).gr_gid
    except KeyError:
        log.warning("socket_group_missing", group=group, path=str(path),
                    hint="create the group (see docs/operations.md) or set service.socket_group")
        return
    try:
        os.chown(path, -1, gid)
    except PermissionError:
        log.warning("socket_group_not_set", group=group, path=str(path),
                    hint="the daemon's user must be a member of the group")
