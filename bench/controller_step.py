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


def plain_numpy_comparison(config, steps: int = 400) -> dict[str, float]:
    """The fast DHP step against the literal numpy section 3.5 of tests/test_dhp.py on the same
    inputs, interleaved, so that the ratio holds however busy the shared machine is."""
    from controller.base import Reference
    from controller.dhp import DHPController
    from controller.plant_model import nominal_params
    from tests.test_dhp import reference_step

    fast = DHPController(config.dhp, nominal_params(), seed=0)
    plain = DHPController(config.dhp, nominal_params(), seed=0)
    rng = np.random.default_rng(0)
    t_fast, t_plain = [], []
    for _ in range(steps):
        q = np.array([0.0, 0.4, -0.9]) + rng.normal(0, 0.05, 3)
        ref = Reference(q + rng.normal(0, 0.01, 3), rng.normal(0, 0.2, 3), rng.normal(0, 1.0, 3))
        qd = rng.normal(0, 0.2, 3)
        t0 = time.perf_counter()
        fast.step(q, qd, ref, H_S)
        t1 = time.perf_counter()
        reference_step(plain, q, qd, ref, H_S)
        t2 = time.perf_counter()
        t_fast.append(t1 - t0)
        t_plain.append(t2 - t1)
    p50_fast, p50_plain = float(np.median(t_fast)) * 1e6, float(np.median(t_plain)) * 1e6
    return {"fast_p50_us": round(p50_fast, 1), "plain_numpy_p50_us": round(p50_plain, 1),
            "speedup": round(p50_plain / p50_fast, 2)}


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
    report["dhp_vs_plain_numpy"] = plain_numpy_comparison(config)
    report["load_average_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
