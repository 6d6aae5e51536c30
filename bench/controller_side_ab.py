"""Per-call times of the controller side of one 1 kHz tracking cycle; with ``--against DIR``, this
tree against another checkout, timed in alternating subprocesses of one run, with the ratio
this/other.  Prints JSON.

    nice -n 19 .venv/bin/python bench/controller_side_ab.py [--against DIR] [--rounds 8] [--steps 3000]

What is timed is what ``daemon.activity.Activity._running_law`` calls per cycle while DHP tracks
the paper trajectory: ``Trajectory.duration_s``, ``load_active``, ``sample`` (on the pickled
trajectory, as the loop process has it) and ``DHPController.step`` at h = 1 ms with a hand-over
offset in force (the service's DHP config, seed 0), on measurements 2 mrad / 10 mrad/s off the
reference.  ``cycle`` is their sum per cycle, with the Reference built as the loop does.

Why alternate: on a shared host the speed drifts by 3x between hours, so only ratios measured
in the same run mean anything.  Each round runs both trees once, in turns; a tree's figure is
the median over rounds of its per-round medians, and ``ratio`` is the median of the per-round
ratios (``ratio_range`` their spread).
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
H_S = 0.001
KEYS = ("duration_s", "load_active", "sample", "dhp_step", "cycle")


def child(steps: int) -> dict[str, float]:
    """Per-call medians [us] in the tree that is the working directory (run as a subprocess)."""
    sys.path.insert(0, os.getcwd())
    import numpy as np

    from config.loader import load_service_config, load_trajectory
    from controller.base import Reference
    from controller.dhp import DHPController
    from controller.plant_model import nominal_params

    service = load_service_config()
    traj = pickle.loads(pickle.dumps(load_trajectory("paper", arm=service.arm)))
    rng = np.random.default_rng(0)
    times = [2.0 + k * H_S for k in range(steps)]
    refs = [traj.sample(t) for t in times]
    meas = [(r[0] + rng.normal(0, 0.002, 3), r[1] + rng.normal(0, 0.01, 3)) for r in refs]
    ctrl = DHPController(service.controllers.dhp, nominal_params(), seed=0)
    ctrl.hand_over(np.array([0.01, 0.3, 0.1]), 0.5)
    pc = time.perf_counter
    spans: dict[str, list[float]] = {k: [] for k in KEYS}
    for k, t in enumerate(times):
        q, qd = meas[k]
        a = pc()
        traj.duration_s
        b = pc()
        traj.load_active(t)
        c = pc()
        q_d, qd_d, qdd_d = traj.sample(t)
        d = pc()
        ref = Reference(q_d, qd_d, qdd_d)
        e = pc()
        ctrl.step(q, qd, ref, H_S)
        f = pc()
        for key, span in zip(KEYS, (b - a, c - b, d - c, f - e, f - a)):
            spans[key].append(span)
    skip = steps // 10                       # the first cycles warm the caches
    return {k: statistics.median(v[skip:]) * 1e6 for k, v in spans.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", type=Path, metavar="DIR", help="another checkout of this project to compare with")
    parser.add_argument("--rounds", type=int, default=8, help="rounds of one run per tree (>= 1)")
    parser.add_argument("--steps", type=int, default=3000, help="timed cycles per run (>= 100)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.steps < 100 or args.rounds < 1:
        parser.error("--steps must be at least 100 and --rounds at least 1")
    if args.child or args.against is None:
        figures = {k: round(v, 2) for k, v in child(args.steps).items()}
        print(json.dumps(figures if args.child else {"bench": "controller_side_ab", "steps": args.steps,
                                                     "per_call_p50_us": figures}, indent=None if args.child else 2))
        return 0
    if not (args.against / "controller" / "dhp.py").is_file():
        parser.error(f"--against {args.against}: not a checkout of this project (no controller/dhp.py)")
    trees = {"this": HERE, "other": args.against.resolve()}
    runs: dict[str, list[dict[str, float]]] = {"this": [], "other": []}
    for r in range(args.rounds):
        for name in (("other", "this") if r % 2 == 0 else ("this", "other")):
            out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", "--steps", str(args.steps)],
                                 cwd=trees[name], capture_output=True, text=True, check=True).stdout
            runs[name].append(json.loads(out.strip().splitlines()[-1]))
    report: dict[str, object] = {"bench": "controller_side_ab", "this": str(HERE), "other": str(trees["other"]),
                                 "rounds": args.rounds,
                                 "steps": args.steps, "load_average_1min": round(os.getloadavg()[0], 2)}
    for key in KEYS:
        ratios = [a[key] / b[key] for a, b in zip(runs["this"], runs["other"])]
        report[key] = {"this_us": round(statistics.median(x[key] for x in runs["this"]), 2),
                       "other_us": round(statistics.median(x[key] for x in runs["other"]), 2),
                       "ratio": round(statistics.median(ratios), 3),
                       "ratio_range": [round(min(ratios), 3), round(max(ratios), 3)]}
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
