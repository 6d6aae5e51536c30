"""Properties of the Lagrange model (paper-model.md 1.3) and of its two integrators (1.3, 2.2)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from controller import plant_model as pm

angles = st.floats(-3.2, 3.2, allow_nan=False)
vels = st.floats(-3.0, 3.0, allow_nan=False)
drives = st.floats(-1.0, 1.0, allow_nan=False)
vec_q = st.tuples(angles, angles, angles)
vec_v = st.tuples(vels, vels, vels)
vec_u = st.tuples(drives, drives, drives)
variants = st.sampled_from(["H2", "H1"])


@st.composite
def param_sets(draw) -> pm.PlantParams:
    """Nominal or load parameters under either variant."""
    variant = draw(variants)
    return pm.load_params(variant) if draw(st.booleans()) else pm.nominal_params(variant)


def smooth(params: pm.PlantParams) -> pm.PlantParams:
    """The same model without Coulomb friction (p11..p13 = 0): the right-hand side is then smooth."""
    return pm.PlantParams(params.p[:10] + (0.0, 0.0, 0.0), params.variant, params.g_m_s2)


def mdot(params: pm.PlantParams, q, qd, eps: float = 1e-6) -> np.ndarray:
    """dM/dt = sum_i dM/dq_i q'_i by a central difference of M along q'."""
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    return (pm.mass_matrix(params, q + eps * qd) - pm.mass_matrix(params, q - eps * qd)) / (2 * eps)


@settings(max_examples=300, deadline=None)
@given(vec_q, variants, st.booleans())
def test_mass_matrix_symmetric_positive_definite(q, variant, loaded):
    params = pm.load_params(variant) if loaded else pm.nominal_params(variant)
    m = pm.mass_matrix(params, q)
    assert np.allclose(m, m.T)
    assert np.linalg.eigvalsh(m).min() > 0.0


@settings(max_examples=200, deadline=None)
@given(param_sets(), vec_q, vec_v)
def test_mdot_minus_two_c_is_skew_symmetric(params, q, qd):
    n = mdot(params, q, qd) - 2.0 * pm.coriolis_matrix(params, q, qd)
    assert np.abs(n + n.T).max() < 1e-8


@settings(max_examples=200, deadline=None)
@given(param_sets(), vec_q, vec_v)
def test_coriolis_matrix_times_qd_equals_the_fast_bias_path(params, q, qd):
    c_qd = pm.coriolis_matrix(params, q, qd) @ np.asarray(qd)
    fast = np.array(pm.bias_forces(params, q, qd)) - pm.friction(params, qd) - pm.gravity(params, q)
    np.testing.assert_allclose(fast, c_qd, rtol=0, atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(param_sets(), vec_q, vec_v)
def test_coriolis_term_follows_from_lagrange_equations(params, q, qd):
    """C q' = M' q' - 1/2 d/dq (q'^T M q'), both by finite differences of M (independent of the
    hand-derived Christoffel symbols)."""
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    eps = 1e-6
    grad_t = np.zeros(3)
    for i in range(3):
        dq = np.zeros(3)
        dq[i] = eps
        grad_t[i] = (qd @ pm.mass_matrix(params, q + dq) @ qd - qd @ pm.mass_matrix(params, q - dq) @ qd) / (2 * eps)
    expected = mdot(params, q, qd) @ qd - 0.5 * grad_t
    np.testing.assert_allclose(pm.coriolis_matrix(params, q, qd) @ qd, expected, rtol=0, atol=1e-8)


@settings(max_examples=100, deadline=None)
@given(param_sets(), vec_q)
def test_gravity_is_the_gradient_of_the_potential(params, q):
    q = np.asarray(q, float)
    eps = 1e-6
    grad = [(pm.potential_energy(params, q + eps * np.eye(3)[i]) - pm.potential_energy(params, q - eps * np.eye(3)[i]))
            / (2 * eps) for i in range(3)]
    np.testing.assert_allclose(pm.gravity(params, q), grad, rtol=0, atol=1e-8)


@settings(max_examples=200, deadline=None)
@given(param_sets(), vec_q, vec_v, vec_u, st.one_of(st.none(), st.tuples(drives, drives, drives)))
def test_forward_dynamics_solves_the_equation_of_motion(params, q, qd, u, tau_d):
    qdd = pm.forward_dynamics(params, q, qd, u, tau_d)
    lhs = pm.mass_matrix(params, q) @ qdd
    rhs = (np.asarray(u) - pm.coriolis_matrix(params, q, qd) @ np.asarray(qd) - pm.friction(params, qd)
           - pm.gravity(params, q) - (np.zeros(3) if tau_d is None else np.asarray(tau_d)))
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-10)
    np.testing.assert_allclose(pm.inverse_mass_times(params, q, pm.mass_times(params, q, qd)), qd, atol=1e-10)


def test_friction_signs_and_the_rest_state():
    params = pm.nominal_params()
    p = params.p
    np.testing.assert_allclose(pm.friction(params, (0.5, -0.5, 0.0)),
                               [p[7] * 0.5 + p[10], -p[8] * 0.5 - p[11], 0.0])
    # At rest under a drive that exactly balances gravity nothing accelerates.
    q = (0.3, 0.4, -0.9)
    np.testing.assert_allclose(pm.forward_dynamics(params, q, (0, 0, 0), pm.gravity(params, q)), 0.0, atol=1e-12)


@st.composite
def moving_states(draw):
    """A state moving on every joint with |q'| >= 0.3 rad/s and a drive that keeps pushing the same way
    (beyond gravity), so no joint velocity reaches zero within a short horizon: F stays continuous."""
    params = draw(param_sets())
    q = draw(st.tuples(st.floats(-2.5, 2.5), st.floats(-0.5, 2.0), st.floats(-2.2, -0.2)))
    speed = draw(st.tuples(*[st.floats(0.3, 2.0)] * 3))
    sign = draw(st.tuples(*[st.sampled_from([-1.0, 1.0])] * 3))
    push = draw(st.tuples(*[st.floats(0.3, 0.8)] * 3))
    qd = tuple(s * v for s, v in zip(sign, speed))
    g = pm.gravity(params, q)
    u = tuple(g[j] + sign[j] * push[j] for j in range(3))
    return params, q, qd, u


def energy(params, q, qd) -> float:
    return pm.kinetic_energy(params, q, qd) + pm.potential_energy(params, q)


@settings(max_examples=40, deadline=None)
@given(moving_states())
def test_power_balance_along_an_rk4_trajectory(state):
    """E(T) - E(0) = integral of q'^T (u - F) dt: the model neither creates nor loses energy."""
    params, q, qd, u = state
    dt, steps = 2e-4, 250  # 50 ms
    qs, vs = [np.asarray(q, float)], [np.asarray(qd, float)]
    for _ in range(steps):
        qn, vn = pm.rk4_step(params, qs[-1], vs[-1], u, dt, substeps=1)
        qs.append(qn)
        vs.append(vn)
    v = np.array(vs)
    assume(np.all(np.sign(v) == np.sign(v[0])))  # no Coulomb discontinuity crossed
    power = np.array([vi @ (np.asarray(u) - pm.friction(params, vi)) for vi in v])
    work = dt / 3.0 * (power[0] + power[-1] + 4 * power[1:-1:2].sum() + 2 * power[2:-1:2].sum())  # Simpson
    change = energy(params, qs[-1], vs[-1]) - energy(params, qs[0], vs[0])
    scale = dt * steps * np.abs(power).max()
    assert abs(change - work) < 1e-7 * scale + 1e-12


