"""The hold law's integrator (controller/hold.py), the settled start (daemon/settle.py) and the
bumpless hand-over to a tracking controller (controller/handover.py, daemon/activity.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from support.daemon_rig import DaemonRig, short_move

from controller import plant_model
from controller.arm import ArmConfig
from controller.base import Reference
from controller.factory import ControllersConfig, make_controller
from controller.handover import HandOverOffset
from controller.hold import HoldConfig, HoldController, IntegralConfig, hold_law
from controller.plants import PlantOptions
from daemon.loop import LoopConfig
from daemon.safety import SafetyConfig, State
from daemon.settle import Settle, SettleRule
from daemon.telemetry import PHASE_TRAJECTORY
from daemon.velocity import VelocityEstimator, count_noise_warning, filter_gain

H = 0.01
Q_S = np.array([0.0, 0.4, -0.9])
MODEL = plant_model.nominal_params()
CFG = ControllersConfig()


def hold(**integral) -> HoldController:
    return HoldController(HoldConfig(integral=IntegralConfig(**integral)), MODEL)


def blocked_steps(ctrl: HoldController, error_rad: float, n: int) -> list[np.ndarray]:
    """``n`` steps of an arm that cannot move, ``error_rad`` off the reference on every joint."""
    ref = Reference.hold(Q_S - error_rad)
    return [ctrl.step(Q_S, np.zeros(3), ref, H).u for _ in range(n)]


# ------------------------------------------------------------------ integrator

def test_the_integrator_winds_up_to_its_bound_and_no_further():
    ctrl = hold(limit_u=(0.05, 0.1, 0.02))
    blocked_steps(ctrl, 0.01, 2000)             # s = Lambda e = 0.02 rad/s, held for 20 s
    np.testing.assert_array_equal(ctrl.integral_u, [-0.05, -0.1, -0.02])
    before = ctrl.integral_u
    blocked_steps(ctrl, 0.01, 100)
    np.testing.assert_array_equal(ctrl.integral_u, before)


def test_no_integration_outside_the_zone():
    ctrl = hold(zone_rad=(0.05, 0.05, 0.05))
    blocked_steps(ctrl, 0.08, 200)
    np.testing.assert_array_equal(ctrl.integral_u, 0.0)


def test_the_integral_is_part_of_u_and_reported_in_u_d():
    ctrl = hold()
    blocked_steps(ctrl, 0.01, 50)
    u_i = ctrl.integral_u
    out = ctrl.step(Q_S, np.zeros(3), Reference.hold(Q_S - 0.01), H)
    plain = HoldController(HoldConfig(integral=IntegralConfig(k_i=(0.0, 0.0, 0.0))), MODEL)
    base = plain.step(Q_S, np.zeros(3), Reference.hold(Q_S - 0.01), H)
    np.testing.assert_allclose(out.u - base.u, u_i, atol=1e-15)
    np.testing.assert_allclose(out.U_A + out.U_PD + out.U_S + out.U_D, out.u, atol=1e-15)


def test_reset_zeroes_and_restarts_the_integrator():
    ctrl = hold()
    blocked_steps(ctrl, 0.01, 50)
    ctrl.freeze(True)
    assert np.abs(ctrl.integral_u).max() > 0.0
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.integral_u, 0.0)
    assert not ctrl.frozen


def test_a_frozen_integrator_keeps_its_value_and_still_acts():
    ctrl = hold()
    blocked_steps(ctrl, 0.001, 5)                   # well inside the bound
    ctrl.freeze(True)
    u_i = ctrl.integral_u
    assert 0.0 < np.abs(u_i).min() and np.abs(u_i).max() < 0.1
    us = blocked_steps(ctrl, 0.001, 50)
    np.testing.assert_array_equal(ctrl.integral_u, u_i)
    np.testing.assert_array_equal(us[0], us[-1])      # nothing changes while frozen
    ctrl.freeze(False)
    blocked_steps(ctrl, 0.001, 1)
    assert np.all(np.abs(ctrl.integral_u) > np.abs(u_i))


def test_the_integrator_removes_the_sag_of_a_wrong_model():
    """On the H1 plant the H2 model's gravity is off by up to 0.04: the PD + feed-forward law sags
    by millimetres of radian, the integral law settles inside 0.5 mrad."""
    truth = plant_model.nominal_params("H1")

    def final_error(ctrl: HoldController) -> float:
        q, qd = Q_S.copy(), np.zeros(3)
        for _ in range(800):
            out = ctrl.step(q, qd, Reference.hold(Q_S), H)
            q, qd = plant_model.rk4_step(truth, q, qd, out.u, H)
        return float(np.abs(q - Q_S).max())

    assert final_error(hold(k_i=(0.0, 0.0, 0.0))) > 0.003
    assert final_error(hold()) < 0.0005


def test_hold_law_finds_the_law_inside_its_delay_wrapper():
    holder = make_controller("pd", CFG, MODEL, 0)
    assert hold_law(holder) is None
    from controller.factory import make_hold_controller
    wrapped = make_hold_controller(CFG, MODEL, delay_steps=1)
    assert isinstance(hold_law(wrapped), HoldController)


def test_the_loop_resets_the_integrator_on_every_enable_and_freezes_it_while_braking():
    rig = DaemonRig(plant=PlantOptions(name="h1"))
    try:
        law = hold_law(rig.loop.activity.holder)
        assert law is not None
        assert rig.request("start").ok
        rig.cycles(200)
        wound = law.integral_u
        assert np.abs(wound).max() > 0.01          # the H1 plant's gravity error
        assert rig.request("run", trajectory=short_move(rig, (0.3, 0.0, 0.0)), controller="pd").ok
        rig.run_until(lambda: rig.loop.phase == 2, 2000)
        rig.cycles(20)
        assert rig.request("stop").ok and rig.state is State.STOPPING
        frozen = law.integral_u
        rig.run_until(lambda: rig.state is State.ENABLED, 300)
        assert law.frozen is False                  # holding again: integrating
        rig.cycles(1)
        assert rig.request("stop").ok and rig.state is State.DISABLED
        resets: list[np.ndarray] = []
        reset = law.reset

        def recording_reset() -> None:
            reset()
            resets.append(law.integral_u)
        law.reset = recording_reset                  # type: ignore[method-assign]
        assert rig.request("start").ok
        assert len(resets) == 1 and not np.any(resets[0])        # reset on enable ...
        assert np.abs(law.integral_u).max() < np.abs(frozen).max()   # ... then one step from zero
    finally:
        rig.close()


def test_the_integrator_does_not_change_while_the_arm_brakes():
    rig = DaemonRig(plant=PlantOptions(name="h1"))
    try:
        law = hold_law(rig.loop.activity.holder)
        assert law is not None and rig.request("start").ok
        rig.cycles(100)
        assert rig.request("run", trajectory=short_move(rig, (0.6, 0.0, 0.0)), controller="pd").ok
        rig.cycles(120)                              # approaching: the hold law moves the arm
        assert rig.request("stop").ok and rig.state is State.STOPPING
        values = []
        while rig.state is State.STOPPING:
            values.append(law.integral_u)
            rig.cycles(1)
        assert len(values) > 10 and all(np.array_equal(v, values[0]) for v in values)
    finally:
        rig.close()


# ------------------------------------------------------------------ settled start

def rule(**kw) -> SettleRule:
    args = dict(position_tolerance_rad=0.001, velocity_tolerance_rad_s=0.01, settled_s=0.05, timeout_s=1.0,
                t0_s=10.0)
    args.update(kw)
    return SettleRule(**args)  # type: ignore[arg-type]


def test_settled_only_after_the_whole_window_inside():
    r = rule()
    inside, zero = (0.0005, -0.0009, 0.0), (0.0, 0.005, -0.009)
    assert r.update(9.99, (0, 0, 0), (0, 0, 0)).state is Settle.WAITING      # before the approach ends
    states = [r.update(10.0 + 0.01 * k, inside, zero).state for k in range(7)]
    assert states == [Settle.WAITING] * 5 + [Settle.SETTLED] * 2


def test_a_sample_outside_restarts_the_window():
    r = rule()
    for k in range(4):
        assert r.update(10.0 + 0.01 * k, (0, 0, 0), (0, 0, 0)).state is Settle.WAITING
    assert r.update(10.04, (0, 0, 0), (0, 0.02, 0)).state is Settle.WAITING   # too fast
    assert [r.update(10.05 + 0.01 * k, (0, 0, 0), (0, 0, 0)).state for k in range(6)][-1] is Settle.SETTLED
    assert r.update(10.10, (0, 0, 0), (0, 0, 0)).state is Settle.SETTLED


@pytest.mark.parametrize("e, qd, words", [((0, 0, 0.002), (0, 0, 0), "joint 3 |e| = 0.00200 rad > 0.001 rad"),
                                          ((0, 0, 0), (0.5, 0, 0), "joint 1 |q'| = 0.5000 rad/s > 0.01 rad/s"),
                                          ((0, math.nan, 0), (0, 0, 0), "joint 2 |e| = nan")])
def test_a_start_that_never_settles_is_refused_with_the_reason(e, qd, words):
    r = rule()
    verdicts = [r.update(10.0 + 0.01 * k, e, qd) for k in range(102)]
    assert all(v.state is Settle.WAITING for v in verdicts[:100])
    assert verdicts[-1].state is Settle.TIMED_OUT
    assert words in verdicts[-1].reason and "within 1 s" in verdicts[-1].reason


def test_one_encoder_count_of_velocity_noise_is_allowed_above_the_tolerance():
    """At 1 kHz a joint at rest that flickers by one count shows |q'| = 0.154 rad/s (joint 3):
    inside with that count's allowance, outside with two counts, and the reason names the count."""
    count = (0.123, 0.1538, 0.1538)
    r = rule(settled_s=0.0)
    assert r.update(10.0, (0, 0, 0), (0, 0, 0.1538)).state is Settle.WAITING            # no allowance given
    assert r.update(10.001, (0, 0, 0), (0, 0, 0.1538), count).state is Settle.SETTLED
    r = rule(timeout_s=0.002)
    verdicts = [r.update(10.0 + 0.001 * k, (0, 0, 0), (0, 0, 2 * 0.1538), count) for k in range(4)]
    assert verdicts[-1].state is Settle.TIMED_OUT
    assert "joint 3 |q'| = 0.3076 rad/s > 0.01 rad/s + 0.1538 rad/s (one encoder count)" in verdicts[-1].reason


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0.0, 0.5), min_size=3, max_size=3), st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3))
def test_the_velocity_bound_is_the_tolerance_plus_one_count_on_every_joint(count, qd):
    """Settled (with settled_s = 0) exactly when every |q'| <= tolerance + that joint's count."""
    r = rule(settled_s=0.0)
    inside = all(abs(v) <= 0.01 + c for v, c in zip(qd, count))
    assert (r.update(10.0, (0, 0, 0), qd, count).state is Settle.SETTLED) is inside


