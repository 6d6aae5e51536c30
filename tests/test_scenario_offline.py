"""The article's scenario (config/trajectories/paper.yaml) in the offline closed loop, and its claims.

The claims live in :func:`assert_paper_claims` so that the acceptance test can move onto
daemon/simulate.py unchanged.  Each controller runs once per configuration (module fixtures).

What this reconstruction reproduces (docs/controllers.md has the figures):
- nominal: DHP at or below every one of the article's 12 experimental DHP values; PD > MNN and
  PD > DHP everywhere;
- DHP starts from zero weights and its weight norms stay bounded through the load changes.
What it does not: a fairly tuned MNN is as good as DHP here, so "MNN > DHP" fails on some
indices, nominal and realism; those two tests are strict xfails that say so (they turn into
failures the day the claim holds, so that someone looks).  Realism uses the gains and DHP learning
rates of tests/support/closed_loop.REALISM_OVERRIDES: the shipped K_D diverges with one sample of
actuator delay.
"""
from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from controller.indices import INDEX_NAMES, TABLE1, QualityIndices
from tests.support.closed_loop import LoopResult, paper_trajectory, run_scenario

ORDERED_INDICES = ("e_max", "s_max")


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
            pd, mnn, dhp = (getattr(results[c], name)[j] for c in ("pd", "mnn", "dhp"))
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


@pytest.fixture(scope="module")
def trajectory():
    return paper_trajectory()


@pytest.fixture(scope="module")
def nominal(trajectory) -> dict[str, LoopResult]:
    return {name: run_scenario(name, trajectory) for name in ("pd", "mnn", "dhp")}


@pytest.fixture(scope="module")
def realism(trajectory) -> dict[str, LoopResult]:
    return {name: run_scenario(name, trajectory, realism=True) for name in ("pd", "mnn", "dhp")}


def indices_of(runs: Mapping[str, LoopResult]) -> dict[str, QualityIndices]:
    return {name: run.indices for name, run in runs.items()}


@pytest.mark.slow
def test_nominal_dhp_within_table1_and_pd_worst(nominal):
    assert_paper_claims(indices_of(nominal), claims=("dhp<=table1", "pd>mnn"))
    pd, dhp = nominal["pd"].indices.values(), nominal["dhp"].indices.values()
    assert np.all(pd > dhp)


@pytest.mark.slow
def test_realism_pd_worst(realism):
    assert_paper_claims(indices_of(realism), realism=True, claims=("pd>mnn",))
    assert np.all(realism["pd"].indices.values() > realism["dhp"].indices.values())


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="in this reconstruction a fairly tuned MNN is as good as DHP "
                                       "(docs/controllers.md): MNN <= DHP on some e_max / s_max")
def test_nominal_all_paper_claims(nominal):
    assert_paper_claims(indices_of(nominal))


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="with delay, quantisation and a 20 % model error the MNN has the "
                                       "smaller e_max on joints 2 and 3 here (docs/controllers.md)")
def test_realism_all_paper_claims(realism):
    assert_paper_claims(indices_of(realism), realism=True)


@pytest.mark.slow
@pytest.mark.parametrize("config", ["nominal", "realism"])
def test_dhp_starts_from_zero_and_its_weights_stay_bounded_through_the_load_changes(config, request):
    run = request.getfixturevalue(config)["dhp"]
    norms = run.weight_norms  # (n, 6): 3 actors then 3 critics, after each step
    # Zero weights at the start: on the reference at rest the first step learns nothing (with
    # realism the first measurement is noisy, so it learns next to nothing).
    assert norms[0].max() == 0.0 if config == "nominal" else norms[0].max() < 1e-2
    assert np.isfinite(norms).all() and 0.01 < norms.max() < 5.0  # it learns; far below weight_bound (100)
    load_edges = np.flatnonzero(np.diff(run.load.astype(int)))
    assert len(load_edges) == 4  # picked and released twice
    cycle2 = norms[(run.t_s >= 15.0) & (run.t_s < 30.0)].max(axis=0)
    cycle3 = norms[run.t_s >= 30.0].max(axis=0)
    assert np.all(cycle3 <= 1.5 * cycle2 + 1e-3)  # no drift from one load cycle to the next
    assert not run.supervisory_active.any() or config == "realism"  # as in the article: u_S = 0
