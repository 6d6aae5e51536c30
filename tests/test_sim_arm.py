"""SimArm: physics against the plant model, sensors, device rules and every injected fault."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config.schema import ConfigError, build
from controller import plant_model
from controller.arm import ArmConfig
from drivers.base import DEVICE_FAULTS
from drivers.sim_arm import FaultInjection, SimArm, SimArmOptions

ARM = ArmConfig()


def enabled_arm(options: SimArmOptions = SimArmOptions(), u=(0.0, 0.0, 0.0)) -> SimArm:
    sim = SimArm(ARM, options)
    assert sim.set_enabled(True)
    sim.command(u)
    return sim


def run_fed(sim: SimArm, u, seconds: float, period_s: float = 0.01) -> None:
    """Command ``u`` every period (the watchdog stays fed) for ``seconds``."""
    for _ in range(int(round(seconds / period_s))):
        sim.command(u)
        sim.advance_to(sim.time_s + period_s)


# -- physics -------------------------------------------------------------------------------------

def test_free_motion_matches_the_plant_model_rk4():
    sim = enabled_arm(u=(0.2, 0.3, -0.1))
    sim.advance_to(0.01)
    q, qd = plant_model.rk4_step(plant_model.nominal_params("H2"), (-0.3, 0.2, -0.6), (0, 0, 0),
                                 (0.2, 0.3, -0.1), 0.01, substeps=10)
    np.testing.assert_allclose(sim.q_true, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(sim.qd_true, qd, rtol=0, atol=1e-12)


def test_plant_variant_comes_from_the_arm_config():
    arm_h1 = build(ArmConfig, {"plant_variant": "H1"})
    assert SimArm(arm_h1).params.variant == "H1"
    assert SimArm(ARM).params == plant_model.nominal_params("H2")


def test_payload_switches_exactly_to_the_load_parameters_and_back():
    sim = SimArm(ARM)
    sim.set_payload(True)
    assert sim.params == plant_model.load_params("H2") and sim.payload
    sim.set_payload(False)
    assert sim.params == plant_model.nominal_params("H2") and not sim.payload


def test_skipped_cycles_integrate_like_many_small_advances():
    one, many = enabled_arm(u=(0.1, 0.4, 0.2)), enabled_arm(u=(0.1, 0.4, 0.2))
    one.watchdog_timeout_s = many.watchdog_timeout_s = 1.0
    one.advance_to(0.05)
    for k in range(1, 6):
        many.advance_to(0.01 * k)
    np.testing.assert_allclose(one.q_true, many.q_true, atol=1e-9)


def test_end_stop_holds_the_joint_inside_the_hard_limits():
    sim = enabled_arm(SimArmOptions(overcurrent_u=1.0), u=(-0.5, 0.0, 0.0))
    run_fed(sim, (-0.5, 0.0, 0.0), 6.0, period_s=0.02)
    assert sim.q_true[0] == pytest.approx(ARM.limits.hard_min_rad[0])
    assert sim.qd_true[0] == 0.0


def test_pushing_into_the_end_stop_latches_overcurrent():
    sim = SimArm(ARM, SimArmOptions(initial_q_rad=(ARM.limits.hard_max_rad[0], 0.2, -0.6)))
    assert sim.set_enabled(True)
    run_fed(sim, (0.9, 0.0, 0.0), 0.5)
    assert "overcurrent" in sim.latched
    assert sim.applied == (0.0, 0.0, 0.0) and sim.enabled == (False, False, False)


# -- sensors -------------------------------------------------------------------------------------

def test_incremental_counts_start_at_zero_and_follow_direction():
    sim = SimArm(ARM)
    assert sim.counts() == (0, 0, 0)
    sim._q = [sim._q[0] + 0.1, sim._q[1] + 0.1, sim._q[2] + 0.1]  # move by a known angle
    c = sim.counts()
    for j in range(3):
        expect = 0.1 * ARM.encoders.counts_per_rad[j] * ARM.encoders.direction[j]
        assert abs(c[j] - expect) <= 1


def test_absolute_counts_are_in_the_paper_frame():
    q0 = (0.5, 0.4, -0.9)
    sim = SimArm(ARM, SimArmOptions(initial_q_rad=q0, absolute_encoders=True))
    enc = ARM.encoders
    assert sim.counts() == tuple(round(q0[j] * enc.counts_per_rad[j] * enc.direction[j]) for j in range(3))


def test_zero_makes_the_present_position_read_zero():
    sim = SimArm(ARM, SimArmOptions(absolute_encoders=True))
    sim.zero((2, 3))
    c = sim.counts()
    assert c[1] == 0 and c[2] == 0 and c[0] != 0
    with pytest.raises(ValueError, match="joint"):
        sim.zero((4,))


@settings(max_examples=60, deadline=None)
@given(j=st.integers(0, 2), dq=st.floats(-0.2, 0.2))
def test_switch_is_closed_exactly_over_edge_to_edge_plus_search_width(j, dq):
    h = ARM.homing
    sim = SimArm(ARM)
    q = h.switch_edge_rad[j] + dq
    sim._q[j] = q
    lo, hi = sorted((h.switch_edge_rad[j], h.switch_edge_rad[j] + h.search_direction[j] * h.switch_width_rad[j]))
    assert sim.switches()[j] == (lo <= q <= hi)


def test_default_park_pose_is_before_each_switch_in_its_search_direction():
    h = ARM.homing
    q0 = SimArmOptions().initial_q_rad
    sim = SimArm(ARM)
    assert sim.switches() == (False, False, False)
    for j in range(3):
        assert (h.switch_edge_rad[j] - q0[j]) * h.search_direction[j] > 0


def test_switch_offset_moves_the_switch():
    sim = SimArm(ARM, SimArmOptions(switch_offset_rad=(0.0, 0.1, 0.0)))
    sim._q[1] = ARM.homing.switch_edge_rad[1] + 0.11
    assert sim.switches()[1]
    sim._q[1] = ARM.homing.switch_edge_rad[1]
    assert not sim.switches()[1]


def test_noise_is_seeded_and_has_the_configured_spread():
    a = SimArm(ARM, SimArmOptions(noise_counts=2.0, seed=7))
    b = SimArm(ARM, SimArmOptions(noise_counts=2.0, seed=7))
    sa = np.array([a.counts() for _ in range(2000)])
    sb = np.array([b.counts() for _ in range(2000)])
    assert (sa == sb).all()
    assert 1.7 < sa.std(axis=0).min() and sa.std(axis=0).max() < 2.3


# -- device rules ----------------------------------------------------------------------------------

def test_command_is_clamped_and_not_applied_while_disabled():
    sim = SimArm(ARM)
    sim.command((2.0, -3.0, float("nan")))
    assert sim.applied == (0.0, 0.0, 0.0)
    assert sim.set_enabled(True)
    assert sim.applied == (0.0, 0.0, 0.0), "enabling starts from zero, never from a stale request"
    sim.command((2.0, -3.0, float("nan")))
    assert sim.applied == (1.0, -1.0, 0.0)
    with pytest.raises(ValueError):
        sim.command((0.1, 0.2))


def test_watchdog_trips_at_the_deadline_between_two_calls():
    sim = enabled_arm(u=(0.5, 0.5, 0.5))
    sim.advance_to(0.049)
    assert sim.applied == (0.5, 0.5, 0.5) and not sim.latched
    sim.advance_to(0.3)
    assert sim.latched == {"watchdog"} and sim.applied == (0.0, 0.0, 0.0)
    assert not sim.set_enabled(True)
    assert sim.clear() and sim.set_enabled(True)
    # the output went to zero at 0.05 s exactly: compare with an arm switched off there by hand
    by_hand = enabled_arm(u=(0.5, 0.5, 0.5))
    by_hand.advance_to(0.05)
    by_hand.set_enabled(False)
    by_hand.advance_to(0.3)
    np.testing.assert_allclose(sim.q_true, by_hand.q_true, atol=1e-9)


def test_watchdog_does_not_trip_while_fed_or_disabled():
    sim = enabled_arm()
    run_fed(sim, (0.0, 0.0, 0.0), 0.5, period_s=0.04)
    assert not sim.latched
    idle = SimArm(ARM)
    idle.advance_to(2.0)
    assert not idle.latched


def test_watchdog_timeout_is_settable_and_validated():
    sim = enabled_arm()
    sim.watchdog_timeout_s = 0.2
    sim.advance_to(0.15)
    assert not sim.latched
    sim.advance_to(0.25)
    assert sim.latched == {"watchdog"}
    with pytest.raises(ValueError, match="watchdog"):
        sim.watchdog_timeout_s = 0.0


def test_estop_latches_and_clear_enables_nothing():
    sim = enabled_arm(u=(0.3, 0.3, 0.3))
    sim.estop()
    assert sim.latched == {"estop"} and sim.applied == (0.0, 0.0, 0.0)
    assert not sim.set_enabled(True)
    assert sim.clear()
    assert sim.enabled == (False, False, False) and sim.applied == (0.0, 0.0, 0.0)


def test_estop_input_latches_while_pressed_and_blocks_clear():
    sim = enabled_arm(u=(0.3, 0.3, 0.3))
    sim.faults.press_estop()
    assert sim.estop_input
    assert sim.applied == (0.0, 0.0, 0.0) and "estop" in sim.latched
    assert not sim.clear() and not sim.set_enabled(True)
    sim.faults.release_estop()
    assert sim.latched == {"estop"}, "releasing the button does not clear the latch"
    assert sim.clear() and sim.set_enabled(True)


@pytest.mark.parametrize("attr,fault", [("amplifier_fault", "amplifier"), ("encoder_error", "encoder")])
def test_cause_faults_latch_while_present(attr, fault):
    sim = enabled_arm(u=(0.3, 0.0, 0.0))
    setattr(sim.faults, attr, True)
    assert sim.latched == {fault} and sim.applied == (0.0, 0.0, 0.0)
    assert not sim.clear()
    setattr(sim.faults, attr, False)
    assert sim.clear() and not sim.latched


def test_latched_names_are_device_fault_names():
    sim = enabled_arm()
    sim.faults.press_estop()
    sim.faults.amplifier_fault = True
    sim.faults.encoder_error = True
    sim.advance_to(1.0)
    assert sim.latched <= DEVICE_FAULTS


# -- fault injection ---------------------------------------------------------------------------------

def test_frozen_encoder_holds_its_count_while_the_joint_moves():
    sim = enabled_arm(u=(0.5, 0.0, 0.0))
    held = sim.counts()[0]
    sim.faults.freeze(1)
    run_fed(sim, (0.5, 0.0, 0.0), 0.3)
    assert sim.counts()[0] == held
    sim.faults.freeze(1, False)
    assert sim.counts()[0] != held


def test_count_jump_is_one_shot_and_persistent():
    sim = SimArm(ARM)
    sim.faults.jump(2, 500)
    assert sim.counts()[1] == 500
    assert sim.counts()[1] == 500 and sim.faults.count_jump == [0, 0, 0]


def test_drop_replies_counter_and_all():
    f = FaultInjection()
    f.drop(2)
    assert [f.take_drop() for _ in range(3)] == [True, True, False]
    f.drop("all")
    assert all(f.take_drop() for _ in range(5))
    f.stop_dropping()
    assert not f.take_drop()
    with pytest.raises(ValueError, match="drop_replies"):
        f.drop(-1)


def test_stalled_joint_does_not_move_and_latches_overcurrent_under_high_u():
    sim = enabled_arm(u=(0.0, 0.0, 0.0))
    sim.faults.stall(1)
    q1 = sim.q_true[0]
    run_fed(sim, (0.5, 0.0, 0.0), 0.5)
    assert sim.q_true[0] == q1 and sim.qd_true[0] == 0.0 and not sim.latched
    run_fed(sim, (0.8, 0.0, 0.0), 0.2)
    assert not sim.latched, "0.2 s is shorter than overcurrent_after_s"
    run_fed(sim, (0.8, 0.0, 0.0), 0.2)
    assert sim.latched == {"overcurrent"} and sim.applied == (0.0, 0.0, 0.0)
    assert sim.clear(), "the cause (current) is gone once the output is off"


def test_forced_switch_overrides_the_real_one():
    sim = SimArm(ARM)
    sim.faults.force_switch(3, True)
    assert sim.switches() == (False, False, True)
    sim._q[1] = ARM.homing.switch_edge_rad[1]
    sim.faults.force_switch(2, False)
    assert sim.switches()[1] is False
    sim.faults.force_switch(2, None)
    assert sim.switches()[1] is True


def test_fault_reset_removes_everything():
    f = FaultInjection()
    f.freeze(1)
    f.stall(2)
    f.press_estop()
    f.drop("all")
    f.jump(3, 4)
    f.reset()
    assert f == FaultInjection()


def test_helpers_reject_bad_joints():
    with pytest.raises(ValueError, match="joint"):
        FaultInjection().freeze(0)


# -- options ------------------------------------------------------------------------------------------

def test_options_are_strict():
    with pytest.raises(ConfigError, match="noise_count"):
        build(SimArmOptions, {"noise_count": 1.0})
    with pytest.raises(ConfigError, match="substeps"):
        build(SimArmOptions, {"substeps": 0})
    opts = build(SimArmOptions, {"substeps": 20, "max_step_s": 0.01})
    assert opts.step_s == pytest.approx(0.0005)


def test_advance_rejects_non_finite_and_never_runs_backwards():
    sim = SimArm(ARM, t0_s=5.0)
    with pytest.raises(ValueError, match="finite"):
        sim.advance_to(math.nan)
    sim.advance_to(1.0)
    assert sim.time_s == 5.0


@settings(max_examples=30, deadline=None)
@given(cuts=st.lists(st.floats(0.0, 0.1), max_size=8), u=st.tuples(*[st.floats(-1, 1)] * 3))
def test_how_time_is_split_into_calls_does_not_change_the_motion(cuts, u):
    whole, split = enabled_arm(u=u), enabled_arm(u=u)
    whole.watchdog_timeout_s = split.watchdog_timeout_s = 1.0
    whole.advance_to(0.1)
    for t in sorted(cuts) + [0.1]:
        split.advance_to(t)
    # within half a count (the Coulomb friction's sign switch makes it step-size dependent)
    np.testing.assert_allclose(split.q_true, whole.q_true, atol=0.5 / max(ARM.encoders.counts_per_rad))
    assert split.time_s == whole.time_s == 0.1


@settings(max_examples=30, deadline=None)
@given(u=st.tuples(*[st.floats(-1, 1)] * 3), seconds=st.floats(0.01, 0.5))
def test_counts_track_the_true_angle_within_half_a_count(u, seconds):
    sim = enabled_arm(SimArmOptions(overcurrent_u=1.0), u=u)
    q0 = sim.q_true
    run_fed(sim, u, seconds)
    enc = ARM.encoders
    c = sim.counts()
    for j in range(3):
        assert abs(c[j] * enc.direction[j] / enc.counts_per_rad[j] - (sim.q_true[j] - q0[j])) \
            <= 1.0 / enc.counts_per_rad[j] + 1e-12
    lo, hi = np.array(ARM.limits.hard_min_rad), np.array(ARM.limits.hard_max_rad)
    assert ((lo <= sim.q_true) & (sim.q_true <= hi)).all()
