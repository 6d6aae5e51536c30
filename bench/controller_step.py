"""Per-step execution time of each controller along the paper trajectory, and the speed of the
offline scenario (daemon.simulate.run_scenario: the daemon's loop on the simulated clock) as a
multiple of real time.  Prints JSON.

    .venv/bin/python bench/controller_step.py [--steps 6000]

The scenario runs once per controller through the real loop; its wall time gives
``scenario_x_real_time``.  The step times come from replaying the states and references that run
recorded through a fresh controller of the same seed (the same inputs, hence the same learning and
the same work per step), ``--steps`` of them (the trajectory's samples repeated if needed).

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
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from config.loader import load_service_config, load_trajectory  # noqa: E402
from controller.base import Reference  # noqa: E402
from controller.factory import CONTROLLER_NAMES, ControllersConfig, make_controller  # noqa: E402
from controller.plant_model import nominal_params  # noqa: E402
from daemon.simulate import run_scenario  # noqa: E402
from daemon.telemetry import PHASE_TRAJECTORY  # noqa: E402

H_S = 0.01


def replay_step_times(name: str, config: ControllersConfig, data: dict[str, np.ndarray], steps: int,
                      clock: Callable[[], float]) -> list[float]:
    """Execution times [s] of ``steps`` controller steps on the recorded trajectory-phase inputs."""
    sel = data["phase"] == PHASE_TRAJECTORY
    q, qd, q_d, qd_d, qdd_d = (data[k][sel] for k in ("q", "qd", "q_d", "qd_d", "qdd_d"))
    ctrl = make_controller(name, config, nominal_params(), seed=0)
    times = []
    for k in range(steps):
        i = k % len(q)
        ref = Reference(q_d[i], qd_d[i], qdd_d[i])
        t0 = clock()
        ctrl.step(q[i], qd[i], ref, H_S)
        times.append(clock() - t0)
    return times


def plain_numpy_comparison(config, steps: int = 400) -> dict[str, float]:
    """The fast DHP step against the literal numpy section 3.5 of tests/test_dhp.py on the same
    inputs, interleaved, so that the ratio holds however busy the shared machine is."""
    from controller.dhp import DHPController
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
    parser.add_argument("--steps", type=int, default=6000, help="timed control steps per controller (>= 5000)")
    args = parser.parse_args(argv)
    if args.steps < 5000:
        parser.error("--steps must be at least 5000")
    service = load_service_config()
    trajectory = load_trajectory("paper", arm=service.arm)
    config = service.controllers
    report: dict[str, object] = {"h_s": H_S, "steps": args.steps, "dhp_l_max": config.dhp.l_max,
                                 "trajectory": trajectory.name, "controllers": {}}
    for name in CONTROLLER_NAMES:
        run = run_scenario(trajectory, name, arm=service.arm, controllers=config, seed=0)
        us = np.array(replay_step_times(name, config, run.data, args.steps, time.perf_counter)) * 1e6
        # The same steps timed by this thread's CPU clock: blind to neighbours' preemption.
        cpu = np.array(replay_step_times(name, config, run.data, args.steps, time.thread_time)) * 1e6
        report["controllers"][name] = {  # type: ignore[index]
            "step_p50_us": round(float(np.percentile(us, 50)), 1),
            "step_p99_us": round(float(np.percentile(us, 99)), 1),
            "step_mean_us": round(float(us.mean()), 1),
            "step_cpu_p50_us": round(float(np.percentile(cpu, 50)), 1),
            "scenario_x_real_time": round(run.sim_time_s / run.wall_s, 1),
        }
    report["dhp_vs_plain_numpy"] = plain_numpy_comparison(config)
    report["load_average_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
