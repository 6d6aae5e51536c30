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
from dataclasses import dataclass, field, fields

import numpy as np

from config.schema import spec
from controller.base import ControlOutput, ControllerDiverged, Reference, TrackingController
from controller import pd, plant_model
from controller.jit import kernel
from controller.pd import TrackingGains, Vec3, gains_arrays, law_inputs, law_terms, require_finite, to_u_scale
from controller.plant_model import PlantParams, _inverse_mass_bias, _mass_at, _solve
from controller.rvfl import InputWeightDraw, RVFLNet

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
                                    doc="[GUESS] D_A, D_C drawn in [low, high], fixed")
    input_weight_draw: InputWeightDraw = spec(
        "uniform", doc="[GUESS] how D is drawn: 'uniform' i.i.d. U(low, high); 'stratified' a Latin-hypercube "
                       "draw, each input's n weights one in each of n equal strata of [low, high]")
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


@kernel("void(float64, float64, float64[::1], float64[::1], float64[::1], float64[::1])")
def supervisory(phi: float, sigma: float, b: np.ndarray, s: np.ndarray, u_s: np.ndarray, active: np.ndarray) -> None:
    """u_S = I* (b + sigma) sgn(s) into ``u_s`` and I* (1.0 where |s_j| >= Phi, else 0.0) into ``active``."""
    for j in range(3):
        on = abs(s[j]) >= phi
        active[j] = 1.0 if on else 0.0
        u_s[j] = (b[j] + sigma) * math.copysign(1.0, s[j]) if on else 0.0


def supervisory_term(cfg: SupervisoryConfig, s: Sequence[float]) -> tuple[Vec3, tuple[bool, bool, bool]]:
    """u_S = I* (b + sigma) sgn(s) and I* (True where |s_j| >= Phi) for s [rad/s].

    Raises:
        ValueError: s does not hold three values.
    """
    s_arr = np.array(s, dtype=np.float64)
    if s_arr.shape != (3,):
        raise ValueError(f"the supervisory term needs s of the three joints, got shape {s_arr.shape}")
    b = np.array(cfg.b, dtype=np.float64)
    if b.shape != (3,):
        raise ValueError(f"supervisory.b needs three joints' values, got {len(cfg.b)}")
    u_s, active = np.empty(3), np.empty(3)
    supervisory(cfg.phi, cfg.sigma, b, s_arr, u_s, active)
    return tuple(u_s.tolist()), tuple(bool(v) for v in active)  # type: ignore[return-value]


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


#: Rows of the array :func:`_dhp_step` fills.
(ROW_U, ROW_U_A, ROW_U_S, ROW_E_A, ROW_E_C, ROW_E, ROW_E2, ROW_S, ROW_U_PD, ROW_U_D, ROW_NORM_A, ROW_NORM_C,
 ROW_ACTIVE, ROW_Y_F, ROW_ACTOR) = range(15)


#: Entries of DHPController's fixed parameter array (numba's dispatch costs per argument, so the
#: config's scalars travel as one array).
P_PHI, P_SIGMA, P_GAMMA, P_K_A, P_K_C, P_STOP_A, P_STOP_C, P_WEIGHT_BOUND, P_L_MAX = range(9)
P_B = 9                             # three entries: supervisory.b
N_PARAMS = 12

#: The largest input magnitude the step takes unchecked: 15 values below it cannot sum to an
#: overflow in any order, so :func:`controller.pd.law_inputs` would pass them.
_INPUT_BOUND = 1e300


@kernel("int64(float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], float64[::1], boolean, "
        "float64, float64[::1], float64[::1], float64[::1], float64[:, :, ::1], float64[:, :, ::1], "
        "float64[:, ::1], float64[:, ::1], float64[:, ::1], boolean, float64[::1], float64, "
        "float64[:, ::1], boolean[::1])")
