"""Reading YAML files and locating the configs shipped with the package."""
from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

from config.schema import ConfigError

#: The folder of the shipped YAML files (``config/`` of the source tree or of the install).
SHIPPED_DIR = Path(__file__).resolve().parent

#: Largest config or trajectory file read [bytes]: the biggest shipped one is a few kB, and a cap
#: keeps a wrong path (a log, /dev/zero) from filling the daemon's memory.
MAX_FILE_BYTES = 1 << 20


def shipped(relative: str) -> Path:
    """Path of a shipped config file, e.g. ``shipped("arm/scorbot-er4pc.yaml")``."""
    return SHIPPED_DIR / relative


def _not_regular(mode: int) -> str | None:
    """What the file is when it is not a regular file (None when it is)."""
    if stat.S_ISREG(mode):
        return None
    kinds = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    return next((name for test, name in kinds if test(mode)), "not a regular file")


def _check_file(p: Path, st: os.stat_result) -> None:
    kind = _not_regular(st.st_mode)
    if kind is not None:
        raise ConfigError(str(p), "", None, f"{kind}, not a regular file: name a YAML file")
    if st.st_size > MAX_FILE_BYTES:
        raise ConfigError(str(p), "", None, f"{st.st_size} bytes is more than the limit of {MAX_FILE_BYTES} "
                          "bytes for a config or trajectory file")


def read_file_bytes(path: str | Path) -> bytes:
    """The content of a regular file of at most :data:`MAX_FILE_BYTES` bytes.

    The file is checked before it is opened (opening a device can have effects) and again on the
    open descriptor (it may have been swapped); the open never blocks (a FIFO), and the read stops
    past the cap (the file may grow).

    Raises:
        ConfigError: naming the file: missing or unreadable, not a regular file (FIFO, device,
            directory, socket), or larger than the cap.
    """
    p = Path(path)
    try:
        _check_file(p, os.stat(p))
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ConfigError(str(p), "", None, f"cannot read the file: {exc.strerror or exc}") from exc
    with os.fdopen(fd, "rb") as fh:
        _check_file(p, os.fstat(fh.fileno()))
        try:
            data = fh.read(MAX_FILE_BYTES + 1)
        except OSError as exc:
            raise ConfigError(str(p), "", None, f"cannot read the file: {exc.strerror or exc}") from exc
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(str(p), "", None, f"more than the limit of {MAX_FILE_BYTES} bytes for a config or "
                          "trajectory file (it grew while read)")
    return data


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Parse a YAML file that must hold a mapping at the top (read by :func:`read_file_bytes`).

    Raises:
        ConfigError: the file is missing, unreadable, not a regular file, too large, not valid
            YAML, or not a mapping.
    """
    import yaml  # local import: importing config must stay cheap

    p = Path(path)
    try:
        text = read_file_bytes(p).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), "", None, f"not UTF-8 text: {exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(str(p), "", None, f"invalid YAML{where}: {getattr(exc, 'problem', exc)}") from exc
    except ValueError as exc:  # a scalar the YAML constructors reject, e.g. the date 2024-13-45
        raise ConfigError(str(p), "", None, f"invalid YAML value: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(str(p), "", data, "the file must hold a mapping of keys at the top")
    return data
