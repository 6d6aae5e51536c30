"""Editing one key of a deployment (entry) file in place: ``motor_direction``.

``scorbotctl commission --write FILE`` records the measured motor directions here.  The edit is
textual so that the operator's comments and layout survive: a top-level ``motor_direction:``
line is replaced (a commented-out one, ``# motor_direction: ...`` as shipped, is taken up), or
the key is appended.  The result is loaded again before it replaces the file (written to a
temporary file beside it, then renamed), so a file that would not load is never left behind.
"""
from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path

from config.files import read_file_bytes, read_yaml
from config.schema import ConfigError

_KEY_LINE = re.compile(r"^(#\s*)?motor_direction\s*:.*$", re.MULTILINE)


def set_motor_direction(path: str | Path, direction: Sequence[int]) -> tuple[tuple[int, int, int] | None,
                                                                            tuple[int, int, int]]:
    """Set the entry file's ``motor_direction`` to ``direction``.

    Returns:
        (the value before, None when the file had none; the value written).

    Raises:
        ConfigError: the file cannot be read, is not a deployment mapping, ``direction`` is not
            three entries of +1/-1, or the edited file would not load (naming the file).
    """
    p = Path(path)
    new = tuple(int(d) for d in direction)
    if len(new) != 3 or any(d not in (-1, 1) for d in new):
        raise ConfigError(str(p), "motor_direction", list(direction), "three entries, each +1 or -1")
    tree = read_yaml(p)
    if "driver" not in tree or "arm" not in tree:
        raise ConfigError(str(p), "", None, "a deployment (entry) file with arm and driver keys")
    old_value = tree.get("motor_direction")
    old = tuple(int(d) for d in old_value) if isinstance(old_value, list) and len(old_value) == 3 else None
    text = read_file_bytes(p).decode("utf-8")
    line = f"motor_direction: [{', '.join(str(d) for d in new)}]"
    matches = list(_KEY_LINE.finditer(text))
    active = [m for m in matches if not m.group(1)]
    target = active[0] if active else (matches[0] if matches else None)
    if target is not None:
        text = text[:target.start()] + line + text[target.end():]
    else:
        text = text + ("" if text.endswith("\n") or not text else "\n") + \
            "# this arm's motor wiring, measured by scorbotctl commission\n" + line + "\n"
    _replace_checked(p, text)
    return old, new  # type: ignore[return-value]


def _replace_checked(p: Path, text: str) -> None:
    """Write ``text`` over ``p`` only if it loads as a deployment with the new value."""
    from config.loader import load_service_config

    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        try:
            load_service_config(tmp)
        except ConfigError as exc:
            raise ConfigError(str(p), exc.key, exc.value, f"the edited file would not load: {exc.allowed}") from exc
        mode = p.stat().st_mode & 0o777
        os.chmod(tmp, mode)
        os.replace(tmp, p)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
