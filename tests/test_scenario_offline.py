"""The article's scenario (config/trajectories/paper.yaml) through the daemon's one control loop
on the simulated clock (daemon.simulate.run_scenario), and the article's claims.

The claims live in :func:`assert_paper_claims`.  Each controller runs once per setting (module
fixtures, seed 0): nominal (the article's numerical test) and ``realism=True`` (count noise,
differenced velocity, one cycle of actuator delay compensated by state prediction, 20 % model
error).  docs/controllers.md has the figures, how DHP and the MNN were tuned (each learning rate at
a third of its own stability limit) and the seed check 0..4.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from controller.indices import INDEX_NAMES, TABLE1, QualityIndices
from daemon.simulate import ScenarioResult, run_scenario
from daemon.telemetry import PHASE_TRAJECTORY

ORDERED_INDICES = ("e_max", "s_max")
#: Why MNN > DHP fails (seed 0, both learners at a third of their stability limits over seeds 0..4;
#: docs/controllers.md).  Since the bumpless hand-over (controller/handover.py) the first step no
#: longer sags by the gravity (s_max2 was 0.03977 for both, equal for every zero-weight start), and
#: MNN > DHP now holds on s_max2 (0.03135 vs 0.02792): what remains is e_max of joints 2 and 3.
NOMINAL_MNN_DHP = "MNN <= DHP on e_max2 (0.005142 vs 0.005627) and e_max3 (0.002211 vs 0.002657)"
REALISM_MNN_DHP = "MNN <= DHP on e_max2 (0.03719 vs 0.04196) and e_max3 (0.05925 vs 0.06032)"
CONTROLLERS = ("pd", "mnn", "dhp")


def paper_claim_failures(results: Mapping[str, QualityIndices], *, realism: bool = False) -> dict[str, list[str]]:
    """The article's claims that ``results`` ({"pd", "mnn", "dhp"} -> indices) break, by claim.

    Claims: "dhp<=table1" (nominal only): each of DHP's 12 indices <= Table 1's DHP value;
    "pd>mnn" and "mnn>dhp": strict order on every e_max and s_max (e_max only with ``realism``).
    """
    failures: dict[str, list[str]] = {"dhp<=table1": [], "pd>mnn": [], "mnn>dhp": []}
    if not realism:
        for name in INDEX_NAMES:
            for j, (ours, paper) in enumerate(zip(getattr(results["dhp"], name), getattr(TABLE1["dhp"], name))):
                if not ours <= paper:
                    failures["dhp<=table1"].append(f"DHP {name}{j + 1} = {ours:.4g} > Table 1 {paper:.4g}")
    for name in ORDERED_INDICES[:1] if realism else ORDERED_INDICES:
        for j in range(3):
            pd, mnn, dhp = (getattr(results[c], name)[j] for c in CONTROLLERS)
            if not pd > mnn:
                failures["pd>mnn"].append(f"{name}{j + 1}: PD {pd:.4g} <= MNN {mnn:.4g}")
            if not mnn > dhp:
                failures["mnn>dhp"].append(f"{name}{j + 1}: MNN {mnn:.4g} <= DHP {dhp:.4g}")
    return {claim: msgs for claim, msgs in failures.items() if msgs}


def assert_paper_claims(results: Mapping[str, QualityIndices], *, realism: bool = False,
                        claims: tuple[str, ...] = ("dhp<=table1", "pd>mnn", "mnn>dhp")) -> None:
    """Assert the article's claims (all of them unless ``claims`` names a subset)."""
    broken = {c: m for c, m in paper_claim_failures(results, realism=realism).items() if c in claims}
    assert not broken, "\n".join(f"{claim}: {'; '.join(msgs)}" for claim, msgs in broken.items())


def _runs(service, trajectory, realism: bool) -> dict[str, ScenarioResult]:
    return {name: run_scenario(trajectory, name, arm=service.arm, controllers=service.controllers, seed=0,
                               realism=realism) for name in CONTROLLERS}


@pytest.fixture(scope="module")
def nominal(service, trajectory) -> dict[str, ScenarioResult]:
    return _runs(service, trajectory, realism=False)


@pytest.fixture(scope="module")
def realism(service, trajectory) -> dict[str, ScenarioResult]:
    return _runs(service, trajectory, realism=True)


