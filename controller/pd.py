"""The PD-only baseline (paper-model.md 4.2) and the tracking errors and PD base shared by all three
controllers.

    e  = q - q_d,   e2 = q' - q'_d,   s = e2 + Lambda e                          [rad, rad/s]
    u  = -(1/h) M^(q) [ K_D s - Y_D ],   Y_D = h (q''_d - Lambda e2)              [-]

In the u scale (controller/base.py): U_PD = -(1/h) M^ K_D s and U_D = +(1/h) M^ Y_D = M^ (q''_d - Lambda e2).
M^ is the controller's model of the plant (``PlantParams``: nominal, or deliberately wrong).

The article uses "the same set of parameters" K_D, Lambda for the PD, MNN and DHP systems, so they
live in one :class:`TrackingGains` that every controller config holds as ``gains``.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from config.schema import spec
from controller import plant_model
from controller.base import ControlOutput, ControllerDiverged, Reference, TrackingController
from controller.jit import kernel
from controller.plant_model import PlantParams, _mass_at

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class TrackingGains:
    """K_D and Lambda of the control law (19)-(20), shared by PD, MNN and DHP."""

    lambda_: Vec3 = spec((1.0, 1.0, 1.0), gt=0.0, le=100.0,
                         doc="[CALIBRATED] diagonal of Lambda in s = e2 + Lambda e [1/s]")
    k_d: Vec3 = spec((1.2, 1.2, 1.2), gt=0.0, lt=2.0,
                     doc="[CALIBRATED] diagonal of K_D in u_PD = K_D s (form 19); the closed loop "
                         "s(k+1) = (I - K_D) s(k) + ... is stable for 0 < K_D < 2")


@dataclass(frozen=True)
class PDConfig:
    """The PD-only controller: just the shared gains."""

    gains: TrackingGains = field(default_factory=TrackingGains, metadata={"doc": "K_D and Lambda"})


class StepInputs(NamedTuple):
    """One step's measurements and reference as float tuples (used to name a bad input)."""

    q: Vec3
    qd: Vec3
    q_d: Vec3
    qd_d: Vec3
    qdd_d: Vec3


def _floats3(v: Sequence[float]) -> Vec3:
    values = v.tolist() if type(v) is np.ndarray and v.shape == (3,) else [float(x) for x in v]
    if len(values) != 3:
        raise ValueError(f"expected 3 joint values, got {len(values)}")
    return tuple(values)  # type: ignore[return-value]


def step_inputs(q: Sequence[float], qd: Sequence[float], ref: Reference, h: float) -> StepInputs:
    """The inputs of a step as floats, checked.

    Raises:
        ValueError: h is not a positive finite number of seconds, or a vector is not of length 3.
        ControllerDiverged: a measured or reference value is not finite (a sensor or a trajectory
            gone wrong; the daemon stops, as for any divergence).
    """
    if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0.0):
        raise ValueError(f"the sample time h must be a positive number of seconds, got {h!r}")
    inputs = StepInputs(_floats3(q), _floats3(qd), _floats3(ref.q), _floats3(ref.qd), _floats3(ref.qdd))
    if not math.isfinite(sum(inputs.q + inputs.qd + inputs.q_d + inputs.qd_d + inputs.qdd_d)):
        # A non-finite sum means a non-finite value (or absurd magnitudes): name the first one.
        for label, values in (("q", inputs.q), ("q'", inputs.qd), ("q_d", inputs.q_d), ("q'_d", inputs.qd_d),
                              ("q''_d", inputs.qdd_d)):
            require_finite(f"input {label}", values)
        raise ControllerDiverged("input magnitudes", float("inf"))
    return inputs


def law_inputs(q: Sequence[float], qd: Sequence[float], ref: Reference, h: float) -> np.ndarray:
    """The inputs of a step as the (5, 3) float64 array the kernels take: rows q [rad],
    q' [rad/s], q_d [rad], q'_d [rad/s], q''_d [rad/s^2].

    Raises:
        ValueError, ControllerDiverged: as :func:`step_inputs` (which names the bad input).
    """
    try:
        x = np.array((q, qd, ref.q, ref.qd, ref.qdd), dtype=np.float64)
    except (ValueError, TypeError):
        x = None
    if (x is None or x.shape != (5, 3) or not math.isfinite(x.sum())
            or not (type(h) is float and math.isfinite(h) and h > 0.0)):
        # step_inputs raises, naming what is wrong; if it does not, h was an int or the values
        # are so large that their sum overflows.
        x = np.array(step_inputs(q, qd, ref, h), dtype=np.float64)
        if not math.isfinite(x.sum()):
            raise ControllerDiverged("input magnitudes", float("inf"))
    return x


