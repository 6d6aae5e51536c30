"""A minimal offline closed loop for tuning and unit-level tests (not the daemon's path).

Plant: plant_model.rk4_step with 10 substeps, u held over h; the true parameters switch to
plant_model.load_params while trajectory.load_active(t).  Controller at h = 0.01 s, built by the
factory with the nominal model.

``realism=True`` adds what the real arm has and the simulation of the article had not: encoder
quantisation at arm.encoders.counts_per_rad with Gaussian noise of 0.5 count, velocity from the
differenced counts / h, one sample of actuator delay, and a controller model 20 % off
(``nominal.scaled(1.2)``).
"""
from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from config.files import read_yaml, shipped
from config.schema import build, merge
from controller import plant_model
from controller.arm import Encoders
from controller.base import Reference
from controller.factory import ControllersConfig, make_controller
from controller.indices import QualityIndices, quality_indices
from controller.trajectory import Trajectory, from_mapping

H_S = 0.01
SUBSTEPS = 10
NOISE_COUNTS = 0.5
MODEL_ERROR = 1.2

#: What the realism runs change in the shipped settings, for all three controllers alike.  With one
#: sample of actuator delay the law (19) gives s(k+1) = s(k) - K_D' s(k-1) + ... (K_D' = 1.2 K_D
#: with the 20 % model error), stable only for K_D' < 1: the shipped K_D = 1.2 diverges, 0.6 does not.
#: DHP's learning rates of 0.1 diverge there too (0.07 diverges, 0.05 chatters); 0.04 is the best
#: clean value of a sweep (0.01-0.04, gamma 0.2-0.9, R 0.5-2).  The MNN keeps its F = 8 (10 runs
#: clean, 20 diverges), a comparable margin.
REALISM_OVERRIDES = {
    "dhp": {"gains": {"k_d": [0.6, 0.6, 0.6]}, "learning_rate_actor": [0.04] * 3,
            "learning_rate_critic": [0.04] * 3},
    "pd": {"gains": {"k_d": [0.6, 0.6, 0.6]}},
    "mnn": {"gains": {"k_d": [0.6, 0.6, 0.6]}},
}


def shipped_config(realism: bool = False) -> ControllersConfig:
    """The settings of config/controllers/*.yaml, with :data:`REALISM_OVERRIDES` if ``realism``."""
    data = {}
    for name in ("dhp", "pd", "mnn"):
        path = shipped(f"controllers/{name}.yaml")
        plain = read_yaml(path)
        data[name] = merge(plain, REALISM_OVERRIDES[name]) if realism else plain
    return build(ControllersConfig, data, source="config/controllers")


def paper_trajectory() -> Trajectory:
    """The article's scenario, config/trajectories/paper.yaml."""
    return from_mapping(read_yaml(shipped("trajectories/paper.yaml")))


@dataclass
class LoopResult:
    """Per-step records, first axis = step (n = duration / h)."""

    t_s: np.ndarray
    e: np.ndarray
    s: np.ndarray
    u: np.ndarray
    weight_norms: np.ndarray
    iterations: np.ndarray
    load: np.ndarray
    supervisory_active: np.ndarray
    indices: QualityIndices


def run_scenario(name: str, trajectory: Trajectory, *, config: ControllersConfig | None = None,
                 realism: bool = False, seed: int = 0, variant: plant_model.Variant = "H2",
                 duration_s: float | None = None, step_times_s: list[float] | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> LoopResult:
    """Run controller ``name`` along ``trajectory`` from rest at its start; indices over every step.

    ``config`` defaults to the shipped settings (with the realism overrides if ``realism``).
    ``duration_s`` may exceed the trajectory's (it then holds its end); ``step_times_s``, if given,
    receives the execution time of every controller step by ``clock`` (for bench/, never for assertions).
    """
    config = config or shipped_config(realism)
    nominal = plant_model.nominal_params(variant)
    loaded = plant_model.load_params(variant)
    model = nominal.scaled(MODEL_ERROR) if realism else nominal
    ctrl = make_controller(name, config, model, seed)
    rng = np.random.default_rng(seed + 1)
    cpr = np.array(Encoders().counts_per_rad)

    def measure_counts(q: np.ndarray) -> np.ndarray:
        return np.round(q * cpr + rng.normal(0.0, NOISE_COUNTS, 3))

    n = int(round((duration_s if duration_s is not None else trajectory.duration_s) / H_S))
    q = trajectory.start_q.astype(float)
    qd = np.zeros(3)
    counts_prev = measure_counts(q) if realism else None
    u_pending = np.zeros(3)
    rec = {k: [] for k in ("e", "s", "u", "wn", "it", "load", "sup")}
    for k in range(n):
        t = k * H_S
        q_d, qd_d, qdd_d = trajectory.sample(t)
        if realism:
            counts = measure_counts(q)
            q_meas, qd_meas = counts / cpr, (counts - counts_prev) / cpr / H_S
            counts_prev = counts
        else:
            q_meas, qd_meas = q, qd
        ref = Reference(q_d, qd_d, qdd_d)
        if step_times_s is None:
            out = ctrl.step(q_meas, qd_meas, ref, H_S)
        else:
            t0 = clock()
            out = ctrl.step(q_meas, qd_meas, ref, H_S)
            step_times_s.append(clock() - t0)
        u_applied = u_pending if realism else out.u
        u_pending = out.u
        load = trajectory.load_active(t)
        q, qd = plant_model.rk4_step(loaded if load else nominal, q, qd, u_applied, H_S, SUBSTEPS)
        rec["e"].append(out.e)  # measured, as the experiment saw it
        rec["s"].append(out.s)
        rec["u"].append(out.u)
        rec["wn"].append(out.weight_norms)
        rec["it"].append(out.iterations)
        rec["load"].append(load)
        rec["sup"].append(out.supervisory_active)
    e = np.array(rec["e"])
    s = np.array(rec["s"])
    return LoopResult(np.arange(n) * H_S, e, s, np.array(rec["u"]), np.array(rec["wn"]).reshape(n, -1),
                      np.array(rec["it"]), np.array(rec["load"]), np.array(rec["sup"]), quality_indices(e, s))
