"""scorbotd with an injected disk fault, for hosts where a test cannot mount a small or
read-only filesystem: every telemetry file write raises ``OSError(<errno>)`` while the file
named by ``$TEST_DISK_FAULT_FILE`` holds an errno name (ENOSPC, EACCES, EIO, ...); empty or
missing: the real write.  Usage: ``python tests/support/disk_fault_daemon.py <scorbotd args>``."""
from __future__ import annotations

import errno
import os
import sys
from pathlib import Path
from typing import Any, Callable

import daemon.telemetry as telemetry
from daemon.service import main

_CONTROL = Path(os.environ["TEST_DISK_FAULT_FILE"])
_real_write = telemetry._atomic_write


def _faulty_write(path: Path, fill: Callable[[Any], object]) -> None:
    try:
        name = _CONTROL.read_text().strip()
    except FileNotFoundError:
        name = ""
    if name:
        code = getattr(errno, name)
        raise OSError(code, os.strerror(code), str(path))
    _real_write(path, fill)


telemetry._atomic_write = _faulty_write
sys.exit(main(sys.argv[1:]))
