"""A sweep spec (YAML): which settings to vary, over which seeds; checked whole before anything runs.

::

    format: 1
    description: MNN learning rate F, the stability sweep of docs/controllers.md
    scenario: paper                # a shipped trajectory, or a file (relative to this spec)
    config: null                   # a deployment file (default: the shipped loopback one)
    seeds: 0-4                     # N, "A-B", "0,3,7" or a list
    base: {controller: mnn}        # settings every point shares
    grid:                          # every combination of these values ...
      controllers.mnn.learning_rate_output: [4, 8, 12, 16, 20, 25, 30, 35, 40]
    points:                        # ... times each of these (optional; a list of settings)
      - {realism: false}
      - {realism: true}

A point is ``base`` + one ``points`` entry + one grid combination + one seed.  The keys a point
may set (docs/controllers.md "Sweeps"):

- ``controller``: ``pd``, ``mnn`` or ``dhp`` (default ``dhp``); ``realism``: true / false;
- ``plant``: the simulated arm's plant, a name of ``controller.plants.PLANT_NAMES`` (default: the
  deployment's loopback ``sim.plant``, else nominal); the controllers keep their model;
- ``controllers.<name>.<key>...``: any key of ``config/controllers/<name>.yaml``;
- ``loop.<key>``: any key of the deployment's ``loop`` section except ``seed`` (use ``seeds``).

Every point's settings are merged over the deployment's configuration and built with
:func:`config.schema.build`, so an unknown key, a wrong type or a value outside its documented
range is a :class:`~config.schema.ConfigError` naming the spec file, the point and the key,
before the first point runs.
"""
from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from config.files import read_yaml
from config.schema import ConfigError, build, merge, to_plain

#: Setting keys that are not config-file keys; every other key starts with one of SECTIONS.
PLAIN_KEYS = ("controller", "realism", "plant")
SECTIONS = ("controllers.", "loop.")
TOP_KEYS = ("format", "description", "scenario", "config", "seeds", "base", "grid", "points")
#: The most points one spec may expand to (each is a whole scenario run).
MAX_POINTS = 100_000
DEFAULT_CONTROLLER = "dhp"


@dataclass(frozen=True)
class Point:
    """One run of a sweep: its settings (as written in the spec, plus ``seed``) and its configs.

    Attributes:
        settings: key -> value, the point's own description (``controller``, ``realism``,
            ``seed`` and every swept key), JSON-serialisable.
        point_id: a digest of everything the run depends on (trajectory, arm, configs, seed):
            the same point in a resumed sweep.
        controller, seed, realism: what run_scenario needs beside the configs.
        controllers, loop: the built config objects (ControllersConfig, LoopConfig).
        plant: the simulated arm's plant (controller.plants.PlantOptions).
    """

    settings: dict[str, Any]
    point_id: str
    controller: str
    seed: int
    realism: bool
    controllers: Any
    loop: Any
    plant: Any = None


@dataclass(frozen=True)
class SweepSpec:
    """A spec read and checked: its points in order, the swept keys, where it came from."""

    source: str
    description: str
    scenario: str
    trajectory: Mapping[str, Any]
    arm: Any
    points: tuple[Point, ...]
    swept_keys: tuple[str, ...]
    setting_keys: tuple[str, ...] = field(default=())


def load_spec(path: str | Path) -> SweepSpec:
    """Read ``path`` and expand and check every point.

    Raises:
        ConfigError: the file, the trajectory or the deployment cannot be read, or any key or
            value of any point is unknown, of the wrong type or out of range (naming the point).
    """
    p = Path(path)
    return parse_spec(read_yaml(p), source=str(p), base_dir=p.resolve().parent)


