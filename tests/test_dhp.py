"""The DHP controller against a plain numpy implementation of paper-model.md 3.5, hand-computed
steps of the update laws, the actor's sign, the stop rule, the supervisory term and divergence."""
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from config.files import read_yaml, shipped
from config.schema import build
from controller import plant_model as pm
from controller.base import ControllerDiverged, Reference
from controller.dhp import DHPConfig, DHPController, SupervisoryConfig, supervisory_term
from controller.pd import TrackingGains
from controller.rvfl import stratified_uniform

H = 0.01
MODEL = pm.nominal_params()


def reference_step(ctrl: DHPController, q, qd, ref: Reference, h: float, u_offset=None):
    """Section 3.5 literally: full weight vectors, every update written out, numpy throughout.
    ``u_offset``: a hand-over offset U_O [-] (controller/handover.py), a known part of the command
    that the predictive model counts as -h M^-1 U_O in the bracket."""
    cfg = ctrl.config
    actors, critics = ctrl.networks()
    lam = np.array(cfg.gains.lambda_)
    kd = np.array(cfg.gains.k_d)
    e = q - ref.q
    e2 = qd - ref.qd
    s = e2 + lam * e
    m = pm.mass_matrix(MODEL, q)
    bias = pm.coriolis_matrix(MODEL, q, qd) @ qd + pm.friction(MODEL, qd) + pm.gravity(MODEL, q)
    y_f = h * np.linalg.solve(m, bias)
    y_d = h * (ref.qdd - lam * e2)
    sup = cfg.supervisory
    u_s = np.where(np.abs(s) >= sup.phi, (np.array(sup.b) + sup.sigma) * np.sign(s), 0.0)
    offset = np.zeros(3) if u_offset is None else np.asarray(u_offset, dtype=float)
    u_o = -h * np.linalg.solve(m, offset)
    s_a = np.array([actors[j].hidden([1, s[j], e[j], e2[j], ref.q[j], ref.qd[j], q[j], qd[j]]) for j in range(3)])
    s_c = np.array([critics[j].hidden([1, s[j]]) for j in range(3)])
    w_a = np.array([a.output_weights for a in actors])
    w_c = np.array([c.output_weights for c in critics])
    g_a = np.array(cfg.learning_rate_actor)[:, None]
    g_c = np.array(cfg.learning_rate_critic)[:, None]
    r = np.array(cfg.r)
    for it in range(cfg.l_max):
        u_a = (w_a * s_a).sum(axis=1)
        s1 = (1 - kd) * s - y_f - u_a - u_s - u_o
        lam1 = np.array([w_c[j] @ critics[j].hidden([1, s1[j]]) for j in range(3)])
        e_a = -cfg.gamma * lam1
        w_a_next = w_a - e_a[:, None] * g_a * s_a - cfg.k_actor * g_a * w_a
        lam0 = (w_c * s_c).sum(axis=1)
        e_c = lam0 - r * s - cfg.gamma * (1 - kd) * lam1
        w_c = w_c - e_c[:, None] * g_c * s_c - cfg.k_critic * g_c * w_c
        w_a = w_a_next
        if np.all(np.abs(e_a) < cfg.stop_actor_error) and np.all(np.abs(e_c) < cfg.stop_critic_error):
            break
    u_a = (w_a * s_a).sum(axis=1)
    u = -(1 / h) * m @ (u_a + kd * s + u_s - y_d) + offset
    return u, w_a, w_c, e_a, e_c, it + 1


small = st.floats(-1.0, 1.0, allow_nan=False)
angle = st.floats(-2.0, 2.0, allow_nan=False)
vec_of = lambda elem: st.tuples(elem, elem, elem).map(np.array)  # noqa: E731


@settings(max_examples=150, deadline=None)
@given(q=vec_of(angle), qd=vec_of(small), q_d=vec_of(angle), qd_d=vec_of(small), qdd_d=vec_of(small),
       seed=st.integers(0, 2**32 - 1), l_max=st.integers(1, 15), stop_exp=st.floats(-6.0, 0.5),
       w_scale=st.one_of(st.just(0.0), st.floats(1e-3, 2.0)), lr=st.floats(0.01, 0.3),
       n=st.sampled_from([8, 8, 8, 1, 3, 12]))