def test_a_1_khz_run_on_differenced_counts_settles_and_tracks():
    """The loop at 1 kHz with velocity from counts (as on every real device): the approach ends
    in tracking, not in "not_settled" (the shipped 0.05 rad/s is a third of one count's noise)."""
    rig = DaemonRig(loop=LoopConfig(period_s=0.001, gc_freeze=False), report_velocity=False)
    try:
        assert rig.request("start").ok
        assert rig.request("run", trajectory=short_move(rig, (0.05, 0.04, -0.04)), controller="dhp").ok
        rig.run_until(lambda: rig.loop.phase == PHASE_TRAJECTORY or rig.loop.status().run is None, 12_000)
        assert rig.loop.status().run is not None, rig.loop.status().last_result.end_reason
        assert rig.loop.phase == PHASE_TRAJECTORY and rig.state is State.RUNNING
    finally:
        rig.close()


def test_the_loop_refuses_a_run_whose_start_does_not_settle():
    """A tolerance no arm meets: the run ends as a category-2 stop naming the joint, holding."""
    rig = DaemonRig(safety=SafetyConfig(start_position_tolerance_rad=1e-9, start_settle_timeout_s=0.3))
    try:
        assert rig.request("start").ok
        assert rig.request("run", trajectory=short_move(rig), controller="dhp").ok
        rig.run_until(lambda: rig.loop.status().run is None, 400)
        reason = rig.loop.status().last_result.end_reason
        assert reason.startswith("not_settled: ") and "joint" in reason and "within 0.3 s" in reason
        assert rig.state is State.ENABLED and rig.loop.phase != 2
    finally:
        rig.close()