def _dhp_step(c: np.ndarray, q: np.ndarray, qd: np.ndarray, q_d: np.ndarray, qd_d: np.ndarray, qdd_d: np.ndarray,
              checked: bool, h: float, lam: np.ndarray, kd: np.ndarray, params: np.ndarray, d_a: np.ndarray,
              c01: np.ndarray, wa: np.ndarray, wc: np.ndarray, joint: np.ndarray,
              has_offset: bool, offset: np.ndarray, factor: float, out: np.ndarray, active_out: np.ndarray) -> int:
    """One DHP step (module docstring) into ``out`` (15, 3), rows ``ROW_*``, and I* as booleans into
    ``active_out`` (3,) (``out[ROW_ACTIVE] != 0.0``, a numpy call saved); ``wa``, ``wc`` are
    updated in place.  ``c``: the controller model's coefficients (M^, Y^_f); q, qd, q_d, qd_d,
    qdd_d: the step's inputs, the rows of :func:`controller.pd.law_inputs`; ``params``: the
    config's scalars and the supervisory b (``P_*``); ``c01``: the critic's c0 and c1 (2, 3, n).
    Y^_f = h M^-1 (C q' + F + G) with the controller's model (paper-model.md 2.4, eq. 8).

    Unless ``checked`` (law_inputs has passed them), the inputs must be three values each and all
    of magnitude below :data:`_INPUT_BOUND` (NaN and inf are not), else 0 is returned before
    anything is written: the caller then lets law_inputs judge them.  (Here rather than in
    law_inputs: building its (5, 3) array and summing it were two numpy calls per step.)

    With ``has_offset``, ``offset`` is this step's hand-over offset U_O [-] (controller/handover.py):
    -h M^-1 U_O is a known part of the predictive model's command, U_O is added to u and U_D, and
    then ``offset`` is advanced in place (``*= factor``) to the next step's U_O.  (In the kernel
    rather than in Python: those were ~7 numpy operations and dispatches on 3-vectors per step.)

    Returns the internal iterations run (>= 1), negated when the caller has to look closer: some value of
    ``out`` is not finite or a weight norm exceeds the weight bound.  Nothing is raised here; the
    caller names what went wrong.
    """
    phi, sigma, b = params[P_PHI], params[P_SIGMA], params[P_B:P_B + 3]
    gamma, k_a, k_c = params[P_GAMMA], params[P_K_A], params[P_K_C]
    stop_a, stop_c, l_max = params[P_STOP_A], params[P_STOP_C], int(params[P_L_MAX])
    weight_bound = params[P_WEIGHT_BOUND]
    c0, c1 = c01[0], c01[1]
    if q.shape[0] != 3 or qd.shape[0] != 3 or q_d.shape[0] != 3 or qd_d.shape[0] != 3 or qdd_d.shape[0] != 3:
        return 0
    x = np.empty((5, 3))
    for j in range(3):
        x[0, j], x[1, j], x[2, j], x[3, j], x[4, j] = q[j], qd[j], q_d[j], qd_d[j], qdd_d[j]
    if not checked:
        for r in range(5):
            for j in range(3):
                if not abs(x[r, j]) < _INPUT_BOUND:
                    return 0
    terms = np.empty((5, 3))                    # rows pd.ROW_E ... pd.ROW_U_D
    law_terms(c, x, lam, kd, h, terms)
    s = terms[pd.ROW_S].copy()
    m_inv_b = _inverse_mass_bias(c, x[0, 1], x[0, 2], x[1, 0], x[1, 1], x[1, 2])
    m11, m22, m23, m33 = _mass_at(c, x[0, 1], x[0, 2])
    u_o = np.zeros(3)                           # -h M^-1 U_O, the offset's part of the bracket of (19)
    if has_offset:
        mi1, mi2, mi3 = _solve((m11, m22, m23, m33), offset[0], offset[1], offset[2])
        u_o[0], u_o[1], u_o[2] = -h * mi1, -h * mi2, -h * mi3
    y_f = np.empty(3)
    u_s = np.empty(3)
    active = np.empty(3)
    supervisory(phi, sigma, b, s, u_s, active)
    x_a = np.empty((3, 8))
    for j in range(3):
        y_f[j] = h * m_inv_b[j]
        out[ROW_ACTIVE, j] = active[j]
        active_out[j] = active[j] != 0.0
        x_a[j, 0], x_a[j, 1], x_a[j, 2], x_a[j, 3] = 1.0, s[j], terms[pd.ROW_E, j], terms[pd.ROW_E2, j]
        x_a[j, 4], x_a[j, 5], x_a[j, 6], x_a[j, 7] = x[2, j], x[3, j], x[0, j], x[1, j]
    loop_out = np.empty((5, 3))
    known = np.empty(3)                         # the command's known parts beside u_A: u_S and the offset
    for j in range(3):
        known[j] = u_s[j] + u_o[j]
    iterations = _internal_loop(s, y_f, known, x_a, d_a, c0, c1, wa, wc, joint, gamma, k_a, k_c, stop_a, stop_c,
                                l_max, loop_out)
    big_a = to_u_scale(m11, m22, m23, m33, loop_out[0, 0], loop_out[0, 1], loop_out[0, 2], h)
    big_s = to_u_scale(m11, m22, m23, m33, u_s[0], u_s[1], u_s[2], h)
    for j in range(3):
        out[ROW_U_A, j] = big_a[j]
        out[ROW_U_S, j] = big_s[j]
        out[ROW_E, j], out[ROW_E2, j], out[ROW_S, j] = terms[pd.ROW_E, j], terms[pd.ROW_E2, j], s[j]
        out[ROW_U_PD, j], out[ROW_U_D, j] = terms[pd.ROW_U_PD, j], terms[pd.ROW_U_D, j]
        out[ROW_U, j] = big_a[j] + terms[pd.ROW_U_PD, j] + big_s[j] + terms[pd.ROW_U_D, j]   # U_A + U_PD + U_S + U_D
        out[ROW_E_A, j] = loop_out[1, j]
        out[ROW_E_C, j] = loop_out[2, j]
        out[ROW_NORM_A, j] = loop_out[3, j]
        out[ROW_NORM_C, j] = loop_out[4, j]
        out[ROW_Y_F, j] = y_f[j]
        out[ROW_ACTOR, j] = loop_out[0, j]
        if has_offset:                  # outside the networks, reported in U_D (controller/handover.py)
            out[ROW_U, j] = out[ROW_U, j] + offset[j]
            out[ROW_U_D, j] = out[ROW_U_D, j] + offset[j]
            offset[j] = offset[j] * factor
    # The caller's checks as one filter: everything finite and every norm within the bound means
    # they cannot raise.  (A sum of ``out`` as the filter would cost a numpy call per step.)
    sound = True
    for r in range(out.shape[0]):
        for j in range(3):
            sound = sound and math.isfinite(out[r, j])
    for j in range(3):
        sound = sound and out[ROW_NORM_A, j] <= weight_bound and out[ROW_NORM_C, j] <= weight_bound
    return iterations if sound else -iterations


