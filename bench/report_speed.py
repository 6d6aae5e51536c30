"""How long a report takes to draw: its figures in this process alone, and shared with helper
processes (``daemon.report.write_report(workers=...)``), alternately, in the same run.  Prints
one JSON object.

    .venv/bin/python bench/report_speed.py [--runs 2] [--controllers pd dhp mnn]

The runs are the article's paper scenario (``daemon.simulate.run_scenario``, nominal, seed 0),
simulated once; then ``--runs`` rounds, each drawing the whole report with ``workers=1`` and with
the default (one process per CPU, at most ``MAX_FIGURE_WORKERS``).  ``ratio``: the median
one-process time over the median shared time (above 1: sharing is faster).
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

from config.loader import load_service_config, load_trajectory  # noqa: E402
from daemon import report  # noqa: E402
from daemon.simulate import run_scenario  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--controllers", nargs="+", default=["pd", "dhp", "mnn"], choices=["pd", "dhp", "mnn"])
    a = ap.parse_args()
    cfg = load_service_config()
    traj = load_trajectory("paper", cfg.arm.geometry)
    runs = {c: run_scenario(traj, c, arm=cfg.arm, controllers=cfg.controllers) for c in a.controllers}
    times: dict[str, list[float]] = {"one_process": [], "shared": []}
    figures = 0
    with tempfile.TemporaryDirectory(prefix="scorbot-report-") as tmp:
        for r in range(max(1, a.runs)):
            for key, workers in (("one_process", 1), ("shared", None)):
                t = time.perf_counter()
                paths = report.write_report(Path(tmp) / f"{key}{r}", runs, geometry=cfg.arm.geometry,
                                            title="bench", workers=workers)
                times[key].append(time.perf_counter() - t)
                figures = sum(p.suffix == ".png" for p in paths)
    one, shared = statistics.median(times["one_process"]), statistics.median(times["shared"])
    print(json.dumps({"bench": "report_speed", "controllers": a.controllers, "figures": figures,
                      "cpus": os.cpu_count(),
                      "workers_default": min(figures, report.MAX_FIGURE_WORKERS, report.usable_cpus()),
                      "one_process_s": times["one_process"], "shared_s": times["shared"],
                      "one_process_median_s": one, "shared_median_s": shared, "ratio": one / shared,
                      "load_average": os.getloadavg()}, indent=1))


if __name__ == "__main__":
    main()
