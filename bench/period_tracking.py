"""Tracking quality of the article's controllers at another loop period: the paper scenario
through the daemon's loop on the simulated clock (``daemon.simulate.run_scenario``), with the
velocity measured by the plant (``--velocity ideal``) or differenced from encoder counts as on
every real device (``counts``), a velocity filter, and DHP's learning rates scaled.  Prints JSON:
e_max and s_max per joint [rad, rad/s] for each period, controller and seed.

    .venv/bin/python bench/period_tracking.py [--period-ms 10 1] [--controllers pd mnn dhp]
        [--seeds 0] [--velocity counts] [--filter-hz 0] [--dhp-learning-rate-scale 1]

What docs/operations.md ("The article's controllers at 1 kHz") reports: at 1 kHz on counts the
learners pick up the quantization noise (one count = 0.154 rad/s at 1 ms on joints 2 and 3); a
50 Hz filter (``--filter-hz 50``) brings the MNN back, and DHP needs its learning rates scaled by
h / 0.01 as well (``--dhp-learning-rate-scale 0.1``), the article's adaptation per second.  The
figures are deterministic for a given seed (no wall clock), so one run is enough.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from config.loader import load_service_config, load_trajectory  # noqa: E402
from controller.factory import CONTROLLER_NAMES, ControllersConfig  # noqa: E402
from daemon.simulate import ScenarioError, run_scenario  # noqa: E402


def scaled_dhp(controllers: ControllersConfig, scale: float) -> ControllersConfig:
    """``controllers`` with DHP's Gamma_A and Gamma_C times ``scale``."""
    d = controllers.dhp
    return dataclasses.replace(controllers, dhp=dataclasses.replace(
        d, learning_rate_actor=tuple(v * scale for v in d.learning_rate_actor),
        learning_rate_critic=tuple(v * scale for v in d.learning_rate_critic)))


def one_run(period_s: float, controller: str, seed: int, counts: bool, filter_hz: float,
            controllers: ControllersConfig) -> dict[str, Any]:
    cfg = load_service_config()
    loop = dataclasses.replace(cfg.loop, period_s=period_s, velocity_filter_hz=filter_hz)
    trajectory = load_trajectory("paper", arm=cfg.arm)
    try:
        r = run_scenario(trajectory, controller, arm=cfg.arm, controllers=controllers, seed=seed, loop=loop,
                         differenced_velocity=counts)
    except ScenarioError as exc:
        return {"period_ms": period_s * 1e3, "controller": controller, "seed": seed, "error": str(exc)}
    ix = r.indices if isinstance(r.indices, dict) else dataclasses.asdict(r.indices)
    return {"period_ms": period_s * 1e3, "controller": controller, "seed": seed, "steps": r.steps,
            **{k: [round(float(v), 5) for v in ix[k]] for k in ("e_max", "s_max")}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--period-ms", type=float, nargs="+", default=[10.0, 1.0])
    ap.add_argument("--controllers", nargs="+", choices=CONTROLLER_NAMES, default=list(CONTROLLER_NAMES))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--velocity", choices=("ideal", "counts"), default="counts",
                    help="measured by the plant, or differenced from encoder counts (every real device)")
    ap.add_argument("--filter-hz", type=float, default=0.0, help="loop.velocity_filter_hz (0: none)")
    ap.add_argument("--dhp-learning-rate-scale", type=float, default=1.0,
                    help="DHP's learning_rate_actor and learning_rate_critic times this")
    a = ap.parse_args()
    if any(not 0.2 <= p <= 100.0 for p in a.period_ms):
        ap.error(f"--period-ms must lie in 0.2..100 (loop.period_s), got {a.period_ms}")
    if a.filter_hz < 0 or not a.dhp_learning_rate_scale > 0:
        ap.error("--filter-hz must be >= 0 and --dhp-learning-rate-scale > 0")
    controllers = scaled_dhp(load_service_config().controllers, a.dhp_learning_rate_scale)
    runs = [one_run(p / 1e3, c, s, a.velocity == "counts", a.filter_hz, controllers)
            for p in a.period_ms for c in a.controllers for s in a.seeds]
    print(json.dumps({"bench": "period_tracking", "velocity": a.velocity, "filter_hz": a.filter_hz,
                      "dhp_learning_rate_scale": a.dhp_learning_rate_scale, "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
