"""Reading YAML files and locating the configs shipped with the package."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from config.schema import ConfigError

#: The folder of the shipped YAML files (``config/`` of the source tree or of the install).
SHIPPED_DIR = Path(__file__).resolve().parent


def shipped(relative: str) -> Path:
    """Path of a shipped config file, e.g. ``shipped("arm/scorbot-er4pc.yaml")``."""
    return SHIPPED_DIR / relative


def read_yaml(path: str | Path) -> dict[str, Any]:
    """Parse a YAML file that must hold a mapping at the top.

    Raises:
        ConfigError: the file is missing, unreadable, not valid YAML, or not a mapping.
    """
    import yaml  # local import: importing config must stay cheap

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(p), "", None, f"cannot read the file: {exc.strerror or exc}") from exc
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
