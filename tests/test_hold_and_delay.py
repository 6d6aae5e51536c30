"""The daemon's hold law (controller/hold.py) and the actuator-delay compensation
(controller/delay_compensation.py), each in a closed loop on the RK4 plant."""
from collections import deque

import numpy as np
import pytest

from controller import plant_model
from controller.base import Reference
from controller.delay_compensation import DelayCompensated, shifted_reference
from controller.factory import ControllersConfig, make_controller, make_hold_controller
from controller.hold import HoldController
from controller.pd import PDController

H = 0.01
Q_S = np.array([0.0, 0.4, -0.9])
TRUTH = plant_model.nominal_params()


def hold_loop(ctrl, *, steps=300, delay=0, differenced=False, model_truth=TRUTH):
    """Hold Q_S from rest; returns (final q, the u of the last 100 steps)."""
    q, qd = Q_S.copy(), np.zeros(3)
    q_prev = q.copy()
    queue = deque([np.zeros(3)] * delay)
    us = []
    for _ in range(steps):
        v = (q - q_prev) / H if differenced else qd
        out = ctrl.step(q, v, Reference.hold(Q_S), H)
        queue.append(out.u)
        u = np.clip(queue.popleft(), -1.0, 1.0)  # the driver's saturation
        q_prev = q.copy()
        q, qd = plant_model.rk4_step(model_truth, q, qd, u, H)
        us.append(out.u)
        assert np.isfinite(q).all()
    return q, np.array(us[-100:])


def test_hold_law_removes_the_pd_gravity_sag():
    cfg = ControllersConfig()
    q_pd, _ = hold_loop(PDController(cfg.pd, TRUTH))
    q_hold, _ = hold_loop(HoldController(cfg.pd, TRUTH))
    sag_pd = np.abs(q_pd - Q_S).max()
    sag_hold = np.abs(q_hold - Q_S).max()
    assert sag_pd > 0.02            # the article's PD has no integral action
    assert sag_hold < 0.1 * sag_pd  # the gravity feed-forward takes it away


def test_hold_law_parts_add_up_and_gravity_is_in_u_d():
    ctrl = HoldController(ControllersConfig().pd, TRUTH)
    out = ctrl.step(Q_S, np.zeros(3), Reference.hold(Q_S), H)
    np.testing.assert_allclose(out.U_A + out.U_PD + out.U_S + out.U_D, out.u, atol=1e-15)
    np.testing.assert_allclose(out.u, plant_model.gravity(TRUTH, Q_S), atol=1e-12)  # at rest on target


@pytest.mark.parametrize("differenced", [False, True])
def test_one_sample_delay_destabilises_the_article_gains_and_the_prediction_cures_it(differenced):
    cfg = ControllersConfig()
    article = HoldController(cfg.pd, TRUTH)            # the hold law with the article's K_D = 1.2
    _, u_plain = hold_loop(article, delay=1, differenced=differenced)
    compensated = DelayCompensated(HoldController(cfg.pd, TRUTH), TRUTH, 1, cfg.pd.gains.lambda_, differenced)
    _, u_comp = hold_loop(compensated, delay=1, differenced=differenced)
    assert u_plain.std(axis=0).max() > 0.2     # K_D = 1.2 with z^-1: a growing or limit-cycle oscillation
    assert u_comp.std(axis=0).max() < 0.02     # predicted state: quiet hold


def test_the_hold_gains_tolerate_a_period_of_delay_without_prediction():
    # A late cycle on a loaded PC is an unplanned delay that no prediction knows about.
    q, u = hold_loop(make_hold_controller(ControllersConfig(), TRUTH), delay=1, differenced=True)
    assert u.std(axis=0).max() < 0.02
    assert np.abs(q - Q_S).max() < 0.005


def test_reported_errors_are_measured_not_predicted():
    cfg = ControllersConfig()
    ctrl = make_controller("pd", cfg, TRUTH, seed=0, delay_steps=1)
    q = Q_S + np.array([0.01, -0.02, 0.03])
    qd = np.array([0.1, 0.0, -0.1])
    ref = Reference(Q_S, np.array([0.2, 0.0, 0.0]), np.zeros(3))
    out = ctrl.step(q, qd, ref, H)
    np.testing.assert_allclose(out.e, q - ref.q)
    np.testing.assert_allclose(out.e2, qd - ref.qd)
    np.testing.assert_allclose(out.s, out.e2 + np.array(cfg.pd.gains.lambda_) * out.e)


def test_reset_forgets_the_commands_in_flight_and_is_deterministic():
    cfg = ControllersConfig()
    ctrl = make_controller("dhp", cfg, TRUTH, seed=3, delay_steps=1)
    assert isinstance(ctrl, DelayCompensated) and ctrl.name == "dhp"
    ref = Reference(Q_S, np.array([0.1, 0.1, -0.1]), np.zeros(3))
    first = [ctrl.step(Q_S, np.zeros(3), ref, H).u.copy() for _ in range(5)]
    ctrl.reset()
    again = [ctrl.step(Q_S, np.zeros(3), ref, H).u.copy() for _ in range(5)]
    for a, b in zip(first, again):
        assert np.array_equal(a, b)


def test_shifted_reference_is_exact_for_constant_acceleration():
    ref = Reference(np.array([0.1, 0.2, 0.3]), np.array([1.0, -1.0, 0.5]), np.array([2.0, 0.0, -4.0]))
    later = shifted_reference(ref, 0.01)
    np.testing.assert_allclose(later.q, ref.q + 0.01 * ref.qd + 0.5e-4 * ref.qdd)
    np.testing.assert_allclose(later.qd, ref.qd + 0.01 * ref.qdd)


def test_negative_delay_is_refused():
    with pytest.raises(ValueError, match="delay_steps"):
        make_controller("pd", ControllersConfig(), TRUTH, seed=0, delay_steps=-1)


def test_adopt_history_takes_the_commands_in_flight_and_shift_frame_moves_the_last_position():
    cfg = ControllersConfig()
    hold = make_hold_controller(cfg, TRUTH, delay_steps=1, differenced_velocity=True)
    tracker = make_controller("pd", cfg, TRUTH, seed=0, delay_steps=1, differenced_velocity=True)
    for k in range(3):
        hold.step(Q_S + 0.001 * k, np.zeros(3), Reference.hold(Q_S), H)
    tracker.adopt_history(hold)
    assert [u.tolist() for u in tracker._history] == [u.tolist() for u in hold._history]
    assert np.array_equal(tracker._q_prev, hold._q_prev)
    q_prev = hold._q_prev.copy()
    history = [u.copy() for u in hold._history]
    hold.shift_frame(1, 0.25)
    assert hold._q_prev[1] == q_prev[1] + 0.25 and hold._q_prev[0] == q_prev[0]
    assert all(np.array_equal(a, b) for a, b in zip(hold._history, history))
    with pytest.raises(ValueError, match="delay"):
        make_controller("pd", cfg, TRUTH, seed=0, delay_steps=2).adopt_history(hold)