@kernel("UniTuple(float64, 3)(float64, float64, float64, float64, float64, float64, float64, float64)")
def to_u_scale(m11: float, m22: float, m23: float, m33: float, v1: float, v2: float, v3: float,
               h: float) -> tuple[float, float, float]:
    """-(1/h) M^ v: a term of the bracket of (19) in the u scale (M^ = [[m11, 0, 0], [0, m22, m23],
    [0, m23, m33]], every product written out as for a full matrix)."""
    k = -1.0 / h
    return (k * (m11 * v1 + 0.0 * v2 + 0.0 * v3),
            k * (0.0 * v1 + m22 * v2 + m23 * v3),
            k * (0.0 * v1 + m23 * v2 + m33 * v3))


#: Rows of the array :func:`law_terms` fills.
ROW_E, ROW_E2, ROW_S, ROW_U_PD, ROW_U_D = range(5)


@kernel("void(float64[::1], float64[:, ::1], float64[::1], float64[::1], float64, float64[:, ::1])")
def law_terms(c: np.ndarray, x: np.ndarray, lam: np.ndarray, kd: np.ndarray, h: float, out: np.ndarray) -> None:
    """The parts every controller shares (paper-model.md 2.3, 4), into ``out`` (5, 3):

        e = q - q_d [rad],  e2 = q' - q'_d [rad/s],  s = e2 + Lambda e [rad/s]
        U_PD = -(1/h) M^ K_D s,  U_D = -(1/h) M^ (-Y_D) = M^ (q''_d - Lambda e2)   [-]

    ``c``: the controller model's coefficient array (M^); ``x``: :func:`law_inputs`.
    """
    m11, m22, m23, m33 = _mass_at(c, x[0, 1], x[0, 2])
    v = np.empty((2, 3))
    for j in range(3):
        e = x[0, j] - x[2, j]
        e2 = x[1, j] - x[3, j]
        s = e2 + lam[j] * e
        out[ROW_E, j] = e
        out[ROW_E2, j] = e2
        out[ROW_S, j] = s
        v[0, j] = kd[j] * s
        v[1, j] = -(h * (x[4, j] - lam[j] * e2))       # -Y_D
    for r in range(2):
        u1, u2, u3 = to_u_scale(m11, m22, m23, m33, v[r, 0], v[r, 1], v[r, 2], h)
        out[ROW_U_PD + r, 0], out[ROW_U_PD + r, 1], out[ROW_U_PD + r, 2] = u1, u2, u3


def require_finite(quantity: str, values: Sequence[float]) -> None:
    """Raises ControllerDiverged naming ``quantity`` and the joint if any value is not finite."""
    for j, v in enumerate(values):
        if not math.isfinite(v):
            raise ControllerDiverged(f"{quantity} joint {j + 1}", float(v))


def gains_arrays(gains: TrackingGains) -> tuple[np.ndarray, np.ndarray]:
    """Lambda and K_D as the float64 arrays :func:`law_terms` takes.

    Raises:
        ValueError: either does not hold one value per joint (the kernels do not check bounds).
    """
    lam, kd = np.array(gains.lambda_, dtype=np.float64), np.array(gains.k_d, dtype=np.float64)
    if lam.shape != (3,) or kd.shape != (3,):
        raise ValueError(f"gains need lambda_ and k_d of three joints each, got {len(gains.lambda_)} and "
                         f"{len(gains.k_d)} values")
    return lam, kd


def zeros3() -> np.ndarray:
    return np.zeros(3)


class PDController(TrackingController):
    """u = -(1/h) M^ [K_D s - Y_D] (paper-model.md 4.2): the DHP law (19) with u_A = u_S = 0."""

    name = "pd"
    n_networks = 0

    def __init__(self, config: PDConfig, model: PlantParams) -> None:
        self.config = config
        self.model = model
        self._lambda, self._k_d = gains_arrays(config.gains)

    def reset(self) -> None:
        """Nothing is learned; only a hand-over offset is forgotten."""
        self._offset = None

    def step(self, q: np.ndarray, qd: np.ndarray, ref: Reference, h: float) -> ControlOutput:
        x = law_inputs(q, qd, ref, h)
        terms = np.empty((6, 3))
        law_terms(self.model.coefficient_array, x, self._lambda, self._k_d, float(h), terms[1:])
        terms[0] = terms[1 + ROW_U_PD] + terms[1 + ROW_U_D]
        if self._offset is not None:        # the hand-over offset, reported in U_D (controller/handover.py)
            offset = self._offset.take(terms[0], float(h))
            terms[0] += offset
            terms[1 + ROW_U_D] += offset
        require_finite("u", terms[0].tolist())
        u, e, e2, s, u_pd, u_d = terms
        return ControlOutput(u=u, U_A=zeros3(), U_PD=u_pd, U_S=zeros3(), U_D=u_d, e=e, e2=e2, s=s)


def _first_calls() -> None:
    """The first call of a compiled function costs ~0.3 ms of numba dispatch set-up: at import."""
    PDController(PDConfig(), plant_model.nominal_params()).step((0.0, 0.4, -0.9), (0.0, 0.0, 0.0),
                                                               Reference.hold(np.array([0.0, 0.4, -0.9])), 0.01)


_first_calls()