def test_euler_step_is_equation_4_written_out():
    params = pm.load_params("H2")
    q, qd, u, tau_d, h = (0.2, 0.5, -1.1), (0.4, -0.3, 0.6), (0.1, 0.25, -0.15), (0.01, -0.02, 0.03), 0.01
    c = params.p
    g = 9.81
    q2, q3 = q[1], q[2]
    m = np.array([
        [c[0] + c[1] * np.cos(q2) ** 2 + c[2] * np.cos(q2 + q3) ** 2 + 2 * c[3] * np.cos(q2) * np.cos(q2 + q3), 0, 0],
        [0, c[1] + c[2] + 2 * c[3] * np.cos(q3) + c[4], c[2] + c[3] * np.cos(q3)],
        [0, c[2] + c[3] * np.cos(q3), c[2]],
    ])
    a = c[1] * np.sin(2 * q2) + c[2] * np.sin(2 * q2 + 2 * q3) + 2 * c[3] * np.sin(2 * q2 + q3)
    b = (c[2] * np.cos(q2 + q3) + c[3] * np.cos(q2)) * np.sin(q2 + q3)
    v1, v2, v3 = qd
    c_qd = np.array([-v1 * (a * v2 + 2 * b * v3),
                     0.5 * a * v1 ** 2 - c[3] * np.sin(q3) * (2 * v2 * v3 + v3 ** 2),
                     b * v1 ** 2 + c[3] * np.sin(q3) * v2 ** 2])
    f = np.array([c[7] * v1 + c[10] * np.sign(v1), c[8] * v2 + c[11] * np.sign(v2), c[9] * v3 + c[12] * np.sign(v3)])
    grav = np.array([0.0, g * (c[5] * np.cos(q2) + c[6] * np.cos(q2 + q3)), g * c[6] * np.cos(q2 + q3)])
    z1 = np.array(q) + h * np.array(qd)
    z2 = np.array(qd) - h * np.linalg.solve(m, c_qd + f + grav + np.array(tau_d) - np.array(u))
    q_next, qd_next = pm.euler_step(params, q, qd, u, h, tau_d)
    np.testing.assert_allclose(q_next, z1, rtol=0, atol=1e-15)
    np.testing.assert_allclose(qd_next, z2, rtol=1e-12, atol=1e-14)


