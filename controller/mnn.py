"""The MNN comparison controller (paper-model.md section 6): a Lewis-type two-layer neural network
with e-modification on the same PD base as the DHP system, its laws integrated by Euler with h.

    r   = -s                              (r = e_d' + Lambda e_d with e_d = q_d - q)
    x   = [1, k_e e_d, k_v e_d', k_q q_d, k_w q_d', k_a q_d'']                     (16 inputs)
    sh  = [1, sigmoid(V^T x)]             (logistic hidden layer, a bias unit first)
    U_A = W^T sh                          (the network's estimate of the nonlinearity, u scale)
    u   = -(1/h) M^ [K_D s - Y_D] + U_A + U_S,      U_S = -v = -K_Z (||Z||_F + Z_B) s  (robust term)

    W(k+1) = W + h F [ sh r^T - sh' V^T x r^T - kappa ||r|| W ]
    V(k+1) = V + h G [ x (sh'^T W r)^T      - kappa ||r|| V ]

sh' is the Jacobian of sh with respect to V^T x.  The output weights W start at zero and the
hidden weights V are drawn uniform from ``numpy.random.default_rng(seed)``.  The command of step k
uses the weights of step k; the update then gives those of step k+1.

The article's [13] gives no numbers: every parameter is a [GUESS] of paper-model.md section 6
except F, calibrated on the offline scenario (docs/controllers.md says how).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from config.schema import spec
from controller.base import ControlOutput, ControllerDiverged, Reference, TrackingController
from controller.pd import (ROW_E, ROW_E2, ROW_S, ROW_U_D, ROW_U_PD, TrackingGains, gains_arrays, law_inputs, law_terms,
                           require_finite, rows)
from controller.plant_model import PlantParams

Vec2 = tuple[float, float]
Vec5 = tuple[float, float, float, float, float]

N_INPUTS = 16  # 1 + 5 groups of 3 joints


@dataclass(frozen=True)
class MNNConfig:
    """Every setting of the MNN controller ([GUESS] unless said otherwise; see docs/controllers.md)."""

    gains: TrackingGains = field(default_factory=TrackingGains, metadata={"doc": "K_D and Lambda (shared)"})
    n_hidden: int = spec(10, ge=1, le=200, doc="[GUESS] hidden sigmoid neurons")
    hidden_weight_range: Vec2 = spec((-0.5, 0.5), ge=-100.0, le=100.0,
                                     doc="[GUESS] initial hidden weights V ~ U(low, high)")
    input_scale: Vec5 = spec((1.0, 1.0, 1.0, 1.0, 1.0), gt=0.0, le=1000.0,
                             doc="[GUESS] scaling of the input groups e_d, e_d', q_d, q_d', q_d''")
    learning_rate_output: float = spec(8.0, gt=0.0, le=1e4,
                                       doc="[CALIBRATED] F (times I) of the output-layer law (paper-model.md's "
                                           "guess 1.0; 8 is a third of the largest value that runs clean)")
    learning_rate_hidden: float = spec(1.0, ge=0.0, le=1e4, doc="[GUESS] G (times I) of the hidden-layer law")
    e_modification: float = spec(0.01, ge=0.0, le=100.0, doc="[GUESS] kappa of the e-modification terms")
    robust_gain: float = spec(0.0, ge=0.0, le=100.0,
                              doc="[GUESS] K_Z of the robust term v (0: omitted, as in many lab implementations)")
    robust_bound: float = spec(0.0, ge=0.0, le=1e4, doc="[GUESS] Z_B, the bound of the ideal weights' norm")
    weight_bound: float = spec(1000.0, gt=0.0, le=1e8,
                               doc="[GUESS] safety: a weight norm above this is divergence")

    def __post_init__(self) -> None:
        low, high = self.hidden_weight_range
        if not low < high:
            raise ValueError(f"hidden_weight_range needs low < high, got {list(self.hidden_weight_range)}")


class MNNController(TrackingController):
    """Two-layer NN tracking controller with e-modification (Lewis, Jagannathan & Yesildirek)."""

    name = "mnn"
    n_networks = 2  # norms of the output layer W and of the hidden layer V

    def __init__(self, config: MNNConfig, model: PlantParams, seed: int) -> None:
        self.config = config
        self.model = model
        self.seed = seed
        low, high = config.hidden_weight_range
        self._v0 = np.random.default_rng(seed).uniform(low, high, size=(N_INPUTS, config.n_hidden))
        self._scale = np.concatenate(([1.0], np.repeat(config.input_scale, 3)))
        self._lambda, self._k_d = gains_arrays(config.gains)
        self.reset()

    def reset(self) -> None:
        """Output weights back to zero, hidden weights back to their seeded random draw."""
        self._w = np.zeros((self.config.n_hidden + 1, 3))
        self._v = self._v0.copy()

    def weights(self) -> dict[str, np.ndarray]:
        """``output`` W, shape (n_hidden + 1, 3), and ``hidden`` V, shape (16, n_hidden)."""
        return {"output": self._w.copy(), "hidden": self._v.copy()}

    def weight_trace(self) -> np.ndarray:
        return self._w.ravel().copy()

    def step(self, q: np.ndarray, qd: np.ndarray, ref: Reference, h: float) -> ControlOutput:
        x_in = law_inputs(q, qd, ref, h)
        cfg = self.config
        terms = np.empty((5, 3))
        law_terms(self.model.coefficient_array, x_in, self._lambda, self._k_d, float(h), terms)
        e, e2, s = terms[ROW_E], terms[ROW_E2], terms[ROW_S]
        r = -s
        x = self._scale * np.concatenate(([1.0], -e, -e2, x_in[2], x_in[3], x_in[4]))
        w, v = self._w, self._v
        z = v.T @ x
        sig = 1.0 / (1.0 + np.exp(-z))
        sh = np.concatenate(([1.0], sig))
        u_nn = w.T @ sh
        dsig = sig * (1.0 - sig)
        norm_r = math.sqrt(float(r @ r))
        z_norm = math.sqrt(float((w * w).sum() + (v * v).sum()))
        u_robust = -cfg.robust_gain * (z_norm + cfg.robust_bound) * s

        big_pd, big_d = terms[ROW_U_PD], terms[ROW_U_D]
        u = np.add(big_pd, big_d) + u_nn + u_robust
        require_finite("u", u.tolist())

        f, g, kappa = cfg.learning_rate_output, cfg.learning_rate_hidden, cfg.e_modification
        sh_prime_vx = np.concatenate(([0.0], dsig * z))  # sh' V^T x
        w_next = w + (h * f) * (np.outer(sh - sh_prime_vx, r) - kappa * norm_r * w)
        v_next = v + (h * g) * (np.outer(x, dsig * (w[1:] @ r)) - kappa * norm_r * v)
        norms = np.array([np.linalg.norm(w_next), np.linalg.norm(v_next)])
        for label, value in zip(("output-layer weights", "hidden-layer weights"), norms.tolist()):
            if not math.isfinite(value):
                raise ControllerDiverged(label, value)
            if value > cfg.weight_bound:
                raise ControllerDiverged(label, value, cfg.weight_bound)
        self._w, self._v = w_next, v_next
        u_arr, a_arr, pd_arr, s_arr, d_arr, e_arr, e2_arr, s_err = rows(
            u, u_nn, big_pd, u_robust, big_d, e, e2, s)
        return ControlOutput(u=u_arr, U_A=a_arr, U_PD=pd_arr, U_S=s_arr, U_D=d_arr, e=e_arr, e2=e2_arr, s=s_err,
                             weight_norms=norms)
