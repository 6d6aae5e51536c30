"""run_scenario is the real loop on the SimClock: same indices as driving the loop by hand."""
from __future__ import annotations

import numpy as np
import pytest

from support.daemon_rig import POSE

from config.files import read_yaml, shipped
from controller.arm import ArmConfig
from controller.factory import ControllersConfig
from controller.trajectory import from_mapping, point_to_point
from daemon.clock import SimClock
from daemon.loop import ControlLoop, LoopConfig
from daemon.operator import OperatorRequest
from daemon.safety import SafetyConfig
from daemon.simulate import REALISM, ScenarioError, run_scenario, scenario_driver
from daemon.telemetry import load_run, run_indices

ARM = ArmConfig()


def _traj():
    q1 = np.array(POSE) + (0.3, 0.2, -0.2)
    return point_to_point(POSE, q1, ARM.limits, name="hop", speed_fraction=0.8, settle_s=0.5)


def test_run_scenario_equals_the_loop_driven_by_hand(tmp_path):
    traj = _traj()
    res = run_scenario(traj, "pd", arm=ARM, controllers=ControllersConfig(), run_root=tmp_path, seed=3)
    clock = SimClock(0.01)
    driver = scenario_driver(traj, ARM, seed=3, realism=False, clock=clock)
    loop = ControlLoop(arm=ARM, driver=driver, controllers=ControllersConfig(), loop=LoopConfig(seed=3),
                       safety=SafetyConfig(), clock=clock, run_root=None, keep_telemetry=True)
    loop.open()
    loop.submit(OperatorRequest("start"))
    loop.run_cycle()
    loop.submit(OperatorRequest("run", trajectory=traj, controller="pd"))
    while True:
        loop.run_cycle()
        if loop.status().run is None:
            break
    loop.drain_telemetry()
    data = loop.last_session.data()
    loop.close()
    sel = data["phase"] == 2
    from controller.indices import quality_indices

    assert quality_indices(data["e"][sel], data["s"][sel]) == res.indices
    assert np.array_equal(data["u"], res.data["u"])
    assert run_indices(load_run(res.run_dir)) == res.indices
    assert res.end_reason == "finished" and res.steps == loop.cycle_count


@pytest.mark.slow
def test_the_paper_scenario_with_pd_gives_plausible_indices():
    traj = from_mapping(read_yaml(shipped("trajectories/paper.yaml")))
    res = run_scenario(traj, "pd", arm=ARM, controllers=ControllersConfig())
    v = res.indices.values()
    assert np.isfinite(v).all() and (v > 0).all()
    # paper-model.md 5: a simulated PD-only run gives e_max about 0.07 / 0.20 / 0.24 rad
    assert np.allclose(res.indices.e_max, (0.07, 0.20, 0.24), rtol=0.3)
    assert abs(res.sim_time_s - (traj.duration_s + 1.0)) < 1.0
    assert res.data["load"].any()                      # the load schedule reached the plant


def test_realism_is_one_named_setting_and_a_failing_run_names_its_fault():
    assert (REALISM.noise_counts, REALISM.report_velocity, REALISM.actuator_delay_cycles,
            REALISM.model_param_scale) == (0.5, False, 1, 1.2)
    tight = SafetyConfig(following_error_floor_rad=(0.001, 0.001, 0.001), following_error_gain_s=(0.0, 0.0, 0.0))
    with pytest.raises(ScenarioError, match="following_error"):
        run_scenario(_traj(), "pd", arm=ARM, controllers=ControllersConfig(), safety=tight)
    with pytest.raises(ValueError, match="unknown controller"):
        run_scenario(_traj(), "nope", arm=ARM, controllers=ControllersConfig())


@pytest.mark.parametrize("realism", [False, True])
def test_header_marks_realism_and_result_records_the_loop_timing(tmp_path, realism):
    res = run_scenario(_traj(), "pd", arm=ARM, controllers=ControllersConfig(), run_root=tmp_path, realism=realism)
    run = load_run(res.run_dir)
    if realism:
        assert run.header["realism"] == {"noise_counts": 0.5, "report_velocity": False, "actuator_delay_cycles": 1,
                                         "controller_delay_cycles": 1, "model_param_scale": 1.2}
    else:
        assert run.header["realism"] is False
    timing = run.result["loop_timing"]
    assert timing["cycles"] == run.result["samples"] == len(run.data["lateness_s"])
    lateness = run.data["lateness_s"]
    assert timing["lateness_max_s"] == float(lateness.max())
    assert timing["lateness_p99_s"] == float(np.percentile(lateness, 99))
    assert timing["period_s"] == 0.01 and timing["late_cycles"] == int((lateness >= 0.01).sum())


def test_the_scenario_velocity_is_the_plants_unless_counts_are_asked_for():
    """differenced_velocity: None follows realism (plant velocity without it, counts with it);
    True and False choose; with counts the run differs (the quantization reaches the laws)."""
    traj = _traj()
    for realism, asked, measured in ((False, None, True), (True, None, False), (False, True, False),
                                     (True, False, True)):
        driver = scenario_driver(traj, ARM, seed=0, realism=realism, clock=SimClock(0.01), differenced_velocity=asked)
        assert driver.measures_velocity is measured, (realism, asked)
    ideal = run_scenario(traj, "pd", arm=ARM, controllers=ControllersConfig(), seed=0)
    counts = run_scenario(traj, "pd", arm=ARM, controllers=ControllersConfig(), seed=0, differenced_velocity=True)
    assert ideal.indices != counts.indices
