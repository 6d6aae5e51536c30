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

**Fast form.** Within one step the actor's input x_A is fixed, so W_A(l) = alpha W_A(0) + beta S_A and
u_A follows the scalar recurrence u_A(l+1) = a_A u_A(l) - Gamma_A e_A |S_A|^2 (a_A = 1 - k_A Gamma_A);
the critic's weights stay in span{W_C(0), S_C0}, so each iteration needs only the 8 critic
sigmoids at s^(k+1) and two dot products per joint.  The loop runs on Python floats (3 x 8 numpy
calls cost more than the arithmetic).  tests/test_dhp.py keeps the literal numpy version of 3.5
and checks this one against it.
"""
from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from operator import mul

import numpy as np

from config.schema import spec
from controller import plant_model
from controller.base import ControlOutput, ControllerDiverged, Reference, TrackingController
from controller.pd import (TrackingGains, Vec3, mass_rows, pd_base, require_finite, rows, step_inputs, to_u_scale,
                           tracking_errors)
from controller.plant_model import PlantParams
from controller.rvfl import RVFLNet

Vec2 = tuple[float, float]
Vec8 = tuple[float, float, float, float, float, float, float, float]
#: (u_A, alpha_A, beta_A, alpha_C, beta_C, e_A, e_C) after one inner iteration of one joint.
_LoopState = tuple[float, float, float, float, float, float, float]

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
    m_inv_b = plant_model.inverse_mass_times(model, q, plant_model.bias_forces(model, q, qd))
    return (h * m_inv_b[0], h * m_inv_b[1], h * m_inv_b[2])


def _inner_loop_source(n: int) -> str:
    """Python source of the inner loop of one joint with the n critic sigmoids written out.

    The arithmetic is that of paper-model.md 3.5 in the fast form of the module docstring; writing
    the n neurons out (instead of a loop over them) saves about a third of the step time.  The
    sums run left to right from the first neuron, exactly as a loop would add them.
    """
    idx = range(n)
    unpack = lambda name: ", ".join(f"{name}{i}" for i in idx) + ("," if n == 1 else "")  # noqa: E731
    lines = [
        "def inner_loop(c0, c1, w, v, offset, u_a, lam0_w, lam0_s, target0, gamma_a_pd, decay_a, k_u_a,",
        "               k_beta_a, decay_c, lr_c, stop_lam1, stop_c, l_max, gamma, tanh=math.tanh):",
        f"    {unpack('c0_')} = c0",
        f"    {unpack('c1_')} = c1",
        f"    {unpack('w')} = w",
        f"    {unpack('v')} = v",
        "    beta_a = 0.0",
        "    alpha_c = 1.0",
        "    beta_c = 0.0",
        "    lam1 = e_c = 0.0",
        "    below = {}",
        "    for it in range(l_max):",
        "        s1 = offset - u_a",  # the predictive model s^(k+1) with the actor of iteration l
    ]
    lines += [f"        t{i} = tanh(c0_{i} + c1_{i} * s1)" for i in idx]
    lines += [
        "        lam1 = alpha_c * (" + " + ".join(f"w{i} * t{i}" for i in idx) + ") + beta_c * ("
        + " + ".join(f"v{i} * t{i}" for i in idx) + ")",
        "        e_c = alpha_c * lam0_w + beta_c * lam0_s - target0 - gamma_a_pd * lam1",
        "        u_a = decay_a * u_a + k_u_a * lam1",
        "        beta_a = decay_a * beta_a + k_beta_a * lam1",
        "        alpha_c *= decay_c",
        "        beta_c = decay_c * beta_c - lr_c * e_c",
        "        if -stop_lam1 < lam1 < stop_lam1 and -stop_c < e_c < stop_c:",
        "            below[it] = (u_a, decay_a ** (it + 1), beta_a, alpha_c, beta_c, -gamma * lam1, e_c)",
        "    return below, (u_a, decay_a ** l_max, beta_a, alpha_c, beta_c, -gamma * lam1, e_c)",
    ]
    return "\n".join(lines) + "\n"


@functools.lru_cache(maxsize=None)
def _inner_loop_kernel(n: int) -> Callable[..., tuple[dict[int, _LoopState], _LoopState]]:
    """The compiled :func:`_inner_loop_source` for n neurons (once per n)."""
    namespace: dict[str, object] = {"math": math}
    exec(compile(_inner_loop_source(n), f"<dhp inner loop, {n} neurons>", "exec"), namespace)  # noqa: S102
    return namespace["inner_loop"]  # type: ignore[return-value]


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
        # S_A of the three joints at once: tanh(x_raw(24) @ DA_eff(24x24)), with kappa and beta/2
        # folded into the fixed input weights of a block-diagonal matrix.
        n_in = len(ACTOR_INPUTS)
        self._da_eff = np.zeros((3 * n_in, 3 * n))
        for j, a in enumerate(self._actors):
            self._da_eff[j * n_in:(j + 1) * n_in, j * n:(j + 1) * n] = a.input_weights * (a.kappa * half_beta)[:, None]
        # The critic's pre-activation at s is c0_i + c1_i s.
        self._c0 = [(c.input_weights[0] * (c.kappa[0] * half_beta)).tolist() for c in self._critics]
        self._c1 = [(c.input_weights[1] * (c.kappa[1] * half_beta)).tolist() for c in self._critics]
        # Per-joint constants of the inner loop: a = 1 - K_D, gamma a, Gamma_A, Gamma_C, the decays
        # 1 - k Gamma of the regularisation, and R.
        self._loop_constants = [
            (1.0 - config.gains.k_d[j], config.gamma * (1.0 - config.gains.k_d[j]),
             config.learning_rate_actor[j], config.learning_rate_critic[j],
             1.0 - config.k_actor * config.learning_rate_actor[j],
             1.0 - config.k_critic * config.learning_rate_critic[j], config.r[j])
            for j in range(3)]
        self._kernel = _inner_loop_kernel(n)
        self._wa: list[list[float]] = [[0.0] * n for _ in range(3)]
        self._wc: list[list[float]] = [[0.0] * n for _ in range(3)]

    # ------------------------------------------------------------------ weights

    def reset(self) -> None:
        n = self.config.n_neurons
        self._wa = [[0.0] * n for _ in range(3)]
        self._wc = [[0.0] * n for _ in range(3)]

    def weights(self) -> dict[str, np.ndarray]:
        """``actor`` and ``critic`` output weights, each of shape (3, n_neurons) (row j = joint j+1)."""
        return {"actor": np.array(self._wa), "critic": np.array(self._wc)}

    def weight_trace(self) -> np.ndarray:
        return np.array(self._wa + self._wc).ravel()

    def networks(self) -> tuple[list[RVFLNet], list[RVFLNet]]:
        """The actor and critic nets of joints 1-3 (fixed D, kappa, beta) with the current output weights."""
        for net, w in zip(self._actors + self._critics, self._wa + self._wc):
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
        self._wa = wa.tolist()
        self._wc = wc.tolist()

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

        # Fixed within the step: the actor's hidden outputs S_A and the critic's S_C0 at s(k).
        x_a = []
        for j in range(3):
            x_a += (1.0, s[j], err.e[j], err.e2[j], x.q_d[j], x.qd_d[j], x.q[j], x.qd[j])
        s_a_all = np.tanh(np.array(x_a) @ self._da_eff).tolist()
        n = cfg.n_neurons
        tanh = math.tanh
        s_a, s_c0, runs = [], [], []
        for j in range(3):
            s_a.append(s_a_all[j * n:(j + 1) * n])
            s_c0.append([tanh(c0 + c1 * s[j]) for c0, c1 in zip(self._c0[j], self._c1[j])])
            runs.append(self._inner_loop(j, s[j], y_f[j] + u_s[j], s_a[j], s_c0[j]))
        # The loop stops at the first iteration in which every joint's errors are below the limits;
        # otherwise after l_max iterations.
        stops = set(runs[0][0]).intersection(runs[1][0], runs[2][0])
        if stops:
            last = min(stops)
            states = [run[0][last] for run in runs]
        else:
            last = cfg.l_max - 1
            states = [run[1] for run in runs]

        wa, wc = [], []
        for j, (_, alpha_a, beta_a, alpha_c, beta_c, _, _) in enumerate(states):
            wa.append([alpha_a * w + beta_a * v for w, v in zip(self._wa[j], s_a[j])])
            wc.append([alpha_c * w + beta_c * v for w, v in zip(self._wc[j], s_c0[j])])
        norms = [math.hypot(*w) for w in wa + wc]
        self._check_weights(norms)
        u_a = [st[0] for st in states]
        require_finite("actor output u_A", u_a)

        m = mass_rows(self.model, x.q)
        big_pd, big_d = pd_base(m, gains, err, x, h)
        big_a = to_u_scale(m, u_a, h)
        big_s = to_u_scale(m, u_s, h)
        u = [big_a[j] + big_pd[j] + big_s[j] + big_d[j] for j in range(3)]
        require_finite("u", u)
        self._wa, self._wc = wa, wc  # commit the learning only once everything is known to be sound
        u_arr, a_arr, pd_arr, s_arr, d_arr, e_arr, e2_arr, s_err_arr, ea_arr, ec_arr = rows(
            u, big_a, big_pd, big_s, big_d, err.e, err.e2, s, [st[5] for st in states], [st[6] for st in states])
        return ControlOutput(u=u_arr, U_A=a_arr, U_PD=pd_arr, U_S=s_arr, U_D=d_arr, e=e_arr, e2=e2_arr,
                             s=s_err_arr, actor_error=ea_arr, critic_error=ec_arr, iterations=last + 1,
                             weight_norms=np.array(norms), supervisory_active=np.array(active))

    def _inner_loop(self, j: int, s_j: float, bias_j: float, s_a: list[float], s_c0: list[float]
                    ) -> tuple[dict[int, _LoopState], _LoopState]:
        """All l_max iterations of joint j (the joints are independent inside the loop; only the
        stop rule couples them).

        A state is, after the update of iteration l: (u_A, alpha_A, beta_A, alpha_C, beta_C, e_A, e_C)
        with W_A = alpha_A W_A(0) + beta_A S_A and W_C = alpha_C W_C(0) + beta_C S_C0.  Returns the
        states of the iterations whose errors were below the stop limits (only there can the loop
        stop) by iteration, and the state after the last iteration.  ``bias_j`` is Y^_fj + u_Sj.
        """
        a_pd, gamma_a_pd, lr_a, lr_c, decay_a, decay_c, r_j = self._loop_constants[j]
        cfg = self.config
        gamma = cfg.gamma
        wc0 = self._wc[j]
        sa2 = sum(map(mul, s_a, s_a))
        k_beta_a = lr_a * gamma  # -e_A Gamma_A = gamma Gamma_A lambda1: the actor's step along S_A ...
        return self._kernel(
            self._c0[j], self._c1[j], wc0, s_c0,
            a_pd * s_j - bias_j,                     # s^(k+1) = this - u_A
            sum(map(mul, self._wa[j], s_a)),         # u_A(0)
            sum(map(mul, wc0, s_c0)),                # W_C(0) . S_C0
            sum(map(mul, s_c0, s_c0)),               # |S_C0|^2
            r_j * s_j, gamma_a_pd, decay_a, k_beta_a * sa2, k_beta_a, decay_c, lr_c,
            cfg.stop_actor_error / gamma,            # |e_A| < stop  <=>  |lambda1| < stop / gamma
            cfg.stop_critic_error, cfg.l_max, gamma)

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
