"""Dual heuristic programming (DHP) tracking control (paper-model.md sections 2-4).

Per joint j an actor RVFL net gives u_Aj and a critic RVFL net approximates lambda_j = dV/ds_j:

    x_Aj = kappa_A [1, s_j, e1_j, e2_j, q_dj, q'_dj, q_j, q'_j],   u_Aj = W_Aj^T S_Aj,  S_Aj = S(D_Aj^T x_Aj)
    x_Cj = kappa_C [1, s_j],                                       lambda_j = W_Cj^T S(D_Cj^T x_Cj)

At each control step k the internal loop (3.5) runs for l = 0 .. l_max-1:

    s^(k+1) = (I - K_D) s - Y^_f - u_A - u_S        Y^_f = h M^-1 (C q' + F + G)  (the controller's model)
    e_A = -gamma lambda^(s^(k+1));              W_A <- W_A - Gamma_A e_A S_A  - k_A Gamma_A W_A
    e_C = lambda^(s) - R s - gamma (I - K_D) lambda^(s^(k+1));
                                                W_C <- W_C - Gamma_C e_C S_C0 - k_C Gamma_C W_C
    stop when every |e_Aj| < e_A_stop and every |e_Cj| < e_C_stop

(both errors use the weights of iteration l), and the command is the law (19)-(20):

    u = -(1/h) M^ [u_A + K_D s + u_S - Y_D],  Y_D = h (q''_d - Lambda e2),
    u_S = I* (b + sigma) sgn(s),  I*_jj = 1 iff |s_j| >= Phi.

**Compiled.**  The whole internal loop, with both nets' hidden layers, is one numba kernel
(:func:`_internal_loop`, controller/jit.py says why) that runs the updates literally as written above
on (3, n) weight arrays; tests/test_dhp.py checks it against a plain numpy transcription of 3.5.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from config.schema import spec
from controller import plant_model
from controller.base import ControlOutput, ControllerDiverged, Reference, TrackingController
from controller.pd import (TrackingGains, Vec3, mass_rows, pd_base, require_finite, rows, step_inputs, to_u_scale,
                           tracking_errors)
from controller.jit import kernel
from controller.plant_model import PlantParams
from controller.rvfl import RVFLNet

Vec2 = tuple[float, float]
Vec8 = tuple[float, float, float, float, float, float, float, float]
ACTOR_INPUTS = ("1", "s", "e1", "e2", "q_d", "q'_d", "q", "q'")
CRITIC_INPUTS = ("1", "s")


@dataclass(frozen=True)
class SupervisoryConfig:
    """The supervisory term u_S = I* (b + sigma) sgn(s) with the boundary layer Phi (paper-model.md 4.1)."""

    phi: float = spec(0.5, gt=0.0, le=100.0, doc="[GUESS] boundary-layer thickness Phi [rad/s]: u_S acts only "
                                                  "where |s_j| >= Phi")
    sigma: float = spec(0.05, ge=0.0, le=10.0, doc="[GUESS] margin sigma added to the bound b [rad/s]")
    b: Vec3 = spec((0.1, 0.1, 0.1), ge=0.0, le=10.0,
                   doc="[GUESS] bound b_j of |Y_fj + u_Aj + Y_taudj| [rad/s]")


@dataclass(frozen=True)
class DHPConfig:
    """Every setting of the DHP controller, labelled as in paper-model.md section 5."""

    gains: TrackingGains = field(default_factory=TrackingGains, metadata={"doc": "K_D and Lambda (shared)"})
    n_neurons: int = spec(8, ge=1, le=64, doc="[SEED] neurons per RVFL net (3 actor + 3 critic nets)")
    input_weight_range: Vec2 = spec((-1.0, 1.0), ge=-100.0, le=100.0,
                                    doc="[GUESS] D_A, D_C drawn uniform in [low, high], fixed")
    beta: float = spec(1.0, gt=0.0, le=100.0, doc="[GUESS] slope of the bipolar sigmoid S(v) = tanh(beta v / 2)")
    kappa_actor: Vec8 = spec((1.0,) * 8, gt=0.0, le=1000.0,
                             doc="[GUESS] input scaling of x_A = [1, s, e1, e2, q_d, q'_d, q, q']")
    kappa_critic: Vec2 = spec((1.0, 1.0), gt=0.0, le=1000.0, doc="[GUESS] input scaling of x_C = [1, s]")
    r: Vec3 = spec((1.0, 1.0, 1.0), gt=0.0, le=1000.0, doc="[GUESS] diagonal of R in L_C = 1/2 s^T R s")
    gamma: float = spec(0.5, gt=0.0, le=1.0, doc="[GUESS] discount factor of V")
    learning_rate_actor: Vec3 = spec((0.1, 0.1, 0.1), gt=0.0, le=10.0,
                                     doc="[CALIBRATED] Gamma_Aj (the same for each of its weights)")
    learning_rate_critic: Vec3 = spec((0.1, 0.1, 0.1), gt=0.0, le=10.0,
                                      doc="[CALIBRATED] Gamma_Cj (the same for each of its weights)")
    k_actor: float = spec(0.001, ge=0.0, le=1.0, doc="[GUESS] k_A of the actor's regularisation -k_A Gamma_A W_A")
    k_critic: float = spec(0.001, ge=0.0, le=1.0, doc="[GUESS] k_C of the critic's regularisation -k_C Gamma_C W_C")
    l_max: int = spec(10, ge=1, le=1000, doc="[GUESS] most internal-loop iterations per control step")
    stop_actor_error: float = spec(1e-4, gt=0.0, le=1.0, doc="[GUESS] the loop may stop once every |e_Aj| < this")
    stop_critic_error: float = spec(1e-4, gt=0.0, le=1.0, doc="[GUESS] ... and every |e_Cj| < this")
    supervisory: SupervisoryConfig = field(default_factory=SupervisoryConfig,
                                           metadata={"doc": "supervisory term (inactive in the article's runs)"})
    weight_bound: float = spec(100.0, gt=0.0, le=1e6,
                               doc="[GUESS] safety: a net whose output-weight norm exceeds this is divergence")

    def __post_init__(self) -> None:
        low, high = self.input_weight_range
        if not low < high:
            raise ValueError(f"input_weight_range needs low < high, got {list(self.input_weight_range)}")


def supervisory_term(cfg: SupervisoryConfig, s: Vec3) -> tuple[Vec3, tuple[bool, bool, bool]]:
    """u_S = I* (b + sigma) sgn(s) and I* (True where |s_j| >= Phi)."""
    phi = cfg.phi
    if -phi < s[0] < phi and -phi < s[1] < phi and -phi < s[2] < phi:
        return (0.0, 0.0, 0.0), (False, False, False)  # inside the boundary layer: the usual case
    active = (abs(s[0]) >= phi, abs(s[1]) >= phi, abs(s[2]) >= phi)
    u_s = tuple((cfg.b[j] + cfg.sigma) * math.copysign(1.0, s[j]) if active[j] else 0.0 for j in range(3))
    return u_s, active  # type: ignore[return-value]


def predicted_bias(model: PlantParams, q: Sequence[float], qd: Sequence[float], h: float) -> Vec3:
    """Y^_f = h M^-1 (C q' + F + G) with the controller's model (paper-model.md 2.4, eq. 8)."""
    m_inv_b = plant_model.inverse_mass_bias(model, q, qd)
    return (h * m_inv_b[0], h * m_inv_b[1], h * m_inv_b[2])


@kernel("int64(float64[::1], float64[::1], float64[::1], float64[:, ::1], float64[:, :, ::1], float64[:, ::1], "
        "float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[:, ::1], float64, float64, float64, float64, "
        "float64, int64, float64[:, ::1])")
def _internal_loop(s: np.ndarray, y_f: np.ndarray, u_s: np.ndarray, x_a: np.ndarray, d_a: np.ndarray,
                   c0: np.ndarray, c1: np.ndarray, wa: np.ndarray, wc: np.ndarray, joint: np.ndarray,
                   gamma: float, k_a: float, k_c: float, stop_a: float, stop_c: float, l_max: int,
                   out: np.ndarray) -> int:
    """The internal loop of paper-model.md 3.5 for one control step, in place on ``wa``, ``wc``.

    s, y_f, u_s: s(k), Y^_f(k), u_S(k) (3,); x_a: the actor inputs (3, 8); d_a: the actor's input
    weights with kappa and beta/2 folded in (3, 8, n); c0 + c1 s: the critic's pre-activations
    (3, n); wa, wc: output weights (3, n), updated; joint: per joint (1 - K_D, Gamma_A, Gamma_C, R)
    (3, 4).  ``out`` (5, 3) receives u_A (from the final weights), e_A and e_C of the last
    iteration, and the norms of the final actor and critic weights.  Returns the iterations run.
    """
    n = wa.shape[1]
    s_a = np.empty((3, n))
    s_c = np.empty((3, n))
    for j in range(3):
        for i in range(n):
            v = 0.0
            for k in range(x_a.shape[1]):
                v += x_a[j, k] * d_a[j, k, i]
            s_a[j, i] = math.tanh(v)
            s_c[j, i] = math.tanh(c0[j, i] + c1[j, i] * s[j])
    e_a = np.zeros(3)
    e_c = np.zeros(3)
    iterations = 0
    for _ in range(l_max):
        iterations += 1
        below = True
        for j in range(3):
            a_pd, lr_a, lr_c, r_j = joint[j, 0], joint[j, 1], joint[j, 2], joint[j, 3]
            u_a = 0.0
            for i in range(n):
                u_a += wa[j, i] * s_a[j, i]
            s1 = a_pd * s[j] - y_f[j] - u_a - u_s[j]          # the predictive model s^(k+1)
            lam1 = 0.0
            lam0 = 0.0
            for i in range(n):
                lam1 += wc[j, i] * math.tanh(c0[j, i] + c1[j, i] * s1)
                lam0 += wc[j, i] * s_c[j, i]
            e_a[j] = -gamma * lam1                           # "control law improvement"
            e_c[j] = lam0 - r_j * s[j] - gamma * a_pd * lam1   # "value function determination"
            for i in range(n):                               # both with the weights of iteration l
                wa[j, i] = wa[j, i] - e_a[j] * lr_a * s_a[j, i] - k_a * lr_a * wa[j, i]
                wc[j, i] = wc[j, i] - e_c[j] * lr_c * s_c[j, i] - k_c * lr_c * wc[j, i]
            below = below and abs(e_a[j]) < stop_a and abs(e_c[j]) < stop_c
        if below:
            break
    for j in range(3):
        u_a = 0.0
        norm_a = 0.0
        norm_c = 0.0
        for i in range(n):
            u_a += wa[j, i] * s_a[j, i]
            norm_a += wa[j, i] * wa[j, i]
            norm_c += wc[j, i] * wc[j, i]
        out[0, j] = u_a
        out[1, j] = e_a[j]
        out[2, j] = e_c[j]
        out[3, j] = math.sqrt(norm_a)
        out[4, j] = math.sqrt(norm_c)
    return iterations


class DHPController(TrackingController):
    """The DHP tracking controller: 3 actor and 3 critic RVFL nets, zero initial output weights.

    The random input weights are drawn from ``numpy.random.default_rng(seed)`` in the order actor 1,
    critic 1, actor 2, critic 2, actor 3, critic 3.  The output weights live here as float lists
    (the hot path); :meth:`networks` hands out the nets with their current weights.
    """

    name = "dhp"
    n_networks = 6

    def __init__(self, config: DHPConfig, model: PlantParams, seed: int) -> None:
        self.config = config
        self.model = model
        self.seed = seed
        rng = np.random.default_rng(seed)
        n = config.n_neurons
        self._actors: list[RVFLNet] = []
        self._critics: list[RVFLNet] = []
        for _ in range(3):
            self._actors.append(RVFLNet.random(rng, len(ACTOR_INPUTS), n, config.input_weight_range,
                                               config.kappa_actor, config.beta))
            self._critics.append(RVFLNet.random(rng, len(CRITIC_INPUTS), n, config.input_weight_range,
                                                config.kappa_critic, config.beta))
        half_beta = 0.5 * config.beta
        # kappa and beta/2 folded into the fixed input weights: S = tanh(x_raw . D_eff).
        self._da_eff = np.ascontiguousarray(
            [a.input_weights * (a.kappa * half_beta)[:, None] for a in self._actors], dtype=np.float64)
        # The critic's pre-activation at s is c0_i + c1_i s.
        self._c0 = np.array([c.input_weights[0] * (c.kappa[0] * half_beta) for c in self._critics])
        self._c1 = np.array([c.input_weights[1] * (c.kappa[1] * half_beta) for c in self._critics])
        # Per joint: a = 1 - K_D, Gamma_A, Gamma_C, R.
        self._joint = np.array([(1.0 - config.gains.k_d[j], config.learning_rate_actor[j],
                                 config.learning_rate_critic[j], config.r[j]) for j in range(3)])
        self._wa = np.zeros((3, n))
        self._wc = np.zeros((3, n))

    # ------------------------------------------------------------------ weights

    def reset(self) -> None:
        self._wa = np.zeros((3, self.config.n_neurons))
        self._wc = np.zeros((3, self.config.n_neurons))

    def weights(self) -> dict[str, np.ndarray]:
        """``actor`` and ``critic`` output weights, each of shape (3, n_neurons) (row j = joint j+1)."""
        return {"actor": self._wa.copy(), "critic": self._wc.copy()}

    def weight_trace(self) -> np.ndarray:
        return np.concatenate((self._wa.ravel(), self._wc.ravel()))

    def networks(self) -> tuple[list[RVFLNet], list[RVFLNet]]:
        """The actor and critic nets of joints 1-3 (fixed D, kappa, beta) with the current output weights."""
        for net, w in zip(self._actors + self._critics, [*self._wa, *self._wc]):
            net.output_weights = np.array(w)
        return self._actors, self._critics

    def set_weights(self, actor: np.ndarray, critic: np.ndarray) -> None:
        """Replace the output weights (a warm start, or a test), each of shape (3, n_neurons).

        Raises:
            ValueError: wrong shape, non-finite values, or a row norm beyond ``weight_bound``.
        """
        wa = np.array(actor, dtype=float)
        wc = np.array(critic, dtype=float)
        shape = (3, self.config.n_neurons)
        if wa.shape != shape or wc.shape != shape:
            raise ValueError(f"actor and critic weights need shape {shape}, got {wa.shape} and {wc.shape}")
        if not (np.isfinite(wa).all() and np.isfinite(wc).all()):
            raise ValueError("weights must be finite")
        norms = np.concatenate((np.linalg.norm(wa, axis=1), np.linalg.norm(wc, axis=1)))
        if norms.max() > self.config.weight_bound:
            raise ValueError(f"a weight norm {norms.max():g} exceeds weight_bound {self.config.weight_bound:g}")
        self._wa = np.ascontiguousarray(wa)
        self._wc = np.ascontiguousarray(wc)

    # ------------------------------------------------------------------ step

    def step(self, q: np.ndarray, qd: np.ndarray, ref: Reference, h: float) -> ControlOutput:
        x = step_inputs(q, qd, ref, h)
        cfg = self.config
        gains = cfg.gains
        err = tracking_errors(gains, x)
        s = err.s
        y_f = predicted_bias(self.model, x.q, x.qd, h)
        require_finite("predicted Y_f", y_f)
        u_s, active = supervisory_term(cfg.supervisory, s)

        x_a = np.array([(1.0, s[j], err.e[j], err.e2[j], x.q_d[j], x.qd_d[j], x.q[j], x.qd[j]) for j in range(3)])
        wa, wc = self._wa.copy(), self._wc.copy()
        out = np.empty((5, 3))
        iterations = _internal_loop(np.array(s), np.array(y_f), np.array(u_s), x_a, self._da_eff, self._c0,
                                    self._c1, wa, wc, self._joint, cfg.gamma, cfg.k_actor, cfg.k_critic,
                                    cfg.stop_actor_error, cfg.stop_critic_error, cfg.l_max, out)
        norms = out[3:].ravel().tolist()   # actor joints 1-3, then critic joints 1-3
        self._check_weights(norms)
        u_a = out[0].tolist()
        require_finite("actor output u_A", u_a)

        m = mass_rows(self.model, x.q)
        big_pd, big_d = pd_base(m, gains, err, x, h)
        big_a = to_u_scale(m, u_a, h)
        big_s = to_u_scale(m, u_s, h)
        u = [big_a[j] + big_pd[j] + big_s[j] + big_d[j] for j in range(3)]
        require_finite("u", u)
        self._wa, self._wc = wa, wc  # commit the learning only once everything is known to be sound
        u_arr, a_arr, pd_arr, s_arr, d_arr, e_arr, e2_arr, s_err_arr = rows(
            u, big_a, big_pd, big_s, big_d, err.e, err.e2, s)
        return ControlOutput(u=u_arr, U_A=a_arr, U_PD=pd_arr, U_S=s_arr, U_D=d_arr, e=e_arr, e2=e2_arr,
                             s=s_err_arr, actor_error=out[1], critic_error=out[2], iterations=iterations,
                             weight_norms=np.array(norms), supervisory_active=np.array(active))

    def _check_weights(self, norms: list[float]) -> None:
        if max(norms) <= self.config.weight_bound and math.isfinite(sum(norms)):
            return
        labels = ("actor", "critic")
        for i, v in enumerate(norms):
            who = f"{labels[i // 3]} weights joint {i % 3 + 1}"
            if not math.isfinite(v):
                raise ControllerDiverged(who, v)
            if v > self.config.weight_bound:
                raise ControllerDiverged(who, v, self.config.weight_bound)
