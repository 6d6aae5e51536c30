"""RVFL networks: the bipolar sigmoid, seeded fixed input weights (uniform or stratified), zero initial
output weights."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from controller.rvfl import RVFLNet, bipolar_sigmoid, stratified_uniform


@settings(max_examples=200, deadline=None)
@given(st.floats(-50.0, 50.0, allow_nan=False), st.floats(0.1, 5.0))
def test_bipolar_sigmoid_is_the_article_formula(v, beta):
    assert float(bipolar_sigmoid(v, beta)) == pytest.approx(2.0 / (1.0 + np.exp(-beta * v)) - 1.0, abs=1e-12)


def test_input_weights_are_seeded_uniform_in_range_and_output_weights_start_at_zero():
    a = RVFLNet.random(np.random.default_rng(5), 8, 8, (-0.5, 0.25), [1.0] * 8, 1.0)
    b = RVFLNet.random(np.random.default_rng(5), 8, 8, (-0.5, 0.25), [1.0] * 8, 1.0)
    c = RVFLNet.random(np.random.default_rng(6), 8, 8, (-0.5, 0.25), [1.0] * 8, 1.0)
    assert np.array_equal(a.input_weights, b.input_weights)
    assert not np.array_equal(a.input_weights, c.input_weights)
    assert a.input_weights.min() >= -0.5 and a.input_weights.max() < 0.25
    assert a.output_weights.shape == (8,) and not a.output_weights.any()
    assert a([1, 2, 3, 4, 5, 6, 7, 8]) == 0.0


def test_forward_pass_by_hand():
    net = RVFLNet(np.array([[0.5, -1.0], [2.0, 0.25]]), kappa=[1.0, 0.5], beta=2.0)
    net.output_weights = np.array([1.5, -0.5])
    x = [1.0, 0.8]  # kappa x = [1, 0.4]; D^T kappa x = [0.5 + 0.8, -1 + 0.1]
    expected = 1.5 * np.tanh(1.3) - 0.5 * np.tanh(-0.9)  # beta = 2: S(v) = tanh(v)
    assert net(x) == pytest.approx(expected, rel=1e-14)


def test_bad_shapes_and_ranges_are_rejected():
    with pytest.raises(ValueError, match="kappa"):
        RVFLNet(np.zeros((2, 8)), kappa=[1.0, 1.0, 1.0], beta=1.0)
    with pytest.raises(ValueError, match="low < high"):
        RVFLNet.random(np.random.default_rng(0), 2, 8, (1.0, -1.0), [1.0, 1.0], 1.0)
    with pytest.raises(ValueError, match="finite"):
        RVFLNet(np.full((2, 3), np.nan), kappa=[1.0, 1.0], beta=1.0)


ranges = st.tuples(st.floats(-100.0, 100.0), st.floats(1e-3, 200.0)).map(lambda lw: (lw[0], lw[0] + lw[1]))


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 10), st.integers(1, 64), ranges)
def test_stratified_draw_puts_one_value_in_each_stratum_of_every_row(seed, n_rows, n, value_range):
    low, high = value_range
    d = stratified_uniform(np.random.default_rng(seed), n_rows, n, value_range)
    assert d.shape == (n_rows, n)
    assert (d >= low).all() and (d <= high).all()
    width = (high - low) / n
    # Row sorted: value k lies in stratum k, [low + k w, low + (k+1) w], up to the rounding of
    # low + (k + u) w (a few ulp of the range's magnitude).
    tol = 8 * np.finfo(float).eps * max(abs(low), abs(high))
    k = np.arange(n)
    for row in np.sort(d, axis=1):
        assert (row >= low + k * width - tol).all() and (row <= low + (k + 1) * width + tol).all()


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), ranges)
def test_stratified_draw_is_deterministic_per_seed_and_differs_between_seeds(seed, value_range):
    a = stratified_uniform(np.random.default_rng(seed), 8, 8, value_range)
    b = stratified_uniform(np.random.default_rng(seed), 8, 8, value_range)
    c = stratified_uniform(np.random.default_rng(seed + 1), 8, 8, value_range)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_stratified_rows_take_the_strata_in_different_orders():
    # One value per stratum alone would also hold for a sorted row; the order must be random per row.
    d = stratified_uniform(np.random.default_rng(0), 8, 8, (-1.0, 1.0))
    orders = {tuple(np.argsort(row)) for row in d}
    assert len(orders) == 8


def test_stratified_net_keeps_zero_output_weights_and_the_uniform_draw_is_unchanged():
    net = RVFLNet.random(np.random.default_rng(3), 8, 8, (-1.0, 1.0), [1.0] * 8, 1.0, draw="stratified")
    assert np.array_equal(net.input_weights, stratified_uniform(np.random.default_rng(3), 8, 8, (-1.0, 1.0)))
    assert not net.output_weights.any() and net([1.0] * 8) == 0.0
    # "uniform" (the default) is still one i.i.d. rng.uniform call of the same shape: the shipped bits.
    for kwargs in ({}, {"draw": "uniform"}):
        uni = RVFLNet.random(np.random.default_rng(3), 8, 8, (-1.0, 1.0), [1.0] * 8, 1.0, **kwargs)
        assert np.array_equal(uni.input_weights, np.random.default_rng(3).uniform(-1.0, 1.0, size=(8, 8)))


def test_bad_draws_are_rejected():
    with pytest.raises(ValueError, match="'uniform' or 'stratified'"):
        RVFLNet.random(np.random.default_rng(0), 2, 8, (-1.0, 1.0), [1.0, 1.0], 1.0,
                       draw="sobol")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="low < high"):
        stratified_uniform(np.random.default_rng(0), 2, 8, (1.0, 1.0))
