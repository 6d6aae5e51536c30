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
from controller.plant_model import PlantParams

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


class TrackingErrors(NamedTuple):
    """e [rad], e2 [rad/s], s [rad/s] as float tuples (hot path) for one step."""

    e: Vec3
    e2: Vec3
    s: Vec3


class StepInputs(NamedTuple):
    """One step's measurements and reference as float tuples (the hot paths work on floats)."""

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


def tracking_errors(gains: TrackingGains, x: StepInputs) -> TrackingErrors:
    """e = q - q_d, e2 = q' - q'_d, s = e2 + Lambda e (paper-model.md 2.3)."""
    lam = gains.lambda_
    e = (x.q[0] - x.q_d[0], x.q[1] - x.q_d[1], x.q[2] - x.q_d[2])
    e2 = (x.qd[0] - x.qd_d[0], x.qd[1] - x.qd_d[1], x.qd[2] - x.qd_d[2])
    s = (e2[0] + lam[0] * e[0], e2[1] + lam[1] * e[1], e2[2] + lam[2] * e[2])
    return TrackingErrors(e, e2, s)


def additional_signal(gains: TrackingGains, err: TrackingErrors, x: StepInputs, h: float) -> Vec3:
    """Y_D = h (q''_d - Lambda e2), the "additional control signal from the discretisation" (20)."""
    lam = gains.lambda_
    a = x.qdd_d
    return (h * (a[0] - lam[0] * err.e2[0]), h * (a[1] - lam[1] * err.e2[1]), h * (a[2] - lam[2] * err.e2[2]))


MassRows = list[list[float]]


def mass_rows(model: PlantParams, q: Sequence[float]) -> MassRows:
    """M^(q) as a nested list, evaluated once per step for every product with it."""
    return plant_model.mass_matrix(model, q).tolist()


def to_u_scale(m: MassRows, v: Sequence[float], h: float) -> Vec3:
    """-(1/h) M^ v: a term of the bracket of (19) in the u scale."""
    k = -1.0 / h
    m0, m1, m2 = m
    return (k * (m0[0] * v[0] + m0[1] * v[1] + m0[2] * v[2]),
            k * (m1[0] * v[0] + m1[1] * v[1] + m1[2] * v[2]),
            k * (m2[0] * v[0] + m2[1] * v[1] + m2[2] * v[2]))


def pd_base(m: MassRows, gains: TrackingGains, err: TrackingErrors, x: StepInputs, h: float) -> tuple[Vec3, Vec3]:
    """The parts every controller shares, in the u scale: U_PD = -(1/h) M^ K_D s and
    U_D = (1/h) M^ Y_D = M^ (q''_d - Lambda e2)."""
    kd = gains.k_d
    s = err.s
    y_d = additional_signal(gains, err, x, h)
    return (to_u_scale(m, (kd[0] * s[0], kd[1] * s[1], kd[2] * s[2]), h),
            to_u_scale(m, (-y_d[0], -y_d[1], -y_d[2]), h))


def require_finite(quantity: str, values: Sequence[float]) -> None:
    """Raises ControllerDiverged naming ``quantity`` and the joint if any value is not finite."""
    for j, v in enumerate(values):
        if not math.isfinite(v):
            raise ControllerDiverged(f"{quantity} joint {j + 1}", float(v))


def vec(values: Sequence[float]) -> np.ndarray:
    """A fresh float array of a 3-tuple (ControlOutput fields)."""
    return np.array(values, dtype=float)


def rows(*vectors: Sequence[float]) -> list[np.ndarray]:
    """Many 3-vectors as rows of one fresh array (one allocation for all the ControlOutput fields)."""
    return list(np.array(vectors, dtype=float))


def zeros3() -> np.ndarray:
    return np.zeros(3)


class PDController(TrackingController):
    """u = -(1/h) M^ [K_D s - Y_D] (paper-model.md 4.2): the DHP law (19) with u_A = u_S = 0."""

    name = "pd"
    n_networks = 0

    def __init__(self, config: PDConfig, model: PlantParams) -> None:
        self.config = config
        self.model = model

    def reset(self) -> None:
        """Nothing is learned; nothing to forget."""

    def step(self, q: np.ndarray, qd: np.ndarray, ref: Reference, h: float) -> ControlOutput:
        x = step_inputs(q, qd, ref, h)
        gains = self.config.gains
        err = tracking_errors(gains, x)
        u_pd, u_d = pd_base(mass_rows(self.model, x.q), gains, err, x, h)
        u = (u_pd[0] + u_d[0], u_pd[1] + u_d[1], u_pd[2] + u_d[2])
        require_finite("u", u)
        return ControlOutput(u=vec(u), U_A=zeros3(), U_PD=vec(u_pd), U_S=zeros3(), U_D=vec(u_d),
                             e=vec(err.e), e2=vec(err.e2), s=vec(err.s))