def test_h1_variant_places_p5_p6_in_gravity_and_p7_in_inertia():
    params = pm.load_params("H1")
    c = params.p
    q = (0.0, 0.3, -0.7)
    m = pm.mass_matrix(params, q)
    assert m[1, 1] == pytest.approx(c[1] + c[2] + 2 * c[3] * np.cos(q[2]) + c[6])
    assert m[2, 2] == pytest.approx(c[2] + c[6])
    np.testing.assert_allclose(pm.gravity(params, q), [0.0, 9.81 * (c[4] * np.cos(0.3) + c[5] * np.cos(-0.4)),
                                                         9.81 * c[5] * np.cos(-0.4)])


P_DIST_ARTICLE_VISIBLE = (0.007, 0.02, 0.02, 0.02, 0.02, 0.02, 0.53, 0.53, 0.53, 0.025, 0.025)


@pytest.mark.parametrize("variant,p7", [("H2", 0.02), ("H1", 0.007)])
def test_load_switch_changes_exactly_the_scenario_parameters(variant, p7):
    nominal, loaded = pm.nominal_params(variant), pm.load_params(variant)
    assert nominal.p == pm.P_NOMINAL and nominal.variant == loaded.variant == variant
    # The article's 11 visible numbers are p1..p6 and p8..p12; p7 and p13 are the lost values.
    assert loaded.p[:6] + loaded.p[7:12] == P_DIST_ARTICLE_VISIBLE
    assert loaded.p[6] == p7 and loaded.p[12] == 0.025
    changed = [i + 1 for i in range(13) if loaded.p[i] != nominal.p[i]]
    expected = [i + 1 for i in range(13) if i != 6] + ([7] if p7 != pm.P_NOMINAL[6] else [])
    assert changed == sorted(expected)
    # The switch is abrupt and reversible: it changes the parameter vector, nothing else.
    assert pm.PlantParams(loaded.p, variant) == loaded
    assert loaded.g_m_s2 == nominal.g_m_s2 == pm.GRAVITY_M_S2


def test_variants_differ_only_in_p7_under_load():
    assert [i for i in range(13) if pm.P_LOAD_H1[i] != pm.P_LOAD_H2[i]] == [6]


def test_bad_parameter_vectors_are_rejected():
    with pytest.raises(ValueError, match="13 parameters"):
        pm.PlantParams((0.1,) * 12)
    with pytest.raises(ValueError, match="finite"):
        pm.PlantParams((float("nan"),) + pm.P_NOMINAL[1:])
    with pytest.raises(ValueError, match="variant"):
        pm.PlantParams(pm.P_NOMINAL, "H3")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="substeps"):
        pm.rk4_step(pm.nominal_params(), (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.01, substeps=0)


def test_scaled_multiplies_every_parameter():
    scaled = pm.nominal_params("H1").scaled(1.2)
    assert scaled.variant == "H1"
    np.testing.assert_allclose(scaled.p, np.array(pm.P_NOMINAL) * 1.2)


# ------------------------------------------------------------------------------ integrators

STATE = ((0.1, 0.5, -1.0), (0.6, -0.8, 1.1), (0.2, 0.35, -0.1))


def integrate_rk4(params, substeps: int, horizon_s: float = 0.1):
    q, qd, u = STATE
    return np.concatenate(pm.rk4_step(params, q, qd, u, horizon_s, substeps=substeps))


def integrate_euler(params, steps: int, horizon_s: float = 0.1):
    q, qd, u = STATE
    for _ in range(steps):
        q, qd = pm.euler_step(params, q, qd, u, horizon_s / steps)
    return np.concatenate([q, qd])


@pytest.mark.parametrize("variant", ["H2", "H1"])
def test_rk4_converges_at_fourth_order_and_beats_euler(variant):
    params = smooth(pm.load_params(variant))
    reference = integrate_rk4(params, 3200)
    err = {n: np.abs(integrate_rk4(params, n) - reference).max() for n in (50, 100, 200)}
    for coarse, fine in ((50, 100), (100, 200)):
        ratio = err[coarse] / err[fine]
        assert 13.0 < ratio < 19.0, f"halving the step divided the error by {ratio:.2f}, not about 16"
    euler_err = {n: np.abs(integrate_euler(params, n) - reference).max() for n in (100, 200)}
    assert 1.7 < euler_err[100] / euler_err[200] < 2.3  # first order
    assert err[100] < 1e-3 * euler_err[100]


def test_rk4_holds_u_constant_over_the_substeps():
    """One rk4_step over h with n substeps equals n steps of h/n (zero-order hold on u)."""
    params = pm.nominal_params()
    q, qd, u = STATE
    q1, v1 = pm.rk4_step(params, q, qd, u, 0.01, substeps=4)
    q2, v2 = q, qd
    for _ in range(4):
        q2, v2 = pm.rk4_step(params, q2, v2, u, 0.0025, substeps=1)
    np.testing.assert_allclose(np.concatenate([q1, v1]), np.concatenate([q2, v2]), rtol=0, atol=1e-14)
