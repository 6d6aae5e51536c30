"""The MNN baseline (paper-model.md section 6): one Euler step of the Lewis laws by hand, the PD
base, the robust term, divergence and the shipped YAML."""
import math

import numpy as np
import pytest

from config.files import read_yaml, shipped
from config.schema import build
from controller import plant_model as pm
from controller.base import ControllerDiverged, Reference
from controller.mnn import MNNConfig, MNNController
from controller.pd import PDConfig, PDController

H = 0.01
MODEL = pm.nominal_params()
Q = np.array([0.1, 0.5, -0.8])
QD = np.array([0.2, -0.1, 0.3])
REF = Reference(np.array([0.05, 0.45, -0.85]), np.array([0.1, 0.0, 0.2]), np.array([0.0, 0.5, -0.5]))


def test_first_steps_by_hand():
    cfg = MNNConfig(n_hidden=4, learning_rate_output=7.0, learning_rate_hidden=3.0, e_modification=0.2,
                    input_scale=(2.0, 1.0, 0.5, 1.0, 0.25))
    ctrl = MNNController(cfg, MODEL, seed=11)
    v0 = ctrl.weights()["hidden"]
    assert v0.shape == (16, 4) and np.all(np.abs(v0) <= 0.5)
    out0 = ctrl.step(Q, QD, REF, H)
    pd = PDController(PDConfig(), MODEL).step(Q, QD, REF, H)
    assert out0.u == pytest.approx(pd.u, rel=1e-12)  # W = 0: the network adds nothing yet
    assert not out0.U_A.any()

    e = Q - REF.q
    e2 = QD - REF.qd
    r = -(e2 + e)
    x = np.concatenate(([1.0], -2.0 * e, -e2, 0.5 * REF.q, REF.qd, 0.25 * REF.qdd))
    sig = 1 / (1 + np.exp(-(v0.T @ x)))
    sh = np.concatenate(([1.0], sig))
    jac = np.vstack((np.zeros(4), np.diag(sig * (1 - sig))))  # d sh / d (V^T x)
    # From W0 = 0: the leakage of W and the hidden layer's gradient term (through W0) vanish.
    w1 = H * 7.0 * (np.outer(sh, r) - np.outer(jac @ (v0.T @ x), r))
    v1 = v0 - H * 3.0 * 0.2 * np.linalg.norm(r) * v0
    assert ctrl.weights()["output"] == pytest.approx(w1, rel=1e-12, abs=1e-15)
    assert ctrl.weights()["hidden"] == pytest.approx(v1, rel=1e-12, abs=1e-15)

    # Second step: the network now answers with W1^T sh(V1) and the hidden layer learns through W1.
    out1 = ctrl.step(Q, QD, REF, H)
    sig1 = 1 / (1 + np.exp(-(v1.T @ x)))
    sh1 = np.concatenate(([1.0], sig1))
    assert out1.U_A == pytest.approx(w1.T @ sh1, rel=1e-12)
    assert out1.u == pytest.approx(pd.u + w1.T @ sh1, rel=1e-12)
    jac1 = np.vstack((np.zeros(4), np.diag(sig1 * (1 - sig1))))
    v2 = v1 + H * 3.0 * (np.outer(x, jac1.T @ w1 @ r) - 0.2 * np.linalg.norm(r) * v1)
    w2 = w1 + H * 7.0 * (np.outer(sh1, r) - np.outer(jac1 @ (v1.T @ x), r) - 0.2 * np.linalg.norm(r) * w1)
    assert ctrl.weights()["output"] == pytest.approx(w2, rel=1e-12, abs=1e-15)
    assert ctrl.weights()["hidden"] == pytest.approx(v2, rel=1e-12, abs=1e-15)


def test_output_weights_grow_against_the_filtered_error():
    """Holding below the reference (s < 0, r > 0) the bias unit's weights must push u up."""
    ctrl = MNNController(MNNConfig(), MODEL, 0)
    q = np.array([0.0, 0.4, -0.9])
    for _ in range(5):
        ctrl.step(q - 0.01, np.zeros(3), Reference.hold(q), H)
    assert np.all(ctrl.weights()["output"][0] > 0)


def test_robust_term_acts_against_s_and_goes_into_U_S():
    cfg = MNNConfig(robust_gain=0.5, robust_bound=2.0)
    ctrl = MNNController(cfg, MODEL, 0)
    out = ctrl.step(Q, QD, REF, H)
    z_norm = np.linalg.norm(MNNController(cfg, MODEL, 0).weights()["hidden"])
    assert out.U_S == pytest.approx(-0.5 * (z_norm + 2.0) * out.s, rel=1e-12)
    assert out.U_A + out.U_PD + out.U_S + out.U_D == pytest.approx(out.u, abs=1e-12)


def test_divergence_is_a_typed_error_and_reset_restores_the_seeded_start():
    ctrl = MNNController(MNNConfig(learning_rate_output=1e4, weight_bound=10.0), MODEL, 3)
    start = ctrl.weights()
    with pytest.raises(ControllerDiverged, match="output-layer weights"):
        for _ in range(100):
            ctrl.step(Q, QD, REF, H)
    ctrl.reset()
    assert np.array_equal(ctrl.weights()["hidden"], start["hidden"])
    assert not ctrl.weights()["output"].any()
    with pytest.raises(ControllerDiverged, match="input q'_d joint 1"):
        ctrl.step(Q, QD, Reference(REF.q, np.array([math.nan, 0, 0]), REF.qdd), H)


def test_shipped_yaml_builds_and_equals_the_defaults():
    assert build(MNNConfig, read_yaml(shipped("controllers/mnn.yaml"))) == MNNConfig()
