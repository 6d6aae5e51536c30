"""The H2 controllers on plants that are not the model (controller/plants.py), through the
daemon's loop (daemon.simulate.run_scenario), and DHP on the nominal plant for more than seed 0.

The full sweep (seeds 0-9, every controller, every plant, realism) is bench/plant_seeds.py; its
figures are in README.md and docs/controllers.md.  Here: one seed per foreign plant, and two
further seeds on the nominal plant, to keep the suite's time modest.
"""
from __future__ import annotations

import numpy as np
import pytest

from controller.indices import INDEX_NAMES, TABLE1
from controller.plants import FOREIGN_PLANTS
from daemon.simulate import run_scenario
from daemon.telemetry import PHASE_TRAJECTORY


@pytest.mark.slow
@pytest.mark.parametrize("plant", FOREIGN_PLANTS)
def test_dhp_on_a_foreign_plant_starts_settled_and_stays_within_table1_e_max(service, trajectory, plant):
    run = run_scenario(trajectory, "dhp", arm=service.arm, controllers=service.controllers, seed=0, plant=plant)
    e = run.data["e"][run.data["phase"] == PHASE_TRAJECTORY]
    assert np.abs(e[0]).max() < 0.001                 # the settled start: < 1 mrad at the first sample
    assert all(ours <= paper for ours, paper in zip(run.indices.e_max, TABLE1["dhp"].e_max)), run.indices.e_max


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 4])
def test_every_dhp_index_within_table1_for_other_seeds(service, trajectory, seed):
    run = run_scenario(trajectory, "dhp", arm=service.arm, controllers=service.controllers, seed=seed)
    for name in INDEX_NAMES:
        for j, (ours, paper) in enumerate(zip(getattr(run.indices, name), getattr(TABLE1["dhp"], name))):
            assert ours <= paper, f"seed {seed}: DHP {name}{j + 1} = {ours:.4g} > Table 1 {paper:.4g}"
