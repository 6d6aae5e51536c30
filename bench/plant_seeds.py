"""Each controller's quality indices over seeds, on the nominal plant, with ``--realism`` and on the
plants that are not the model (controller/plants.py).  Prints one JSON object.

    .venv/bin/python bench/plant_seeds.py [--seeds 0-9] [--controllers pd mnn dhp]
        [--settings nominal realism h1 rigid-body] [--jobs 2] [--set dhp.n_neurons=12 ...]
        [--profile config/controllers/model-error]
    .venv/bin/python bench/plant_seeds.py --fit

Every run is ``daemon.simulate.run_scenario`` on the article's scenario (the daemon's own loop on
the simulated clock).  Per setting and controller: the median, min and max over the seeds of each
index per joint (e_max, e_rmse [rad], s_max, s_rmse [rad/s]), the error at the first trajectory
sample (max over seeds, per joint [rad]), and, for DHP, per seed whether every index is at or
below Table 1's DHP value.  ``--set KEY=VALUE`` overrides a controller setting for every run
(a YAML value; e.g. ``dhp.n_neurons=12``), to measure a variant over the same seeds;
``--profile DIR`` takes the controller files found in DIR in place of the shipped ones.

``--fit`` prints instead the least-squares fit of the rigid-body arm's drive constants to the
article's H2 model (docs/plant-model.md): the numbers ``config/drivers/loopback.yaml`` ships.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

SETTINGS = ("nominal", "realism", "h1", "rigid-body")
PROFILE_CONTROLLERS = ("pd", "mnn", "dhp", "hold")
MAX_SEEDS = 10_000          # a larger sweep is a mistyped range (and its job list would not fit in memory)
INDICES = ("e_max", "e_rmse", "s_max", "s_rmse")


def parse_seeds(text: str) -> list[int]:
    """``0-9`` or ``0,3,5``: distinct seeds >= 0, at most :data:`MAX_SEEDS` of them.

    Raises:
        argparse.ArgumentTypeError: naming the text and what is accepted.
    """
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-", 1))
            count = hi - lo + 1
            seeds = list(range(lo, hi + 1)) if 0 < count <= MAX_SEEDS else []
        else:
            seeds = [int(v) for v in text.split(",")]
    except ValueError:
        seeds = []
    if not seeds or min(seeds) < 0 or len(seeds) > MAX_SEEDS or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a range such as 0-9 or a list such as 0,3,5 "
                                         f"of distinct seeds >= 0, at most {MAX_SEEDS} of them")
    return seeds


def controllers_with(overrides: list[str], profile: str | None = None) -> Any:
    """The shipped controllers' settings, or those of the folder ``profile`` (its pd.yaml, mnn.yaml,
    dhp.yaml, hold.yaml in place of the shipped files, e.g. config/controllers/model-error), with
    ``KEY=VALUE`` overrides merged in.

    Raises:
        ConfigError: a profile folder without any controller file, an item that is not KEY=VALUE,
            or a key or value the controllers' schema refuses (the message names the key, the
            value and what is allowed).
    """
    from config.loader import Override, load_service_config, parse_set_option
    from config.schema import ConfigError

    files: list[Override] = []
    if profile is not None:
        folder = Path(profile).resolve()
        stray = sorted(p.name for p in folder.glob("*") if p.suffix in (".yaml", ".yml") and p.is_file()
                       and p.name not in {f"{n}.yaml" for n in PROFILE_CONTROLLERS})
        if stray:      # a dhp.yml or a typo would silently leave the shipped controller in force
            raise ConfigError("command line", "--profile", profile,
                              f"only {', '.join(f'{n}.yaml' for n in PROFILE_CONTROLLERS)} in the folder; "
                              f"it also holds {', '.join(stray)}")
        files = [Override(f"controllers.{name}", str(folder / f"{name}.yaml"), f"--profile {profile}")
                 for name in PROFILE_CONTROLLERS if (folder / f"{name}.yaml").is_file()]
        if not files:
            raise ConfigError("command line", "--profile", profile,
                              f"a folder holding one or more of {', '.join(f'{n}.yaml' for n in PROFILE_CONTROLLERS)} "
                              f"(looked in {folder})")
    # dhp.n_neurons=16 is the deployment's controller_override.dhp.n_neurons: the loader merges it
    # over the controller's file and names an unknown key or a bad value at any depth.
    settings = [parse_set_option(item) for item in overrides]
    return load_service_config(None, overrides=files + [
        Override(f"controller_override.{ov.key}", ov.value, f"plant_seeds --set {ov.key}") for ov in settings]).controllers


def one_run(job: tuple[str, str, int, Any]) -> dict[str, Any]:
    """One scenario: (setting, controller, seed, the ControllersConfig that main checked) -> indices
    and first-sample error."""
    from config.loader import load_service_config, load_trajectory
    from daemon.simulate import ScenarioError, run_scenario
    from daemon.telemetry import PHASE_TRAJECTORY

    setting, controller, seed, controllers = job
    cfg = load_service_config(None)
    traj = load_trajectory("paper", arm=cfg.arm)
    realism = setting == "realism"
    plant = None if setting in ("nominal", "realism") else setting
    try:
        result = run_scenario(traj, controller, arm=cfg.arm, controllers=controllers, seed=seed,
                              realism=realism, plant=plant)
    except ScenarioError as exc:          # a refused or failed run is a result too
        return {"setting": setting, "controller": controller, "seed": seed, "error": str(exc)}
    sel = result.data["phase"] == PHASE_TRAJECTORY
    ix = result.indices.as_dict()
    return {"setting": setting, "controller": controller, "seed": seed,
            "indices": {k: [float(v) for v in ix[k]] for k in INDICES},
            "e_first_rad": [float(v) for v in result.data["e"][sel][0]]}


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Median and range per index and joint, the worst first-sample error, Table 1 checks for DHP."""
    from controller.indices import TABLE1

    out: dict[str, Any] = {}
    for setting in dict.fromkeys(r["setting"] for r in runs):
        out[setting] = {}
        for controller in dict.fromkeys(r["controller"] for r in runs if r["setting"] == setting):
            mine = [r for r in runs if r["setting"] == setting and r["controller"] == controller]
            rs = sorted((r for r in mine if "error" not in r), key=lambda r: r["seed"])
            entry: dict[str, Any] = {"seeds": [r["seed"] for r in rs],
                                     "failed": {str(r["seed"]): r["error"] for r in mine if "error" in r}}
            if not rs:
                out[setting][controller] = entry
                continue
            for k in INDICES:
                per_joint = np.array([r["indices"][k] for r in rs])
                entry[k] = {"median": [float(statistics.median(per_joint[:, j])) for j in range(3)],
                            "min": per_joint.min(axis=0).tolist(), "max": per_joint.max(axis=0).tolist()}
            entry["e_first_abs_max_rad"] = np.abs(np.array([r["e_first_rad"] for r in rs])).max(axis=0).tolist()
            table = TABLE1.get(controller)      # the controller's own column of Table 1
            if table is not None:
                entry["median_e_max_at_or_below_table1"] = [
                    entry["e_max"]["median"][j] <= table.e_max[j] for j in range(3)]
                entry["seeds_all_12_at_or_below_table1"] = [
                    r["seed"] for r in rs
                    if all(r["indices"][k][j] <= getattr(table, k)[j] for k in INDICES for j in range(3))]
            out[setting][controller] = entry
    return out


