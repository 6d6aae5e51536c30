"""The one place a deployment's configuration is assembled: entry file, includes, overrides.

A deployment is one entry YAML (``config/service/*.yaml``) naming the arm file, the driver and
its options file and the controllers' files, and holding the ``loop``, ``safety`` and
``service`` sections.  :func:`load_service_config` turns it into one frozen
:class:`ServiceConfig`.  Precedence, highest first (docs/operations.md):

1. command line (``scorbotd --socket``, ``--run-dir``, ``--log-level``, ``--set KEY=VALUE``),
2. environment (:data:`ENV_KEYS`, e.g. ``SCORBOT_SOCKET``),
3. the entry file (relative paths in it resolve against the file's folder),
4. the dataclass defaults.

Every error is a :class:`config.schema.ConfigError` naming the file (or the environment
variable / command-line option), the key path, the value and what is allowed.
"""
from __future__ import annotations

import dataclasses
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_type_hints

from config.files import located, read_yaml, shipped
from config.paths import (SOCKET_NAME, SYSTEM_RUN_DIR, SYSTEM_SOCKET, _env, client_socket_path,  # noqa: F401
                          default_run_dir, default_socket_path)
from config.schema import ConfigError, FieldValueError, build, spec, to_plain
from controller.arm import ArmConfig, Geometry, Motors

if TYPE_CHECKING:
    from controller.factory import ControllersConfig
    from controller.trajectory import Trajectory
    from daemon.loop import LoopConfig
    from daemon.safety import SafetyConfig

#: Environment variable -> entry-file key it overrides (the value is parsed as a YAML scalar).
ENV_KEYS: dict[str, str] = {
    "SCORBOT_SOCKET": "service.socket_path",
    "SCORBOT_SOCKET_GROUP": "service.socket_group",
    "SCORBOT_RUN_DIR": "service.run_dir",
    "SCORBOT_LOG_LEVEL": "service.log_level",
    "SCORBOT_PERIOD_S": "loop.period_s",
}
#: Environment variable naming the entry file when ``--config`` is not given.
ENV_CONFIG = "SCORBOT_CONFIG"
DEFAULT_CONFIG = shipped("service/loopback.yaml")

#: Keys of the entry file whose values are paths (resolved against the file's folder).
_PATH_KEYS = ("arm", "driver.options", "service.socket_path", "service.run_dir")


@dataclass(frozen=True)
class ServiceSection:
    """The ``service`` section: the operator socket, the run directory and logging."""

    socket_path: str | None = spec(None, doc="operator socket; null: $RUNTIME_DIRECTORY, "
                                             "$XDG_RUNTIME_DIR/scorbot or /run/scorbot, then scorbotd.sock")
    socket_group: str | None = spec("scorbot", doc="group owning the socket (warned and skipped if it does not exist)")
    socket_mode: int | str = spec("0660", ge=0, le=0o777, doc="permission bits of the socket, octal text like \"0660\"")
    run_dir: str | None = spec(None, doc="telemetry runs; null: $STATE_DIRECTORY/runs, "
                                         "$XDG_STATE_HOME/scorbot/runs or /var/lib/scorbot/runs")
    log_level: Literal["debug", "info", "warning", "error"] = spec("info", doc="lowest level logged")
    status_summary_interval_s: float = spec(60.0, ge=0.5, le=86400.0, doc="period of the loop-statistics log line")
    max_clients: int = spec(16, ge=1, le=256, doc="simultaneous socket clients; when all are taken, one more "
                                                  "is served a single stop/estop/status, the rest are refused")
    client_idle_timeout_s: float = spec(300.0, gt=0.0, le=86400.0, doc="a silent client is closed after this")
    reply_timeout_s: float = spec(5.0, gt=0.0, le=120.0, doc="longest wait for the loop to take a command")

    def __post_init__(self) -> None:
        if isinstance(self.socket_mode, str) and not re.fullmatch(r"0?[0-7]{3}", self.socket_mode):
            raise FieldValueError("socket_mode", self.socket_mode, "octal permission text like \"0660\"")
        if self.socket_mode_bits & 0o002:
            # Connecting to a Unix socket needs write permission: "other" write lets every local
            # user drive the arm.  Widen access with socket_group instead.
            raise FieldValueError("socket_mode", self.socket_mode,
                                  "world-writable: every local user could drive the arm; use \"0660\" "
                                  "(operators join socket_group) or \"0600\"")

    @property
    def socket_mode_bits(self) -> int:
        """The mode as an integer (YAML 1.1 reads an unquoted 0660 as the octal number already)."""
        return int(self.socket_mode, 8) if isinstance(self.socket_mode, str) else self.socket_mode


