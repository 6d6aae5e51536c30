"""Per-step execution time of each controller along the paper trajectory, and the speed of the
offline closed loop as a multiple of real time.  Prints JSON.

    .venv/bin/python bench/controller_step.py [--steps 6000]

Target (docs/controllers.md): DHP step p50 <= 90 us with l_max = 10.  The machine is shared, so
run it when it is quiet and read p50 (p99 shows the neighbours); ``step_cpu_p50_us`` is the same
step timed by the thread's CPU clock, which preemption by other processes does not inflate.
``load_average_1min`` says how busy the machine was.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.factory import CONTROLLER_NAMES  # noqa: E402
from tests.support.closed_loop import H_S, paper_trajectory, run_scenario, shipped_config  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6000, help="control steps per controller (>= 5000)")
    args = parser.parse_args(argv)
    if args.steps < 5000:
        parser.error("--steps must be at least 5000")
    trajectory = paper_trajectory()
    config = shipped_config()
    report: dict[str, object] = {"h_s": H_S, "steps": args.steps, "dhp_l_max": config.dhp.l_max,
                                 "trajectory": trajectory.name, "controllers": {}}
    for name in CONTROLLER_NAMES:
        times: list[float] = []
        t0 = time.perf_counter()
        run_scenario(name, trajectory, config=config, duration_s=args.steps * H_S, step_times_s=times)
        wall = time.perf_counter() - t0
        cpu: list[float] = []  # the same run timed by this thread's CPU clock: blind to neighbours' preemption
        run_scenario(name, trajectory, config=config, duration_s=args.steps * H_S, step_times_s=cpu,
                     clock=time.thread_time)
        us = np.array(times) * 1e6
        report["controllers"][name] = {  # type: ignore[index]
            "step_p50_us": round(float(np.percentile(us, 50)), 1),
            "step_p99_us": round(float(np.percentile(us, 99)), 1),
            "step_mean_us": round(float(us.mean()), 1),
            "step_cpu_p50_us": round(float(np.percentile(np.array(cpu) * 1e6, 50)), 1),
            "closed_loop_x_real_time": round(args.steps * H_S / wall, 1),
        }
    report["load_average_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