# ------------------------------------------------------------------ hand-over

U_LAST = np.array([0.01, 0.17, 0.05])


def test_the_hand_over_offset_starts_at_the_difference_and_decays():
    off = HandOverOffset(U_LAST, 0.5)
    first = off.take(np.array([0.001, 0.002, -0.003]), H)
    np.testing.assert_allclose(first, U_LAST - [0.001, 0.002, -0.003], rtol=0, atol=1e-16)
    second = off.take(np.zeros(3), H)              # later steps ignore the PD part
    np.testing.assert_allclose(second, first * math.exp(-H / 0.5), rtol=1e-15)
    for bad in ((0.1, 0.2), (0.0, math.inf, 0.0)):
        with pytest.raises(ValueError):
            HandOverOffset(bad, 0.5)
    with pytest.raises(ValueError):
        HandOverOffset(U_LAST, 0.0)


@pytest.mark.parametrize("name", ["pd", "mnn", "dhp"])
def test_every_controller_continues_the_last_command_then_learns_from_zero(name):
    """PD and MNN continue it exactly; DHP up to its actor's first output (|U_A| of a first step
    from zero weights, here < 1e-3).  The offset sits outside the networks: DHP's and the MNN's
    output weights are still zero before the first step."""
    ctrl = make_controller(name, CFG, MODEL, seed=0)
    ctrl.hand_over(U_LAST, 0.5)
    assert not np.any(ctrl.weight_trace())
    q, qd = Q_S + 1e-4, np.array([0.0, 2e-3, -1e-3])
    out = ctrl.step(q, qd, Reference.hold(Q_S), H)
    np.testing.assert_allclose(out.U_A + out.U_PD + out.U_S + out.U_D, out.u, atol=1e-15)
    bound = 1e-15 if name != "dhp" else 1e-3
    assert np.abs(out.u - U_LAST - out.U_A).max() <= 1e-15
    assert np.abs(out.u - U_LAST).max() <= bound
    later = [ctrl.step(q, qd, Reference.hold(Q_S), H) for _ in range(300)]
    ctrl.reset()                                   # a reset forgets the offset too
    plain = make_controller(name, CFG, MODEL, seed=0)
    np.testing.assert_array_equal(ctrl.step(q, qd, Reference.hold(Q_S), H).u,
                                  plain.step(q, qd, Reference.hold(Q_S), H).u)
    assert len(later) == 300


