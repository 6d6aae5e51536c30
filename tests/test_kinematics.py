"""Kinematics of point C (paper-model.md 1.6): FK, elbow-up IK, Jacobian, singularity margin."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from controller import kinematics as kin
from controller.arm import Geometry

GEOM = Geometry()
geometries = st.builds(Geometry, l1_m=st.floats(0.1, 0.5), d1_m=st.floats(0.0, 0.05),
                       l2_m=st.floats(0.1, 0.4), l3_m=st.floats(0.1, 0.5))
# Elbow-up, away from the stretched / folded elbow.
elbow_up = st.tuples(st.floats(-3.0, 3.0), st.floats(-1.0, 2.5), st.floats(-3.0, -0.05))


def radius(g: Geometry, q) -> float:
    return g.d1_m + g.l2_m * math.cos(q[1]) + g.l3_m * math.cos(q[1] + q[2])


def wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def test_forward_of_known_poses():
    g = GEOM
    np.testing.assert_allclose(kin.forward(g, (0, 0, 0)), [g.d1_m + g.l2_m + g.l3_m, 0, g.l1_m], atol=1e-15)
    np.testing.assert_allclose(kin.forward(g, (math.pi / 2, math.pi / 2, -math.pi / 2)),
                               [0.0, g.d1_m + g.l3_m, g.l1_m + g.l2_m], atol=1e-15)
    # paper-model.md 5.1 quotes C for the scenario's points S and G.
    np.testing.assert_allclose(kin.forward(g, (0.0, 0.4, -0.9)), [0.541, 0.0, 0.260], atol=5e-4)
    np.testing.assert_allclose(kin.forward(g, (1.2, 0.8, -1.5)), [0.163, 0.419, 0.272], atol=5e-4)


def test_forward_is_vectorised():
    q = np.random.default_rng(1).uniform(-2, 2, size=(4, 5, 3))
    out = kin.forward(GEOM, q)
    assert out.shape == (4, 5, 3)
    np.testing.assert_allclose(out[2, 3], kin.forward(GEOM, q[2, 3]))


@settings(max_examples=400, deadline=None)
@given(geometries, elbow_up)
def test_fk_of_ik_is_identity_over_the_workspace(g, q):
    assume(radius(g, q) > 0.01)  # C not over (or behind) the base axis
    x = kin.forward(g, q)
    q_ik = kin.inverse(g, x)
    np.testing.assert_allclose(kin.forward(g, q_ik), x, rtol=0, atol=1e-9)
    assert q_ik[2] <= 0.0
    np.testing.assert_allclose(wrap(q_ik - np.asarray(q)), 0.0, atol=1e-6)


@settings(max_examples=200, deadline=None)
@given(geometries, st.floats(-3.1, 3.1), st.floats(-3.1, 3.1), st.floats(1.0001, 3.0))
def test_ik_beyond_the_reach_raises_unreachable(g, q1, direction, stretch):
    reach = (g.l2_m + g.l3_m) * stretch
    rho, zeta = reach * math.cos(direction), reach * math.sin(direction)
    horizontal = g.d1_m + rho
    assume(abs(horizontal) > 1e-3)
    point = (horizontal * math.cos(q1), horizontal * math.sin(q1), g.l1_m + zeta)
    if horizontal < 0:  # behind the axis: the shoulder is on the other side, even farther away
        assume(math.hypot(-horizontal - g.d1_m, zeta) > g.l2_m + g.l3_m)
    with pytest.raises(kin.UnreachableError, match="from the shoulder pivot; reachable is"):
        kin.inverse(g, point)


def test_ik_unreachable_messages_are_clear():
    g = GEOM
    with pytest.raises(kin.UnreachableError) as far:
        kin.inverse(g, (1.0, 0.0, 0.349))
    assert "(1.0000, 0.0000, 0.3490) m is 0.9840 m from the shoulder pivot" in str(far.value)
    assert "reachable is 0.1450 to 0.5870 m" in str(far.value)
    with pytest.raises(kin.UnreachableError, match="reachable is 0.1450"):  # inside the dead zone near A
        kin.inverse(g, (g.d1_m + 0.05, 0.0, g.l1_m))
    with pytest.raises(kin.UnreachableError, match="on the base axis"):
        kin.inverse(g, (0.0, 0.0, 0.5))
    with pytest.raises(kin.UnreachableError, match="not finite"):
        kin.inverse(g, (float("nan"), 0.1, 0.2))
    assert issubclass(kin.UnreachableError, ValueError)


def test_ik_at_the_edge_of_the_workspace_is_the_stretched_arm():
    g = GEOM
    q = kin.inverse(g, kin.forward(g, (0.3, 0.2, 0.0)))
    np.testing.assert_allclose(q, [0.3, 0.2, 0.0], atol=1e-6)


@settings(max_examples=300, deadline=None)
@given(geometries, st.tuples(st.floats(-3.2, 3.2), st.floats(-3.2, 3.2), st.floats(-3.2, 3.2)))
def test_jacobian_equals_finite_differences_of_fk(g, q):
    q = np.asarray(q)
    eps = 1e-6
    fd = np.column_stack([(kin.forward(g, q + eps * e) - kin.forward(g, q - eps * e)) / (2 * eps) for e in np.eye(3)])
    np.testing.assert_allclose(kin.jacobian(g, q), fd, rtol=0, atol=1e-8)


@settings(max_examples=200, deadline=None)
@given(geometries, elbow_up)
def test_jacobian_determinant_vanishes_exactly_where_the_margin_does(g, q):
    det = np.linalg.det(kin.jacobian(g, q))
    # det J = l2 l3 r sin q3 (sign aside): the margin's two factors.
    assert det == pytest.approx(-g.l2_m * g.l3_m * radius(g, q) * math.sin(q[2]), abs=1e-12)
    margin = float(kin.singularity_margin(g, q))
    assert margin == pytest.approx(min(abs(math.sin(q[2])), abs(radius(g, q)) / g.l2_m))


def test_singularity_margin_is_zero_at_singular_poses_and_vectorised():
    g = GEOM
    assert float(kin.singularity_margin(g, (0.4, 0.3, 0.0))) == 0.0  # stretched elbow
    assert float(kin.singularity_margin(g, (0.4, 0.3, -math.pi))) == pytest.approx(0.0, abs=1e-15)  # folded
    q_axis = kin.inverse(g, (1e-3, 0.0, 0.6))  # C just beside the base axis
    assert float(kin.singularity_margin(g, q_axis)) < 0.01
    qs = np.array([[0.0, 0.4, -0.9], [0.0, 0.3, 0.0]])
    np.testing.assert_allclose(kin.singularity_margin(g, qs), [kin.singularity_margin(g, qs[0]), 0.0])
