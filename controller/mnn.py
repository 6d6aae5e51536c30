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
from controller.jit import kernel
from controller.pd import (ROW_E, ROW_E2, ROW_S, ROW_U_D, ROW_U_PD, TrackingGains, gains_arrays, law_inputs, law_terms,
                           require_finite)
from controller import plant_model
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


#: Rows of the array :func:`_mnn_step` fills.
ROW_U, ROW_U_A, ROW_U_S = range(3)


@kernel("void(float64[:, ::1], float64[:, ::1], float64[::1], float64[:, ::1], float64[:, ::1], float64, float64, "
        "float64, float64, float64, float64, float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[::1])")
def _mnn_step(x_in: np.ndarray, terms: np.ndarray, scale: np.ndarray, w: np.ndarray, v: np.ndarray, h: float,
              f: float, g: float, kappa: float, k_z: float, z_b: float, w_next: np.ndarray, v_next: np.ndarray,
              out: np.ndarray, norms: np.ndarray) -> None:
    """One MNN step (module docstring): u, U_A, U_S into ``out`` (3, 3) rows ``ROW_*``, the next
    weights into ``w_next`` (n_hidden + 1, 3) and ``v_next`` (16, n_hidden), their Frobenius norms
    into ``norms`` (2,).  ``x_in``: :func:`controller.pd.law_inputs`; ``terms``: its
    :func:`controller.pd.law_terms`.  Nothing is checked here: the caller checks finiteness and
    the weight bound."""
    n_in, n_h = v.shape
    x = np.empty(n_in)                     # [1, -e, -e2, q_d, q'_d, q''_d], scaled
    x[0] = scale[0]
    for j in range(3):
        x[1 + j] = scale[1 + j] * -terms[ROW_E, j]
        x[4 + j] = scale[4 + j] * -terms[ROW_E2, j]
        x[7 + j] = scale[7 + j] * x_in[2, j]
        x[10 + j] = scale[10 + j] * x_in[3, j]
        x[13 + j] = scale[13 + j] * x_in[4, j]
    r = np.empty(3)
    norm_r2 = 0.0
    for j in range(3):
        r[j] = -terms[ROW_S, j]
        norm_r2 += r[j] * r[j]
    norm_r = math.sqrt(norm_r2)
    z = np.empty(n_h)
    sig = np.empty(n_h)
    z_norm2 = 0.0
    for i in range(n_h):
        acc = 0.0
        for k in range(n_in):
            acc += v[k, i] * x[k]
            z_norm2 += v[k, i] * v[k, i]
        z[i] = acc
        sig[i] = 1.0 / (1.0 + math.exp(-acc))
    for i in range(n_h + 1):
        for j in range(3):
            z_norm2 += w[i, j] * w[i, j]
    robust = -k_z * (math.sqrt(z_norm2) + z_b)
    for j in range(3):
        u_nn = w[0, j]
        for i in range(n_h):
            u_nn += w[1 + i, j] * sig[i]
        out[ROW_U_A, j] = u_nn
        out[ROW_U_S, j] = robust * terms[ROW_S, j]
        out[ROW_U, j] = terms[ROW_U_PD, j] + terms[ROW_U_D, j] + u_nn + out[ROW_U_S, j]
    hf, hg = h * f, h * g
    nw2 = 0.0
    for i in range(n_h + 1):               # W += h F [ (sh - sh' V^T x) r^T - kappa |r| W ]
        a = 1.0 if i == 0 else sig[i - 1] - sig[i - 1] * (1.0 - sig[i - 1]) * z[i - 1]
        for j in range(3):
            w_next[i, j] = w[i, j] + hf * (a * r[j] - kappa * norm_r * w[i, j])
            nw2 += w_next[i, j] * w_next[i, j]
    nv2 = 0.0
    for i in range(n_h):                   # V += h G [ x (sh'^T W r)^T - kappa |r| V ]
        back = 0.0
        for j in range(3):
            back += w[1 + i, j] * r[j]
        back *= sig[i] * (1.0 - sig[i])
        for k in range(n_in):
            v_next[k, i] = v[k, i] + hg * (x[k] * back - kappa * norm_r * v[k, i])
            nv2 += v_next[k, i] * v_next[k, i]
    norms[0] = math.sqrt(nw2)
    norms[1] = math.sqrt(nv2)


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
        if len(config.input_scale) != 5:   # the kernel does not check bounds
            raise ValueError(f"input_scale needs 5 values (e_d, e_d', q_d, q_d', q_d''), got {len(config.input_scale)}")
        self._scale = np.concatenate(([1.0], np.repeat(config.input_scale, 3)))
        self._lambda, self._k_d = gains_arrays(config.gains)
        self.reset()

    def reset(self) -> None:
        """Output weights back to zero, hidden weights back to their seeded random draw."""
        self._w = np.zeros((self.config.n_hidden + 1, 3))
        self._v = self._v0.copy()
        self._offset = None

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
        w_next, v_next = np.empty_like(self._w), np.empty_like(self._v)
        out, norms = np.empty((3, 3)), np.empty(2)
        _mnn_step(x_in, terms, self._scale, self._w, self._v, float(h), cfg.learning_rate_output,
                  cfg.learning_rate_hidden, cfg.e_modification, cfg.robust_gain, cfg.robust_bound, w_next, v_next,
                  out, norms)
        u_d = terms[ROW_U_D]
        if self._offset is not None:        # the hand-over offset, outside the network, reported in U_D
            offset = self._offset.take(terms[ROW_U_PD] + terms[ROW_U_D], float(h))
            out[ROW_U] += offset
            u_d = u_d + offset
        require_finite("u", out[ROW_U].tolist())
        for label, value in zip(("output-layer weights", "hidden-layer weights"), norms.tolist()):
            if not math.isfinite(value):
                raise ControllerDiverged(label, value)
            if value > cfg.weight_bound:
                raise ControllerDiverged(label, value, cfg.weight_bound)
        self._w, self._v = w_next, v_next
        return ControlOutput(u=out[ROW_U], U_A=out[ROW_U_A], U_PD=terms[ROW_U_PD], U_S=out[ROW_U_S],
                             U_D=u_d, e=terms[ROW_E], e2=terms[ROW_E2], s=terms[ROW_S],
                             weight_norms=norms)


def _first_calls() -> None:
    """The first call of a compiled function costs ~0.3 ms of numba dispatch set-up: at import."""
    q = np.array([0.0, 0.4, -0.9])
    MNNController(MNNConfig(), plant_model.nominal_params(), 0).step(q, np.zeros(3), Reference.hold(q), 0.01)


_first_calls()
