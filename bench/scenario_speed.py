"""Speed of the offline scenario (``daemon.simulate.run_scenario``: the daemon's one loop on the
simulated clock with the loopback driver) as a multiple of real time.  Prints one JSON object.

    .venv/bin/python bench/scenario_speed.py [--runs 3] [--controllers pd mnn dhp] [--realism]

For each controller: the wall time of the whole scenario (median of ``--runs`` runs), the
simulated time, their ratio ``x_real_time`` (target >= 100), the same ratio by the process CPU
clock (``x_real_time_cpu``: what the wall figure would be on a quiet machine; the machine is
shared), and one extra instrumented run that splits the cycle into

- ``plant``: ``SimArm.advance_to`` (RK4 integration, device rules),
- ``controller``: ``Activity.law`` (reference sampling and the control law: hold or tracking),
- ``loop``: everything else (driver I/O mapping, checks, limits, status snapshot, telemetry).

The split run is timed separately because its wrappers cost a little; its shares, not its
total, are the figures to read.  ``load_average_1min`` says how busy the machine was.

``--against DIR`` (another checkout of this project, e.g. ``git worktree add /tmp/old <commit>``)
instead times both trees alternately, ``--runs`` rounds, each run in a fresh subprocess with that
tree first on ``sys.path``, and prints each tree's median and the ratio this / DIR per
controller: on a shared machine whose speed drifts over minutes, the ratio is the figure that
holds.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from config.loader import load_service_config, load_trajectory  # noqa: E402
from controller.factory import CONTROLLER_NAMES  # noqa: E402
from daemon.activity import Activity  # noqa: E402
from daemon.simulate import run_scenario  # noqa: E402
from drivers.sim_arm import SimArm  # noqa: E402


class _Stopwatch:
    """Accumulated perf_counter time of the wrapped callables (not re-entrant: neither target is)."""

    def __init__(self) -> None:
        self.total_s = 0.0

    def wrap(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.total_s += time.perf_counter() - t0
        return timed


def _split(run: Callable[[], Any]) -> dict[str, float]:
    """Per-cycle microseconds of plant, controller and the rest, from one instrumented run."""
    plant, law = _Stopwatch(), _Stopwatch()
    orig_advance, orig_law = SimArm.advance_to, Activity.law
    SimArm.advance_to = plant.wrap(orig_advance)  # type: ignore[method-assign]
    Activity.law = law.wrap(orig_law)  # type: ignore[method-assign]
    try:
        r = run()
    finally:
        SimArm.advance_to = orig_advance  # type: ignore[method-assign]
        Activity.law = orig_law  # type: ignore[method-assign]
    per_cycle = 1e6 / r.steps
    total = r.wall_s * per_cycle
    return {"cycle_us": round(total, 1), "plant_us": round(plant.total_s * per_cycle, 1),
            "controller_us": round(law.total_s * per_cycle, 1),
            "loop_us": round(total - (plant.total_s + law.total_s) * per_cycle, 1)}


def measure(controller: str, realism: bool, runs: int) -> dict[str, Any]:
    cfg = load_service_config()
    traj = load_trajectory("paper", arm=cfg.arm)

    def run() -> Any:
        return run_scenario(traj, controller, arm=cfg.arm, controllers=cfg.controllers, seed=0, realism=realism)

    walls, cpus = [], []
    for _ in range(runs):
        c0 = time.process_time()
        r = run()
        cpus.append(time.process_time() - c0)
        walls.append(r.wall_s)
    wall, cpu = statistics.median(walls), statistics.median(cpus)
    return {"controller": controller, "realism": realism, "steps": r.steps, "sim_time_s": round(r.sim_time_s, 3),
            "wall_s_median": round(wall, 4), "wall_s_runs": [round(w, 4) for w in walls],
            "x_real_time": round(r.sim_time_s / wall, 1), "cpu_s_median": round(cpu, 4),
            "x_real_time_cpu": round(r.sim_time_s / cpu, 1), "per_cycle_split": _split(run)}


#: One timed run of one controller, printed as JSON (used by --against; the same calls as measure()).
_ONE_RUN = """
import json, sys
from config.loader import load_service_config, load_trajectory
from daemon.simulate import run_scenario
cfg = load_service_config()
traj = load_trajectory("paper", arm=cfg.arm)
r = run_scenario(traj, sys.argv[1], arm=cfg.arm, controllers=cfg.controllers, seed=0, realism=sys.argv[2] == "1")
print(json.dumps({"x": r.sim_time_s / r.wall_s}))
"""


def compare(root_b: Path, controllers: list[str], realism: bool, rounds: int) -> dict[str, Any]:
    """x real time of this tree and of ``root_b``, run alternately; medians and their ratio.

    Raises:
        RuntimeError: a run failed (its stderr's tail is in the message).
    """
    root_a = Path(__file__).resolve().parents[1]
    runs: dict[str, dict[str, list[float]]] = {"this": {c: [] for c in controllers}, "against": {c: [] for c in controllers}}
    for _ in range(rounds):
        for label, root in (("this", root_a), ("against", root_b)):
            for c in controllers:
                env = {**os.environ, "PYTHONPATH": str(root)}
                proc = subprocess.run([sys.executable, "-c", _ONE_RUN, c, "1" if realism else "0"], cwd=root, env=env,
                                      capture_output=True, text=True, timeout=600)
                if proc.returncode != 0:
                    raise RuntimeError(f"{label} ({root}) {c}: {proc.stderr.strip()[-500:]}")
                runs[label][c].append(json.loads(proc.stdout.strip().splitlines()[-1])["x"])
    out: dict[str, Any] = {}
    for c in controllers:
        a, b = statistics.median(runs["this"][c]), statistics.median(runs["against"][c])
        out[c] = {"this_x_real_time": round(a, 1), "against_x_real_time": round(b, 1), "ratio": round(a / b, 2)}
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="timed runs per controller (median), >= 1")
    parser.add_argument("--controllers", nargs="+", default=list(CONTROLLER_NAMES), choices=CONTROLLER_NAMES)
    parser.add_argument("--realism", action="store_true", help="the scenario's realism=True settings")
    parser.add_argument("--against", type=Path, metavar="DIR",
                        help="another checkout: time both alternately and print the ratio")
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error("--runs must be at least 1")
    if args.against is not None:
        if not (args.against / "daemon" / "simulate.py").is_file():
            parser.error(f"--against {args.against}: not a checkout of this project (no daemon/simulate.py)")
        try:
            ratios = compare(args.against.resolve(), args.controllers, args.realism, args.runs)
        except RuntimeError as exc:
            print(f"scenario_speed: {exc}", file=sys.stderr)
            return 1
        print(json.dumps({"bench": "scenario_speed", "against": str(args.against), "rounds": args.runs,
                          "realism": args.realism, "results": ratios,
                          "load_average_1min": round(os.getloadavg()[0], 2)}, indent=2))
        return 0
    results = [measure(c, args.realism, args.runs) for c in args.controllers]
    print(json.dumps({"bench": "scenario_speed", "target_x_real_time": 100, "results": results,
                      "load_average_1min": round(os.getloadavg()[0], 2)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
