"""Every controller is a deterministic function of (config, model, seed, inputs); the factory."""
import dataclasses

import numpy as np
import pytest

from controller.base import Reference
from controller.factory import CONTROLLER_NAMES, ControllersConfig, make_controller
from controller.plant_model import nominal_params

H = 0.01


def drive(ctrl, steps: int = 60, seed: int = 1):
    """Feed a pseudo-random but fixed sequence of measurements and references."""
    rng = np.random.default_rng(seed)
    outs = []
    for _ in range(steps):
        q = np.array([0.0, 0.4, -0.9]) + rng.normal(0, 0.05, 3)
        ref = Reference(q + rng.normal(0, 0.02, 3), rng.normal(0, 0.2, 3), rng.normal(0, 1.0, 3))
        outs.append(ctrl.step(q, rng.normal(0, 0.2, 3), ref, H))
    return outs, ctrl.weight_trace()


def fields(out):
    return {f.name: np.asarray(getattr(out, f.name)) for f in dataclasses.fields(out)}


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_same_seed_and_inputs_give_bit_identical_outputs(name):
    config = ControllersConfig()
    a_outs, a_trace = drive(make_controller(name, config, nominal_params(), seed=42))
    b_outs, b_trace = drive(make_controller(name, config, nominal_params(), seed=42))
    for a, b in zip(a_outs, b_outs):
        for key, value in fields(a).items():
            assert np.array_equal(value, fields(b)[key]), f"{name}: {key} differs"
    assert np.array_equal(a_trace, b_trace)


@pytest.mark.parametrize("name", ["dhp", "mnn"])
def test_reset_is_a_fresh_start_and_the_seed_matters(name):
    config = ControllersConfig()
    ctrl = make_controller(name, config, nominal_params(), seed=42)
    first, _ = drive(ctrl)
    ctrl.reset()
    again, _ = drive(ctrl)
    assert all(np.array_equal(x.u, y.u) for x, y in zip(first, again))
    other, _ = drive(make_controller(name, config, nominal_params(), seed=43))
    assert not all(np.array_equal(x.u, y.u) for x, y in zip(first, other))


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_factory_builds_each_name_with_the_declared_shape(name):
    ctrl = make_controller(name, ControllersConfig(), nominal_params(), seed=0)
    assert ctrl.name == name
    out = drive(ctrl, steps=2)[0][-1]
    assert out.weight_norms.shape == (ctrl.n_networks,)
    assert ctrl.weight_trace().shape == {"dhp": (48,), "pd": (0,), "mnn": (33,)}[name]
    np.testing.assert_allclose(out.U_A + out.U_PD + out.U_S + out.U_D, out.u, rtol=1e-12, atol=1e-12)


def test_unknown_name_is_a_value_error_that_lists_the_known_ones():
    with pytest.raises(ValueError, match=r"'lqr'.*dhp, pd, mnn"):
        make_controller("lqr", ControllersConfig(), nominal_params(), seed=0)
