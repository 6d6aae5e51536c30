"""RVFL networks: the bipolar sigmoid, seeded fixed input weights, zero initial output weights."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from controller.rvfl import RVFLNet, bipolar_sigmoid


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