class DHPController(TrackingController):
    """The DHP tracking controller: 3 actor and 3 critic RVFL nets, zero initial output weights.

    The random input weights are drawn from ``numpy.random.default_rng(seed)`` in the order actor 1,
    critic 1, actor 2, critic 2, actor 3, critic 3, as ``config.input_weight_draw`` says.  The output
    weights live here as float lists (the hot path); :meth:`networks` hands out the nets with their
    current weights.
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
                                               config.kappa_actor, config.beta, config.input_weight_draw))
            self._critics.append(RVFLNet.random(rng, len(CRITIC_INPUTS), n, config.input_weight_range,
                                                config.kappa_critic, config.beta, config.input_weight_draw))
        half_beta = 0.5 * config.beta
        # kappa and beta/2 folded into the fixed input weights: S = tanh(x_raw . D_eff).
        self._da_eff = np.ascontiguousarray(
            [a.input_weights * (a.kappa * half_beta)[:, None] for a in self._actors], dtype=np.float64)
        # The critic's pre-activation at s is c0_i + c1_i s.
        self._c0 = np.array([c.input_weights[0] * (c.kappa[0] * half_beta) for c in self._critics])
        self._c1 = np.array([c.input_weights[1] * (c.kappa[1] * half_beta) for c in self._critics])
        self._lambda, self._k_d = gains_arrays(config.gains)
        # Per joint: a = 1 - K_D, Gamma_A, Gamma_C, R.
        self._joint = np.array([(1.0 - config.gains.k_d[j], config.learning_rate_actor[j],
                                 config.learning_rate_critic[j], config.r[j]) for j in range(3)])
        self._b = np.array(config.supervisory.b, dtype=np.float64)
        if self._b.shape != (3,):   # the kernels do not check bounds
            raise ValueError(f"supervisory.b needs three joints' values, got {len(config.supervisory.b)}")
        if config.l_max < 1:
            # The step's kernel reports the iterations run (>= 1), negated for an unsound step, and 0
            # for inputs it did not take: with no iteration at all, 0 would mean both.  (The schema
            # refuses it too; a DHPConfig built in code does not pass through the schema.)
            raise ValueError(f"l_max must be at least 1 internal-loop iteration, got {config.l_max}")
        sup = config.supervisory
        self._params = np.empty(N_PARAMS)
        self._params[:P_B] = (sup.phi, sup.sigma, config.gamma, config.k_actor, config.k_critic,
                              config.stop_actor_error, config.stop_critic_error, config.weight_bound, config.l_max)
        self._params[P_B:P_B + 3] = self._b
        self._c01 = np.ascontiguousarray([self._c0, self._c1])
        self._wa = np.zeros((3, n))
        self._wc = np.zeros((3, n))

    # ------------------------------------------------------------------ weights

    def reset(self) -> None:
        self._wa = np.zeros((3, self.config.n_neurons))
        self._wc = np.zeros((3, self.config.n_neurons))
        self._offset = None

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
        c = self.model.coefficient_array
        hand_over = self._offset
        first = hand_over is not None and not hand_over.started
        x: np.ndarray | None = None
        if first or type(h) is not float or not 0.0 < h < math.inf:
            # The first tracking step needs the law terms first, and an odd h law_inputs' verdict.
            x = law_inputs(q, qd, ref, h)
            inputs, checked = (x[0], x[1], x[2], x[3], x[4]), True
        else:   # five float64 arrays go to the kernel as they are; it says if law_inputs must judge
            inputs, checked = (q, qd, ref.q, ref.qd, ref.qdd), False
        h = float(h)
        wa, wc = self._wa.copy(), self._wc.copy()
        out = np.empty((15, 3))
        active = np.empty(3, dtype=np.bool_)
        if hand_over is None:
            offset, factor = _NO_OFFSET, 1.0    # unused (and untouched) without an offset
        elif not first:                         # the kernel uses U_O(k) and advances it to U_O(k + 1)
            offset, factor = hand_over.running()
        else:                                   # the first tracking step: U_PD + U_D fix U_O(0)
            assert x is not None                # law_inputs ran above
            terms = np.empty((5, 3))
            law_terms(c, x, self._lambda, self._k_d, h, terms)
            offset, factor = hand_over.take(terms[pd.ROW_U_PD] + terms[pd.ROW_U_D], h), 1.0   # take() advanced it
        rest = (self._lambda, self._k_d, self._params, self._da_eff, self._c01, wa, wc, self._joint,
                hand_over is not None, offset, factor, out, active)
        try:
            iterations = _dhp_step(c, *inputs, checked, h, *rest)
        except TypeError:                       # not float64 arrays (numba has no matching signature)
            iterations = 0
        if iterations == 0:                     # law_inputs raises as ever, or passes values the kernel did not
            x = law_inputs(q, qd, ref, h)
            iterations = _dhp_step(c, x[0], x[1], x[2], x[3], x[4], True, h, *rest)
        if iterations < 0:                      # something is not finite or beyond the bound: name it
            iterations = -iterations
            norms = out[ROW_NORM_A:ROW_NORM_C + 1].ravel().tolist()   # actor joints 1-3, then critic joints 1-3
            if not math.isfinite(out.sum()):
                require_finite("predicted Y_f", out[ROW_Y_F].tolist())
                self._check_weights(norms)
                require_finite("actor output u_A", out[ROW_ACTOR].tolist())
                require_finite("u", out[ROW_U].tolist())
            self._check_weights(norms)
        self._wa, self._wc = wa, wc  # commit the learning only once everything is known to be sound
        # Positional, in the order _CONTROL_OUTPUT_FIELDS: 13 keywords cost ~1 us more per step here.
        return ControlOutput(out[ROW_U], out[ROW_U_A], out[ROW_U_PD], out[ROW_U_S], out[ROW_U_D], out[ROW_E],
                             out[ROW_E2], out[ROW_S], out[ROW_E_A], out[ROW_E_C], iterations,
                             out[ROW_NORM_A:ROW_NORM_C + 1].ravel(),   # a view: the same floats
                             active)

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


_NO_OFFSET = np.zeros(3)

#: The field order DHPController.step relies on when it builds a ControlOutput positionally.
_CONTROL_OUTPUT_FIELDS = ("u", "U_A", "U_PD", "U_S", "U_D", "e", "e2", "s", "actor_error", "critic_error",
                          "iterations", "weight_norms", "supervisory_active")
if tuple(f.name for f in fields(ControlOutput)) != _CONTROL_OUTPUT_FIELDS:
    raise RuntimeError("ControlOutput's fields changed: update DHPController.step and _CONTROL_OUTPUT_FIELDS")


def _first_calls() -> None:
    """The first call of a compiled function costs ~0.3 ms of numba dispatch set-up: at import."""
    q = np.array([0.0, 0.4, -0.9])
    DHPController(DHPConfig(), plant_model.nominal_params(), 0).step(q, np.zeros(3), Reference.hold(q), 0.01)
    supervisory_term(SupervisoryConfig(), (0.0, 0.0, 0.0))


_first_calls()