def indices_of(runs: Mapping[str, ScenarioResult]) -> dict[str, QualityIndices]:
    return {name: run.indices for name, run in runs.items()}


def trajectory_phase(run: ScenarioResult) -> dict[str, np.ndarray]:
    """The recorded fields of the trajectory phase, with ``t_s`` from the trajectory's start."""
    sel = run.data["phase"] == PHASE_TRAJECTORY
    out = {k: v[sel] for k, v in run.data.items()}
    out["t_s"] = out["t_s"] - out["t_s"][0]
    return out


@pytest.mark.slow
def test_nominal_dhp_within_table1_and_pd_worst(nominal):
    assert_paper_claims(indices_of(nominal), claims=("dhp<=table1", "pd>mnn"))
    assert np.all(nominal["pd"].indices.values() > nominal["dhp"].indices.values())


@pytest.mark.slow
def test_realism_pd_worst(realism):
    assert_paper_claims(indices_of(realism), realism=True, claims=("pd>mnn",))
    assert np.all(realism["pd"].indices.e_max > realism["dhp"].indices.e_max)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=NOMINAL_MNN_DHP)
def test_nominal_mnn_worse_than_dhp(nominal):
    assert_paper_claims(indices_of(nominal), claims=("mnn>dhp",))


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=REALISM_MNN_DHP)
def test_realism_mnn_worse_than_dhp(realism):
    assert_paper_claims(indices_of(realism), realism=True, claims=("mnn>dhp",))


def test_claim_checker_names_each_broken_claim_with_its_numbers():
    good = {"pd": TABLE1["pd"], "mnn": TABLE1["mnn"], "dhp": TABLE1["dhp"]}
    assert paper_claim_failures(good) == {}  # the article's own Table 1 satisfies its claims
    swapped = {"pd": TABLE1["pd"], "mnn": TABLE1["dhp"], "dhp": TABLE1["mnn"]}
    broken = paper_claim_failures(swapped)
    assert set(broken) == {"dhp<=table1", "mnn>dhp"}
    assert "e_max1: MNN 0.0116 <= DHP 0.0303" in broken["mnn>dhp"]
    assert len(broken["mnn>dhp"]) == 6
    with pytest.raises(AssertionError, match="mnn>dhp"):
        assert_paper_claims(swapped, claims=("mnn>dhp",))
    assert_paper_claims(swapped, claims=("pd>mnn",))


@pytest.mark.slow
@pytest.mark.parametrize("setting", ["nominal", "realism"])
def test_dhp_learns_from_zero_weights_and_they_stay_bounded_through_both_load_changes(setting, request):
    run = request.getfixturevalue(setting)["dhp"]
    before = run.data["weights"][run.data["phase"] < PHASE_TRAJECTORY]
    assert before.size and not before.any()  # a fresh controller: every output weight exactly zero
    tr = trajectory_phase(run)
    norms = tr["weight_norms"]  # (n, 6): actors 1-3 then critics 1-3, after each step
    weights = tr["weights"]     # (n, 48)
    assert norms.shape[1] == 6 and weights.shape[1] == 48
    assert norms[0].max() < 0.05  # one step of learning from zero (no preliminary learning); it ends near 0.4
    assert np.isfinite(norms).all() and np.isfinite(weights).all()
    assert 0.05 < norms.max() < 5.0  # it learns, and stays far below weight_bound (100)
    edges = np.flatnonzero(np.diff(tr["load"].astype(int)))
    assert len(edges) == 4  # picked and released in cycles 2 and 3
    # Every load change makes it learn (the weights move), without a jump in the norms.
    for k in edges:
        assert np.abs(weights[k + 50] - weights[k]).max() > 1e-3
        assert norms[k:k + 100].max() < 1.5 * norms[:k + 1].max() + 0.05
    cycle2 = norms[(tr["t_s"] >= 15.0) & (tr["t_s"] < 30.0)].max(axis=0)
    cycle3 = norms[tr["t_s"] >= 30.0].max(axis=0)
    assert np.all(cycle3 <= 1.2 * cycle2 + 1e-3)  # no drift from one load cycle to the next


@pytest.mark.slow
def test_dhp_supervisory_term_stays_zero_nominally(nominal):
    tr = trajectory_phase(nominal["dhp"])
    assert not tr["U_S"].any()  # as in the article's numerical test: u_S = 0 throughout