@pytest.mark.parametrize("controller", ["pd", "dhp"])
def test_the_hand_over_in_the_loop_is_continuous(controller):
    """Through the daemon's loop on the rigid-body plant: the first tracking command is within
    1e-3 of the hold law's last command (PD: within rounding), where dropping the hold law's
    feed-forward and integral would jump by the gravity (> 0.1)."""
    rig = DaemonRig(plant=PlantOptions(name="rigid-body"))
    try:
        assert rig.request("start").ok
        assert rig.request("run", trajectory=short_move(rig), controller=controller).ok
        rig.run_until(lambda: rig.loop.status().run is None, 3000)
        assert rig.loop.status().last_result.end_reason == "finished"
        rig.loop.drain_telemetry()
        data = rig.loop.last_session.data()
        k = int(np.flatnonzero(data["phase"] == 2)[0])
        first, last_hold = data["u_ctrl"][k], data["u_ctrl"][k - 1]
        assert data["phase"][k - 1] == 1
        jump = np.abs(first - last_hold).max()
        assert jump <= (1e-12 if controller == "pd" else 1e-3)
        assert np.abs(last_hold[1]) > 0.1
        assert np.abs(data["e"][k]).max() < 0.001         # the settled start
    finally:
        rig.close()


def test_differenced_counts_too_noisy_for_the_period_are_named_at_start():
    """The loop names the setting (the service logs it) when one count reads as more than the
    settled start's tolerance: 1 kHz unfiltered or with a filter too high to help; not at the
    article's 100 Hz, not with 50 Hz at 1 kHz, not when the device measures velocity."""
    counts = ArmConfig().encoders.counts_per_rad
    words = count_noise_warning(counts, 0.001, 0.0, 0.05)
    assert words is not None and "loop.velocity_filter_hz is 0 at a 1 ms period" in words and "0.154 rad/s" in words
    words = count_noise_warning(counts, 0.001, 5000.0, 0.05)
    assert words is not None and "loop.velocity_filter_hz = 5000 at a 1 ms period" in words
    assert count_noise_warning(counts, 0.01, 0.0, 0.05) is None
    assert count_noise_warning(counts, 0.001, 50.0, 0.05) is None
    for period, filter_hz, measured, warned in ((0.001, 0.0, False, True), (0.001, 50.0, False, False),
                                                (0.001, 0.0, True, False), (0.01, 0.0, False, False)):
        rig = DaemonRig(loop=LoopConfig(period_s=period, velocity_filter_hz=filter_hz, gc_freeze=False),
                        report_velocity=measured)
        try:
            events = [event for event, _ in rig.loop.setup_warnings]
            assert events == (["velocity_count_noise"] if warned else []), (period, filter_hz, measured)
        finally:
            rig.close()


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 2000.0), st.floats(1e-4, 0.02))
def test_one_counts_flicker_reads_at_most_the_allowance_in_the_filtered_estimate(filter_hz, dt):
    """A joint at rest whose angle steps by one count and back: no sample of the estimate exceeds
    the count's allowance (Measurement.qd_resolution = filter gain x count / dt)."""
    count = 1.0 / 6503.6
    est = VelocityEstimator(dt, filter_hz)
    allowance = filter_gain(filter_hz, dt) * count / dt
    peak = 0.0
    for q in [0.0, 0.0, count, 0.0, count, count, 0.0, 0.0]:
        qd = est.update((0.0, q, 0.0), None, dt)
        peak = max(peak, abs(float(qd[1])))
    assert peak <= allowance * (1 + 1e-12)