def parse_spec(data: Any, *, source: str = "<sweep spec>", base_dir: Path | None = None) -> SweepSpec:
    """A spec from parsed YAML; see :func:`load_spec`."""
    from config.loader import load_service_config, load_trajectory, trajectory_path

    if not isinstance(data, Mapping):
        raise ConfigError(source, "", data, "a mapping with the keys " + ", ".join(TOP_KEYS))
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        raise ConfigError(source, str(unknown[0]), data[unknown[0]], "unknown key; allowed keys: " + ", ".join(TOP_KEYS))
    if data.get("format", 1) != 1:
        raise ConfigError(source, "format", data.get("format"), "1 (the only spec format)")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigError(source, "description", description, "a string")
    base_dir = base_dir or Path.cwd()
    scenario = data.get("scenario", "paper")
    if not isinstance(scenario, str) or not scenario:
        raise ConfigError(source, "scenario", scenario, "a shipped trajectory name or a YAML file")
    config_file = data.get("config")
    if config_file is not None and not isinstance(config_file, str):
        raise ConfigError(source, "config", config_file, "a deployment file (or null for the loopback one)")
    cfg = load_service_config(_relative(config_file, base_dir) if config_file else None)
    traj_path = trajectory_path(_relative(scenario, base_dir) if not _is_name(scenario) else scenario)
    load_trajectory(traj_path, arm=cfg.arm)           # the trajectory is checked once, here
    trajectory = read_yaml(traj_path)
    seeds = _seeds(data.get("seeds", [0]), source)
    base = _settings(data.get("base") or {}, source, "base")
    grid = data.get("grid") or {}
    if not isinstance(grid, Mapping):
        raise ConfigError(source, "grid", grid, "a mapping of setting key -> list of values")
    grid_lists: list[tuple[str, list[Any]]] = []
    for key, values in grid.items():
        _settings({key: values}, source, "grid")                  # the key's name; its values in _point
        if not isinstance(values, list) or not values:
            raise ConfigError(source, f"grid.{key}", values, "a non-empty list of values")
        grid_lists.append((str(key), values))
    entries = data.get("points") or [{}]
    if not isinstance(entries, list) or not all(isinstance(e, Mapping) for e in entries):
        raise ConfigError(source, "points", entries, "a list of mappings of settings")
    entries = [_settings(e, source, f"points[{i}]") for i, e in enumerate(entries)]
    count = len(entries) * len(seeds) * _product([len(v) for _, v in grid_lists])
    if count > MAX_POINTS:
        raise ConfigError(source, "grid", None, f"{count} points; at most {MAX_POINTS} in one spec")
    plain_controllers = to_plain(cfg.controllers)
    plain_loop = to_plain(cfg.loop)
    points: list[Point] = []
    seen: set[str] = set()
    for e_index, entry in enumerate(entries):
        for combo in itertools.product(*[[(k, v) for v in values] for k, values in grid_lists]):
            for seed in seeds:
                settings = {**base, **entry, **dict(combo)}
                where = f"{source} (point {len(points) + 1}: {_short(settings)}, seed {seed})"
                point = _point(settings, seed, trajectory, plain_controllers, plain_loop, cfg, where)
                if point.point_id in seen:
                    raise ConfigError(source, "points", _short(settings), f"point {len(points) + 1} repeats an "
                                      "earlier one (same settings and seed)")
                seen.add(point.point_id)
                points.append(point)
    varied = []
    keys = sorted({k for pt in points for k in pt.settings if k != "seed"}, key=_key_order)
    for key in keys:
        values = {json.dumps(pt.settings.get(key), sort_keys=True) for pt in points}
        if len(values) > 1:
            varied.append(key)
    return SweepSpec(source, description, scenario, trajectory, cfg.arm, tuple(points), tuple(varied),
                     tuple(keys) + ("seed",))


def _key_order(key: str) -> tuple[int, str]:
    return (PLAIN_KEYS.index(key) if key in PLAIN_KEYS else len(PLAIN_KEYS), key)


def _is_name(text: str) -> bool:
    from config.loader import is_trajectory_name

    return is_trajectory_name(text)


def _relative(path: str, base_dir: Path) -> str:
    p = Path(path).expanduser()
    return str(p if p.is_absolute() else base_dir / p)


def _product(sizes: Sequence[int]) -> int:
    n = 1
    for s in sizes:
        n *= s
    return n


def _short(settings: Mapping[str, Any]) -> str:
    text = ", ".join(f"{k}={v}" for k, v in settings.items())
    return text if len(text) <= 100 else text[:97] + "..."


