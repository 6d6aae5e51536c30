"""Sweep throughput: points per minute on a 2-worker local dask cluster against one process,
the same spec in the same run.  Prints one JSON object.

    .venv/bin/python bench/sweep_throughput.py [--points 24] [--workers 2] [--rounds 1] [--scenario paper]

The spec is ``--points`` points of the scenario (PD, MNN and DHP in turn over as many seeds as
needed).  Each round runs it once in this process (``workers=0``: no dask) and once on the cluster
(``workers=N``), each into a fresh folder, alternately, so both see the same machine load.

- ``points_per_min``: points / wall time of the whole ``run_sweep`` call (the cluster's start
  and stop included: what a user waits for);
- ``steady_points_per_min``: (points - 1) / time from the first finished point to the last (the
  cluster's start-up excluded: what a long sweep approaches);
- ``ratio`` and ``steady_ratio``: cluster / one process (target >= 1.8 on a 2-core machine).

``load_average_1min`` says how busy the machine was; on a shared host the ratio is the figure.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from research.sweep import run_sweep  # noqa: E402
from research.sweep_spec import parse_spec  # noqa: E402


def one(spec, out: Path, workers: int) -> dict:
    stamps: list[float] = []
    t0 = time.perf_counter()
    outcome = run_sweep(spec, out, workers=workers, on_row=lambda row: stamps.append(time.perf_counter()))
    wall = time.perf_counter() - t0
    n = outcome.ran
    steady = (n - 1) / (stamps[-1] - stamps[0]) * 60.0 if n > 1 and stamps[-1] > stamps[0] else None
    return {"wall_s": wall, "points_per_min": n / wall * 60.0, "steady_points_per_min": steady,
            "failed": outcome.failed}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", type=int, default=24)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--scenario", default="paper")
    args = ap.parse_args()
    controllers = ("pd", "mnn", "dhp")
    seeds = -(-args.points // len(controllers))
    spec = parse_spec({"description": "bench", "scenario": args.scenario, "seeds": list(range(seeds)),
                       "grid": {"controller": list(controllers)}}, source="bench")
    spec = type(spec)(**{**spec.__dict__, "points": spec.points[:args.points]})
    load0 = os.getloadavg()[0]
    serial, cluster = [], []
    with tempfile.TemporaryDirectory(prefix="sweep-bench-") as tmp:
        for r in range(args.rounds):
            serial.append(one(spec, Path(tmp) / f"serial-{r}", 0))
            cluster.append(one(spec, Path(tmp) / f"cluster-{r}", args.workers))

    def med(runs: list[dict], key: str) -> float | None:
        vals = [x[key] for x in runs if x[key] is not None]
        return statistics.median(vals) if vals else None

    s, c = med(serial, "points_per_min"), med(cluster, "points_per_min")
    ss, cs = med(serial, "steady_points_per_min"), med(cluster, "steady_points_per_min")
    print(json.dumps({
        "points": len(spec.points), "workers": args.workers, "rounds": args.rounds, "scenario": args.scenario,
        "cpus": os.cpu_count(), "load_average_1min": [load0, os.getloadavg()[0]],
        "one_process": {"points_per_min": s, "steady_points_per_min": ss, "runs": serial},
        "cluster": {"points_per_min": c, "steady_points_per_min": cs, "runs": cluster},
        "ratio": c / s if s and c else None, "steady_ratio": cs / ss if ss and cs else None,
        "target_ratio": 1.8,
    }, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