@dataclass(frozen=True)
class DriverRef:
    """The ``driver`` section: a registered driver name and its options file.  A further key
    ``override`` (a mapping) is merged over the options file's content (see _build_tree)."""

    name: str = spec(doc="registered driver: loopback, scorbot-serial, daq-can")
    options: str | None = spec(None, doc="YAML file of the driver's options (null: the driver's defaults)")


@dataclass(frozen=True, kw_only=True)
class _EntryFile:
    """The keys of an entry file other than loop, safety and service (built separately)."""

    format: Literal[1] = 1
    description: str = ""
    arm: str = spec(doc="the arm file")
    driver: DriverRef = spec(doc="the driver")
    controllers: dict[str, str] = spec(default_factory=dict, doc="controller name -> its YAML file")
    motor_direction: tuple[int, int, int] | None = spec(
        None, doc="this arm's motor wiring, +1/-1 per joint (null: the arm file's motors.direction); "
                  "scorbotctl commission --write sets it")

    def __post_init__(self) -> None:
        if self.motor_direction is not None and any(
                isinstance(d, bool) or d not in (-1, 1) for d in self.motor_direction):
            raise ValueError(f"motor_direction = {list(self.motor_direction)}: each entry must be +1 or -1")


@dataclass(frozen=True)
class ServiceConfig:
    """Everything scorbotd needs, loaded and checked.  ``sources`` names the file of each part."""

    arm: ArmConfig
    driver: str
    driver_options: Mapping[str, Any]
    controllers: "ControllersConfig"
    loop: "LoopConfig"
    safety: "SafetyConfig"
    service: ServiceSection
    sources: Mapping[str, str] = field(default_factory=dict)

    def socket_path(self, env: Mapping[str, str] | None = None) -> Path:
        """Where the daemon listens: the configured path, else :func:`default_socket_path`."""
        return Path(self.service.socket_path) if self.service.socket_path else default_socket_path(env)

    def run_dir(self, env: Mapping[str, str] | None = None) -> Path:
        return Path(self.service.run_dir) if self.service.run_dir else default_run_dir(env)

    def snapshot(self) -> dict[str, Any]:
        """The whole configuration as plain data (for the telemetry header and --print-config)."""
        return {"arm": to_plain(self.arm), "driver": {"name": self.driver, "options": to_plain(self.driver_options)},
                "controllers": to_plain(self.controllers), "loop": to_plain(self.loop),
                "safety": to_plain(self.safety), "service": to_plain(self.service), "sources": dict(self.sources)}


@dataclass(frozen=True)
class Override:
    """One value set from outside the file: ``key`` dotted (``loop.period_s``), ``origin`` for errors."""

    key: str
    value: Any
    origin: str


# --------------------------------------------------------------------------- overrides

def env_overrides(env: Mapping[str, str] | None = None) -> list[Override]:
    """The :data:`ENV_KEYS` variables that are set, as overrides."""
    e = _env(env)
    return [Override(key, _scalar(e[name]), f"environment variable {name}")
            for name, key in ENV_KEYS.items() if e.get(name, "") != ""]