def _seeds(value: Any, source: str) -> list[int]:
    from research.compare import CompareUsageError, parse_seeds

    if isinstance(value, bool):
        raise ConfigError(source, "seeds", value, "N, 'A-B', 'A,B,C' or a list of whole numbers >= 0")
    if isinstance(value, int):
        value = [value]
    if isinstance(value, str):
        try:
            return list(parse_seeds(value))
        except CompareUsageError as exc:
            raise ConfigError(source, "seeds", value, str(exc).replace("--seeds", "seeds")) from None
    if (not isinstance(value, list) or not value
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)):
        raise ConfigError(source, "seeds", value, "N, 'A-B', 'A,B,C' or a non-empty list of whole numbers >= 0")
    if len(set(value)) != len(value):
        raise ConfigError(source, "seeds", value, "each seed once")
    return list(value)


def _settings(value: Any, source: str, key: str) -> dict[str, Any]:
    """A mapping of setting keys; the keys' names are checked here, their values in _point."""
    if not isinstance(value, Mapping):
        raise ConfigError(source, key, value, "a mapping of setting key -> value")
    out = {}
    for k, v in value.items():
        if not isinstance(k, str) or not (k in PLAIN_KEYS or k.startswith(SECTIONS)):
            raise ConfigError(source, f"{key}.{k}", v, "a setting key: controller, realism, plant, "
                              "controllers.<pd|mnn|dhp|hold>.<key> or loop.<key> (docs/controllers.md, Sweeps)")
        if k == "loop.seed":
            raise ConfigError(source, f"{key}.{k}", v, "not a swept key: give the seeds under 'seeds'")
        out[k] = v
    return out


def _nest(flat: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """``{"controllers.dhp.l_max": 3}`` with prefix "controllers." -> ``{"dhp": {"l_max": 3}}``."""
    tree: dict[str, Any] = {}
    for key, value in flat.items():
        if not key.startswith(prefix):
            continue
        parts = key[len(prefix):].split(".")
        node = tree
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                nxt = node[part] = {}
            node = nxt
        node[parts[-1]] = value
    return tree


def _point(settings: dict[str, Any], seed: int, trajectory: Mapping[str, Any], plain_controllers: Mapping[str, Any],
           plain_loop: Mapping[str, Any], cfg: Any, where: str) -> Point:
    from controller.factory import CONTROLLER_NAMES, ControllersConfig
    from daemon.loop import LoopConfig

    controller = settings.get("controller", DEFAULT_CONTROLLER)
    if controller not in CONTROLLER_NAMES:
        raise ConfigError(where, "controller", controller, f"one of {', '.join(CONTROLLER_NAMES)}")
    realism = settings.get("realism", False)
    if not isinstance(realism, bool):
        raise ConfigError(where, "realism", realism, "true or false")
    from controller.plants import PLANT_NAMES
    from daemon.simulate import deployment_plant

    plant_name = settings.get("plant")
    if plant_name is not None and plant_name not in PLANT_NAMES:
        raise ConfigError(where, "plant", plant_name, f"one of {', '.join(PLANT_NAMES)}")
    plant = deployment_plant(cfg.driver, cfg.driver_options, plant_name)
    controllers = build(ControllersConfig, merge(plain_controllers, _nest(settings, "controllers.")), source=where,
                        key="controllers")
    loop = replace(build(LoopConfig, merge(plain_loop, _nest(settings, "loop.")), source=where, key="loop"), seed=seed)
    described = {"controller": controller, "realism": realism, "plant": plant.name, **settings, "seed": seed}
    # The digest covers what the run depends on, not how the spec spelled it: the trajectory's
    # content, the arm, and the complete configs.  A resumed sweep whose trajectory or shipped
    # defaults changed reruns its points instead of keeping rows that no longer apply.
    effective = {"trajectory": trajectory, "arm": to_plain(cfg.arm), "controller": controller, "seed": seed,
                 "realism": realism, "plant": to_plain(plant), "controllers": to_plain(controllers),
                 "loop": to_plain(loop)}
    digest = hashlib.sha1(json.dumps(effective, sort_keys=True, default=str).encode()).hexdigest()[:16]
    return Point(described, digest, controller, seed, realism, controllers, loop, plant)