def test_fast_loop_equals_plain_section_3_5(q, qd, q_d, qd_d, qdd_d, seed, l_max, stop_exp, w_scale, lr, n):
    cfg = DHPConfig(n_neurons=n, l_max=l_max, stop_actor_error=10 ** stop_exp, stop_critic_error=10 ** stop_exp,
                    learning_rate_actor=(lr, 0.1, 0.05), learning_rate_critic=(0.1, lr, 0.2),
                    gains=TrackingGains((1.0, 0.7, 1.5), (1.2, 0.9, 1.4)), r=(1.0, 2.0, 0.5),
                    supervisory=SupervisoryConfig(phi=0.8))
    ctrl = DHPController(cfg, MODEL, seed)
    rng = np.random.default_rng(seed)
    ctrl.set_weights(w_scale * rng.uniform(-1, 1, (3, n)), w_scale * rng.uniform(-1, 1, (3, n)))
    ref = Reference(q_d, qd_d, qdd_d)
    u, w_a, w_c, e_a, e_c, iterations = reference_step(ctrl, q, qd, ref, H)
    out = ctrl.step(q, qd, ref, H)
    assert out.iterations == iterations
    np.testing.assert_allclose(out.u, u, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ctrl.weights()["actor"], w_a, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ctrl.weights()["critic"], w_c, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.actor_error, e_a, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.critic_error, e_c, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.U_A + out.U_PD + out.U_S + out.U_D, out.u, rtol=1e-12, atol=1e-12)
    # The norms the kernel reports are of its own weights: those agree with numpy's norm of the same
    # weights to a few ulps (the kernel sums squares in order, numpy's nrm2 scales; n <= 12 terms, so
    # 1e-13 is ~500 ulps of headroom).  Against the plain reference they can only agree as well as the
    # weights themselves do (rtol 1e-9 above): comparing them at 1e-12 once failed at 1.24e-12.
    own = ctrl.weights()
    np.testing.assert_allclose(out.weight_norms, np.concatenate((np.linalg.norm(own["actor"], axis=1),
                                                                 np.linalg.norm(own["critic"], axis=1))),
                               rtol=1e-13, atol=1e-150)  # numpy's norm underflows for tiny weights
    np.testing.assert_allclose(out.weight_norms, np.concatenate((np.linalg.norm(w_a, axis=1),
                                                                 np.linalg.norm(w_c, axis=1))),
                               rtol=1e-9, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(q=vec_of(angle), qd=vec_of(small), q_d=vec_of(angle), u_last=vec_of(small), seed=st.integers(0, 2**32 - 1),
       w_scale=st.floats(1e-3, 1.0))
def test_the_hand_over_offset_enters_the_predictive_model_and_the_command(q, qd, q_d, u_last, seed, w_scale):
    """With a hand-over, the step equals 3.5 with -h M^-1 U_O beside u_S in the prediction and U_O
    added to u, U_O(0) = u_last - (U_PD + U_D) (controller/handover.py); the weights stay the nets'."""
    ctrl = DHPController(DHPConfig(), MODEL, seed)
    rng = np.random.default_rng(seed)
    ctrl.set_weights(w_scale * rng.uniform(-1, 1, (3, 8)), w_scale * rng.uniform(-1, 1, (3, 8)))
    ref = Reference(q_d, np.zeros(3), np.zeros(3))
    plain = DHPController(DHPConfig(), MODEL, seed).step(q, qd, ref, H)
    offset = u_last - plain.U_PD - plain.U_D
    u, w_a, w_c, _, _, iterations = reference_step(ctrl, q, qd, ref, H, u_offset=offset)
    ctrl.hand_over(u_last, 0.5)
    out = ctrl.step(q, qd, ref, H)
    assert out.iterations == iterations
    np.testing.assert_allclose(out.u, u, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ctrl.weights()["actor"], w_a, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ctrl.weights()["critic"], w_c, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out.U_A + out.U_PD + out.U_S + out.U_D, out.u, rtol=1e-12, atol=1e-12)


def test_two_iterations_from_zero_weights_by_hand():
    cfg = DHPConfig(l_max=2, stop_actor_error=1e-12, stop_critic_error=1e-12)
    ctrl = DHPController(cfg, MODEL, seed=7)
    actors, critics = ctrl.networks()
    q = np.array([0.1, 0.5, -0.8])
    qd = np.array([0.2, -0.1, 0.3])
    ref = Reference(np.array([0.05, 0.45, -0.85]), np.array([0.1, 0.0, 0.2]), np.array([0.0, 0.5, -0.5]))
    out = ctrl.step(q, qd, ref, H)

    s = (qd - ref.qd) + (q - ref.q)  # Lambda = I
    a = 1 - 1.2
    gamma, g, k = 0.5, 0.1, 0.001
    y_f = H * np.linalg.solve(pm.mass_matrix(MODEL, q), np.array(pm.bias_forces(MODEL, q, qd)))
    for j in range(3):
        d_c = critics[j].input_weights  # kappa = 1, beta = 1: S(v) = tanh(v / 2)
        s_c0 = np.tanh(0.5 * (d_c[0] + d_c[1] * s[j]))
        x_a = [1, s[j], q[j] - ref.q[j], qd[j] - ref.qd[j], ref.q[j], ref.qd[j], q[j], qd[j]]
        s_a = np.tanh(0.5 * actors[j].input_weights.T @ x_a)
        # l = 0: every weight is zero, so u_A = lambda^ = e_A = 0 and e_C = -R s.
        w_c1 = g * s[j] * s_c0
        # l = 1: the actor is still zero, the critic now answers.
        s1 = a * s[j] - y_f[j]
        lam1 = w_c1 @ np.tanh(0.5 * (d_c[0] + d_c[1] * s1))
        e_a = -gamma * lam1
        w_a2 = -e_a * g * s_a
        e_c = w_c1 @ s_c0 - s[j] - gamma * a * lam1
        w_c2 = w_c1 - e_c * g * s_c0 - k * g * w_c1
        assert ctrl.weights()["actor"][j] == pytest.approx(w_a2, rel=1e-12, abs=1e-15)
        assert ctrl.weights()["critic"][j] == pytest.approx(w_c2, rel=1e-12, abs=1e-15)
        assert out.actor_error[j] == pytest.approx(e_a, rel=1e-12)
        assert out.critic_error[j] == pytest.approx(e_c, rel=1e-12)
    assert out.iterations == 2
    m = pm.mass_matrix(MODEL, q)
    u_a = np.array([ctrl.weights()["actor"][j] @ np.tanh(0.5 * actors[j].input_weights.T @ [
        1, s[j], q[j] - ref.q[j], qd[j] - ref.qd[j], ref.q[j], ref.qd[j], q[j], qd[j]]) for j in range(3)])
    assert out.U_A == pytest.approx(-(1 / H) * m @ u_a, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("critic_sign", [1.0, -1.0])
def test_actor_update_moves_the_prediction_against_the_critic(critic_sign):
    """lambda^(s^(k+1)) > 0 means the cost rises with s(k+1): the actor must lower s^(k+1)."""
    cfg = DHPConfig(l_max=1, stop_actor_error=1e-12, stop_critic_error=1e-12)
    ctrl = DHPController(cfg, MODEL, seed=3)
    _, critics = ctrl.networks()
    q = np.array([0.0, 0.4, -0.9])
    ref = Reference.hold(q)
    s1_before = -H * np.linalg.solve(pm.mass_matrix(MODEL, q), pm.gravity(MODEL, q))  # W_A = 0, s = 0
    # Critic weights equal to its hidden vector at s^(k+1) make lambda^(s^(k+1)) = |S|^2 > 0.
    w_c = np.array([critic_sign * critics[j].hidden([1, s1_before[j]]) for j in range(3)])
    ctrl.set_weights(np.zeros((3, 8)), w_c)
    out = ctrl.step(q, np.zeros(3), ref, H)
    u_a = -H * np.linalg.solve(pm.mass_matrix(MODEL, q), out.U_A)
    s1_after = s1_before - u_a
    assert np.all(critic_sign * (s1_after - s1_before) < 0)
    assert np.all(critic_sign * out.actor_error < 0)


def test_stop_rule_ends_the_loop_at_the_first_iteration_below_both_limits():
    q = np.array([0.0, 0.4, -0.9])
    ref = Reference(q + 0.01, np.zeros(3), np.zeros(3))
    # From zero weights the first iteration has e_A = 0 and e_C = -R s = -0.01: below 0.02, not below 0.005.
    loose = DHPController(DHPConfig(stop_actor_error=0.02, stop_critic_error=0.02), MODEL, 0)
    assert loose.step(q, np.zeros(3), ref, H).iterations == 1
    tight = DHPController(DHPConfig(stop_actor_error=0.02, stop_critic_error=0.005, l_max=7), MODEL, 0)
    out = tight.step(q, np.zeros(3), ref, H)
    assert out.iterations > 1
    assert np.all(np.abs(out.critic_error) < 0.005) or out.iterations == 7


def test_supervisory_term_switches_at_the_boundary_layer():
    cfg = SupervisoryConfig(phi=0.5, sigma=0.05, b=(0.1, 0.2, 0.3))
    u_s, active = supervisory_term(cfg, (0.5, -0.7, 0.4999))
    assert active == (True, True, False)
    assert u_s == pytest.approx((0.15, -0.25, 0.0))
    ctrl = DHPController(DHPConfig(supervisory=cfg), MODEL, 0)
    q = np.array([0.0, 0.4, -0.9])
    out = ctrl.step(q, np.array([0.6, 0.0, -0.6]), Reference.hold(q), H)
    assert out.supervisory_active.tolist() == [True, False, True]
    expected = -(1 / H) * pm.mass_matrix(MODEL, q) @ np.array([0.15, 0.0, -0.35])
    assert out.U_S == pytest.approx(expected, rel=1e-12)


def test_absurd_learning_rate_raises_a_typed_error_and_keeps_the_last_sound_weights():
    cfg = DHPConfig(learning_rate_actor=(500.0,) * 3, learning_rate_critic=(500.0,) * 3, weight_bound=50.0)
    ctrl = DHPController(cfg, MODEL, 0)
    q = np.array([0.0, 0.4, -0.9])
    ref = Reference(q + 0.05, np.zeros(3), np.zeros(3))
    with pytest.raises(ControllerDiverged) as info:
        for _ in range(50):
            before = ctrl.weight_trace()
            ctrl.step(q, np.zeros(3), ref, H)
    assert "weights joint" in info.value.quantity
    assert info.value.bound == 50.0 or not math.isfinite(info.value.value)
    assert np.array_equal(ctrl.weight_trace(), before)
    ctrl.reset()
    assert not ctrl.weight_trace().any()


def test_non_finite_measurement_is_a_typed_error():
    ctrl = DHPController(DHPConfig(), MODEL, 0)
    with pytest.raises(ControllerDiverged, match="input q joint 3"):
        ctrl.step(np.array([0.0, 0.0, math.inf]), np.zeros(3), Reference.hold(np.zeros(3)), H)


def _outcome(ctrl: DHPController, q, qd, ref: Reference, h):
    """What one step gives (every output's bits, or the exception) and the state it leaves."""
    try:
        out = ctrl.step(q, qd, ref, h)
        result = tuple(np.asarray(getattr(out, k)).tobytes() for k in (
            "u", "U_A", "U_PD", "U_S", "U_D", "e", "e2", "s", "actor_error", "critic_error", "weight_norms",
            "supervisory_active")) + (out.iterations,)
    except (ControllerDiverged, ValueError) as exc:
        result = (type(exc).__name__, str(exc))
    offset = ctrl._offset
    return result, ctrl.weight_trace().tobytes(), None if offset is None or not offset.started else \
        offset.running()[0].tobytes()


magnitude = st.one_of(st.floats(-2.0, 2.0), st.floats(-1e308, 1e308), st.sampled_from(
    [1e300, -1e300, 9.9e299, 1.7e308, -1.7e308, math.inf, -math.inf, math.nan, 0.0, -0.0]))


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning",
                            "ignore:invalid value encountered:RuntimeWarning")   # law_inputs' sum of huge values
@settings(max_examples=150, deadline=None)
@given(values=st.lists(st.tuples(magnitude, magnitude, magnitude), min_size=5, max_size=5),
       h=st.sampled_from([H, 0.001, 1, 0.0, -H, math.nan, math.inf]), hand_over=st.booleans(), steps=st.integers(1, 3))
def test_the_kernel_s_input_filter_gives_the_verdicts_and_floats_of_law_inputs(values, h, hand_over, steps):
    """Five float64 arrays go to the kernel unconverted, which takes them only below 1e300 (no sum
    of them can overflow); anything else goes through law_inputs first.  Lists (always the
    law_inputs path) and arrays must give the same outputs, errors and states, huge values too."""
    ctrls = [DHPController(DHPConfig(), MODEL, 3) for _ in range(2)]
    for ctrl in ctrls:
        ctrl.set_weights(np.full((3, 8), 0.01), np.full((3, 8), -0.02))
        if hand_over:
            ctrl.hand_over([0.1, -0.2, 0.3], 0.05)
    for k in range(steps):
        rows = [np.array(v) * (1.0 if k == steps - 1 else 1e-300) for v in values]   # the last one as drawn
        fast = _outcome(ctrls[0], rows[0], rows[1], Reference(rows[2], rows[3], rows[4]), h)
        lists = [r.tolist() for r in rows]
        plain = _outcome(ctrls[1], lists[0], lists[1], Reference(*lists[2:]), h)
        assert fast == plain


def test_set_weights_rejects_bad_shapes_and_values():
    ctrl = DHPController(DHPConfig(), MODEL, 0)
    with pytest.raises(ValueError, match="shape"):
        ctrl.set_weights(np.zeros((3, 7)), np.zeros((3, 8)))
    with pytest.raises(ValueError, match="finite"):
        ctrl.set_weights(np.full((3, 8), np.nan), np.zeros((3, 8)))
    with pytest.raises(ValueError, match="weight_bound"):
        ctrl.set_weights(np.full((3, 8), 100.0), np.zeros((3, 8)))


def test_a_config_built_in_code_without_internal_iterations_is_refused():
    """The schema refuses l_max = 0; a DHPConfig built in code must be refused too: with no
    iteration the step's kernel would report an unsound step as 0, "inputs not taken", run a
    second time (advancing a hand-over offset twice) and skip the divergence checks."""
    with pytest.raises(ValueError, match="l_max must be at least 1"):
        DHPController(DHPConfig(l_max=0), MODEL, 0)


def test_shipped_yaml_builds_and_equals_the_documented_defaults():
    assert build(DHPConfig, read_yaml(shipped("controllers/dhp.yaml"))) == DHPConfig()


@pytest.mark.parametrize("draw", ["uniform", "stratified"])
def test_input_weights_follow_the_configured_draw_in_the_documented_order_and_learning_starts_at_zero(draw):
    ctrl = DHPController(replace(DHPConfig(), input_weight_draw=draw), MODEL, seed=11)
    rng = np.random.default_rng(11)
    actors, critics = ctrl.networks()
    for actor, critic in zip(actors, critics):     # actor 1, critic 1, actor 2, ...: one generator
        for net, n_inputs in ((actor, 8), (critic, 2)):
            expected = (rng.uniform(-1.0, 1.0, size=(n_inputs, 8)) if draw == "uniform"
                        else stratified_uniform(rng, n_inputs, 8, (-1.0, 1.0)))
            assert np.array_equal(net.input_weights, expected)
    w = ctrl.weights()
    assert not w["actor"].any() and not w["critic"].any()


def test_the_default_draw_is_uniform_and_a_stratified_one_differs():
    assert DHPConfig().input_weight_draw == "uniform"
    stratified = replace(DHPConfig(), input_weight_draw="stratified")
    uni = DHPController(DHPConfig(), MODEL, seed=0).networks()[0][0].input_weights
    strat = DHPController(stratified, MODEL, seed=0).networks()[0][0].input_weights
    assert not np.array_equal(uni, strat)