def parse_set_option(text: str) -> Override:
    """``KEY=VALUE`` from ``--set`` (VALUE parsed as YAML).  Raises ConfigError naming the option."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*", key):
        raise ConfigError("command line --set", key, text, "KEY=VALUE with a dotted key such as loop.period_s=0.02")
    return Override(key, _scalar(value), f"command line --set {key}")


def _scalar(text: str) -> Any:
    import yaml

    try:
        return yaml.safe_load(text) if text.strip() else text
    except yaml.YAMLError:
        return text  # not YAML: keep the text; the schema then says what type was expected


def _apply(tree: dict[str, Any], override: Override, base: Path) -> dict[str, Any]:
    value = override.value
    if (override.key in _PATH_KEYS or override.key.startswith("controllers.")) and isinstance(value, str):
        value = str(_resolve(value, base))
    nested: Any = value
    for part in reversed(override.key.split(".")):
        nested = {part: nested}
    return _merge(tree, nested)


def _merge(base: Mapping[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def _resolve(path: str, base: Path) -> Path:
    p = Path(path).expanduser()
    return p if p.is_absolute() else (base / p).resolve()


def _get(tree: Mapping[str, Any], dotted: str) -> Any:
    node: Any = tree
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


# --------------------------------------------------------------------------- loading

def load_service_config(path: str | Path | None = None, overrides: Sequence[Override] = (),
                        env: Mapping[str, str] | None = None) -> ServiceConfig:
    """Load a deployment: ``path`` (else $SCORBOT_CONFIG, else the shipped loopback file), then the
    environment overrides, then ``overrides`` (the command line's, highest precedence).

    Raises:
        ConfigError: naming the file (or variable / option), the key path, the value and what is
            allowed, for any missing file, unknown key, wrong type or out-of-range value.
    """
    try:
        return _load_service_config(path, overrides, _env(env))
    except ConfigError as exc:
        raise located(exc) from exc


def _load_service_config(path: str | Path | None, overrides: Sequence[Override],
                         e: Mapping[str, str]) -> ServiceConfig:
    entry = Path(path or e.get(ENV_CONFIG) or DEFAULT_CONFIG).expanduser().resolve()
    tree = read_yaml(entry)
    controllers = tree.get("controllers")
    names = [f"controllers.{k}" for k in controllers] if isinstance(controllers, Mapping) else []
    for key in (*_PATH_KEYS, *names):          # the file's relative paths: against its folder
        value = _get(tree, key)
        if isinstance(value, str):
            tree = _apply(tree, Override(key, value, str(entry)), entry.parent)
    cfg = _build_all(tree, str(entry), origin_of={})
    layered = [*env_overrides(e), *overrides]
    if not layered:
        return cfg
    for ov in layered:
        tree = _apply(tree, ov, Path.cwd())
    return _build_all(tree, str(entry), origin_of={ov.key: ov.origin for ov in layered})


def _build_all(tree: Mapping[str, Any], source: str, origin_of: Mapping[str, str]) -> ServiceConfig:
    try:
        return _build_tree(tree, source)
    except ConfigError as exc:
        for key, origin in origin_of.items():  # name the variable or option that brought the value
            # ... the value itself or one inside it, or the mapping it created (a.b.c=1 where a.b
            # is not a key: the error is on a.b)
            if exc.source == source and (exc.key == key or exc.key.startswith((key + ".", key + "["))
                                         or key.startswith(exc.key + ".")):
                raise ConfigError(origin, exc.key, exc.value, exc.allowed) from exc
        raise


def _build_tree(tree: Mapping[str, Any], source: str) -> ServiceConfig:
    from daemon.loop import LoopConfig
    from daemon.safety import SafetyConfig

    sections = {k: tree.get(k) for k in _SECTIONS}
    rest = {k: v for k, v in tree.items() if k not in sections}
    allowed = sorted([*(f.name for f in dataclasses.fields(_EntryFile)), *_SECTIONS, "controller_override"])
    unknown = sorted((k for k in rest if k not in allowed), key=str)
    if unknown:                                # checked here: _EntryFile alone knows only part of them
        raise ConfigError(source, str(unknown[0]), rest[unknown[0]], f"unknown key; allowed keys: {', '.join(allowed)}")
    override: Any = {}
    if isinstance(rest.get("driver"), Mapping) and "override" in rest["driver"]:
        rest["driver"] = dict(rest["driver"])
        override = rest["driver"].pop("override")
        if not isinstance(override, Mapping):
            raise ConfigError(source, "driver.override", override, "a mapping of driver options")
    controller_override = rest.pop("controller_override", None) or {}
    if not isinstance(controller_override, Mapping):
        raise ConfigError(source, "controller_override", controller_override,
                          "a mapping of controller name -> settings merged over its file")
    head = build(_EntryFile, rest, source=source)
    loop = build(LoopConfig, sections["loop"], source=source, key="loop")
    safety = build(SafetyConfig, sections["safety"], source=source, key="safety")
    service = build(ServiceSection, sections["service"], source=source, key="service")
    arm = build(ArmConfig, read_yaml(head.arm), source=head.arm)
    if head.motor_direction is not None:    # the deployment's wiring over the arm file's default
        arm = dataclasses.replace(arm, motors=Motors(head.motor_direction))
    driver_options = _driver_options(head.driver, arm, source, override)
    controllers = _controllers(head.controllers, source, controller_override)
    sources = {"entry": source, "arm": head.arm,
               "motor_direction": source if head.motor_direction is not None else head.arm,
               "driver_options": head.driver.options or "<defaults>",
               **{f"controllers.{k}": v for k, v in head.controllers.items()},
               **({"controller_override": source} if controller_override else {})}
    return ServiceConfig(arm, head.driver.name, driver_options, controllers, loop, safety, service, sources)


#: The entry file's sections built by their own layers (daemon.loop, daemon.safety, this module).
_SECTIONS = ("loop", "safety", "service")


def _driver_options(ref: DriverRef, arm: ArmConfig, source: str, override: Mapping[str, Any]) -> dict[str, Any]:
    """The driver's options file with the entry file's ``driver.override`` merged over it, each
    checked by building the (unopened) driver, so an error names the file it is in."""
    from drivers.registry import DRIVERS

    if ref.name not in DRIVERS:
        raise ConfigError(source, "driver.name", ref.name, f"one of the registered drivers: {', '.join(DRIVERS)}")
    options = read_yaml(ref.options) if ref.options else {}
    _check_driver(ref.name, arm, options, ref.options or source, "", source)
    if not override:
        return options
    merged = _merge(options, override)
    _check_driver(ref.name, arm, merged, source, "driver.override", source)
    return merged


def _check_driver(name: str, arm: ArmConfig, options: Mapping[str, Any], where: str, prefix: str,
                  entry: str) -> None:
    from drivers.registry import create_driver

    try:
        create_driver(name, arm, options).close()    # construction does no I/O (drivers/base.py)
    except ConfigError as exc:
        raise ConfigError(where, ".".join(p for p in (prefix, exc.key) if p), exc.value, exc.allowed) from exc
    except ImportError as exc:
        raise ConfigError(entry, "driver.name", name, f"the driver cannot be imported: {exc}") from exc
    except ValueError as exc:
        raise ConfigError(where, prefix, dict(options), str(exc)) from exc


def _controllers(files: Mapping[str, str], source: str,
                 override: Mapping[str, Any] | None = None) -> "ControllersConfig":
    """Each controller's file, built, with the entry file's ``controller_override.<name>`` merged
    over it (the way ``driver.override`` is over the driver's options file): an error in a file
    names the file, an error the override brought names the entry file and the override's key."""
    from controller.factory import ControllersConfig

    hints = get_type_hints(ControllersConfig)
    known = [f.name for f in dataclasses.fields(ControllersConfig)]
    override = override or {}
    for name, settings in override.items():
        if name not in known:
            raise ConfigError(source, f"controller_override.{name}", settings, f"a controller name: {', '.join(known)}")
        if not isinstance(settings, Mapping):
            raise ConfigError(source, f"controller_override.{name}", settings,
                              f"a mapping of {name} settings (the keys of its file)")
    parts = {}
    for name, file in files.items():
        if name not in known:
            raise ConfigError(source, f"controllers.{name}", file, f"a controller name: {', '.join(known)}")
        content = read_yaml(file)
        parts[name] = build(hints[name], content, source=file)
        if name in override:
            parts[name] = _overridden(hints[name], _merge(content, override[name]), name, source)
    for name in override.keys() - files.keys():      # no file: the override over the defaults
        parts[name] = _overridden(hints[name], dict(override[name]), name, source)
    return ControllersConfig(**parts)


def _overridden(cls: Any, content: Mapping[str, Any], name: str, source: str) -> Any:
    try:
        return build(cls, content, source=source)
    except ConfigError as exc:
        raise ConfigError(source, ".".join(p for p in (f"controller_override.{name}", exc.key) if p),
                          exc.value, exc.allowed) from exc


# --------------------------------------------------------------------------- trajectories

def shipped_trajectories() -> list[str]:
    """Names of the trajectories shipped in ``config/trajectories``."""
    return sorted(p.stem for p in shipped("trajectories").glob("*.yaml"))


def is_trajectory_name(text: str) -> bool:
    """True for a shipped-style name (``"paper"``), False for a file path (a "/" or a .yaml ending)."""
    return not ("/" in text or text.endswith((".yaml", ".yml")))


def shipped_trajectory_path(name: str, *, otherwise: str = "a path to a YAML file") -> Path:
    """The file of the shipped trajectory ``name``; never a path the caller chose.

    Raises:
        ConfigError: ``name`` is not one of :func:`shipped_trajectories` (the message lists them,
            then ``otherwise``: what else the caller accepts).
    """
    names = shipped_trajectories()
    if name not in names:
        raise ConfigError("<trajectory>", "name", name, f"a shipped trajectory ({', '.join(names)}) or {otherwise}")
    return shipped(f"trajectories/{name}.yaml")


def trajectory_path(name_or_path: str | Path) -> Path:
    """A shipped name (``"paper"``) or a file path, as a path.  Raises ConfigError for an unknown name."""
    text = str(name_or_path)
    if not is_trajectory_name(text):
        return Path(text).expanduser()
    return shipped_trajectory_path(text)


def load_trajectory(name_or_path: str | Path, geometry: Geometry | None = None, *,
                    arm: ArmConfig | None = None) -> "Trajectory":
    """Read a trajectory file; with ``arm`` also validate every sample against its limits.

    Raises:
        ConfigError: the file is missing or malformed (naming the file and the key).
        TrajectoryLimitError: (with ``arm``) a sample breaks a limit: segment, joint, time, limit.
    """
    path = trajectory_path(name_or_path)
    try:
        return trajectory_from_mapping(read_yaml(path), source=str(path),
                                       geometry=geometry or (arm.geometry if arm else None), arm=arm)
    except ConfigError as exc:
        raise located(exc) from exc


def trajectory_from_mapping(data: Any, *, source: str = "<trajectory>", geometry: Geometry | None = None,
                            arm: ArmConfig | None = None) -> "Trajectory":
    """A trajectory from a parsed mapping (the ``run`` command's argument); validated when ``arm`` is given."""
    from controller.trajectory import from_mapping, validate

    traj = from_mapping(data, source=source, geometry=geometry or (arm.geometry if arm else None))
    if arm is not None:
        validate(traj, arm)
    return traj