def fit_rigid_body() -> dict[str, Any]:
    """Drive constants that make the rigid-body arm the size of H2 (see docs/plant-model.md)."""
    from controller import plant_model as pm
    from controller.rigid_body import RigidBodyArm, rigid_body_coefficients

    links = RigidBodyArm(drive_inertia_kg_m2=(0.0, 0.0, 0.0), torque_per_u_n_m=(1.0, 1.0, 1.0))
    rb = rigid_body_coefficients(links)
    h2 = pm.nominal_params()
    poses = [(0.0, a, b) for a in np.linspace(0.3, 0.9, 7) for b in np.linspace(-1.6, -0.8, 7)]
    g_rb = np.concatenate([pm.gravity(rb, q)[1:] for q in poses])
    g_h2 = np.concatenate([pm.gravity(h2, q)[1:] for q in poses])
    k23 = float(g_rb @ g_h2 / (g_rb @ g_rb))                       # u per N m, joints 2 and 3
    m_rb = np.array([pm.mass_matrix(rb, q) for q in poses])
    m_h2 = np.array([pm.mass_matrix(h2, q) for q in poses])
    a = np.stack([m_rb[:, 0, 0], np.ones(len(poses))], axis=1)     # M11_h2 = k1 M11_rb + k1 J1
    k1, k1j1 = np.linalg.lstsq(a, m_h2[:, 0, 0], rcond=None)[0]
    j2 = float(np.mean(m_h2[:, 1, 1] / k23 - m_rb[:, 1, 1]))
    j3 = float(np.mean(m_h2[:, 2, 2] / k23 - m_rb[:, 2, 2]))
    return {"drive_inertia_kg_m2": [float(k1j1 / k1), j2, j3],
            "torque_per_u_n_m": [float(1.0 / k1), 1.0 / k23, 1.0 / k23]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default=parse_seeds("0-9"), type=parse_seeds, help="0-9 or 0,3,5")
    ap.add_argument("--controllers", nargs="+", default=["pd", "mnn", "dhp"], choices=("pd", "mnn", "dhp"))
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=SETTINGS)
    ap.add_argument("--jobs", type=int, default=1, help="worker processes")
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="KEY=VALUE controller override")
    ap.add_argument("--profile", help="a folder of controller files used in place of the shipped ones "
                                      "(e.g. config/controllers/model-error)")
    ap.add_argument("--runs", action="store_true", help="also print every run")
    ap.add_argument("--fit", action="store_true", help="print the rigid-body drive fit instead")
    args = ap.parse_args(argv)
    if args.fit:
        if args.overrides or args.profile:
            ap.error("--fit takes no --set or --profile: it fits the plant, not a controller")
        print(json.dumps(fit_rigid_body()))
        return 0
    if args.jobs < 1:
        ap.error(f"--jobs {args.jobs}: expected 1 or more worker processes")
    from config.schema import ConfigError
    try:   # built once, here: a refusal comes before any run, and every run uses what was checked
        controllers = controllers_with(args.overrides, args.profile)
    except ConfigError as exc:
        print(f"plant_seeds.py: {exc}", file=sys.stderr)
        return 2
    jobs = [(s, c, seed, controllers) for s in args.settings for c in args.controllers for seed in args.seeds]
    if args.jobs > 1:
        with ProcessPoolExecutor(min(args.jobs, len(jobs))) as pool:
            runs = list(pool.map(one_run, jobs))
    else:
        runs = [one_run(j) for j in jobs]
    out: dict[str, Any] = {"profile": args.profile, "overrides": args.overrides, "summary": summarise(runs)}
    if args.runs:
        out["runs"] = runs
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
