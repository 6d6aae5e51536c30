"""Lagrange model of the three-joint Scorbot-ER 4pc (paper-model.md sections 1-2).

    M(q) q'' + C(q, q') q' + F(q') + G(q) + tau_d = u

This one module is the plant for the loopback driver and the device emulators (integrated with
:func:`rk4_step`) *and* the predictive model of the DHP controller (evaluated with the nominal
parameters, stepped with the Euler rule :func:`euler_step` of the article's eq. 4).  There is no
second copy anywhere.

Units: q [rad], q' [rad/s], q'' [rad/s^2], u and tau_d in the normalised drive scale [-]
(paper-model.md 1.5: +-1 is about +-10 V at the DAC).  ``p`` holds identified lumped
coefficients, not masses and lengths.

The hot paths work on Python floats (3x3 numpy calls cost more than the arithmetic); the public
functions accept any length-3 sequence and return ``numpy.ndarray`` where that is the natural type.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

GRAVITY_M_S2 = 9.81

#: The article's nominal parameter vector p1..p13 [SEED].
P_NOMINAL: tuple[float, ...] = (0.0065, 0.0018, 0.0113, 0.0064, 0.0114, 0.0113, 0.0065,
                                0.5276, 0.5232, 0.5232, 0.0195, 0.0182, 0.0183)

#: Parameters while the load is carried, variant H2; p7 and p13 were lost from the text [INFERRED].
P_LOAD_H2: tuple[float, ...] = (0.007, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02,
                                0.53, 0.53, 0.53, 0.025, 0.025, 0.025)

#: The same under variant H1, where p7 is a drive inertia that mirrors p1 (0.007) [INFERRED].
P_LOAD_H1: tuple[float, ...] = P_LOAD_H2[:6] + (0.007,) + P_LOAD_H2[7:]

Variant = Literal["H2", "H1"]


@dataclass(frozen=True)
class PlantParams:
    """A parameter vector p (13 values) and the reconstruction variant that says where each p sits."""

    p: tuple[float, ...] = P_NOMINAL
    variant: Variant = "H2"
    g_m_s2: float = GRAVITY_M_S2

    def __post_init__(self) -> None:
        if len(self.p) != 13:
            raise ValueError(f"the plant needs 13 parameters p1..p13, got {len(self.p)}")
        if not all(math.isfinite(v) for v in self.p):
            raise ValueError("plant parameters must be finite")
        if self.variant not in ("H2", "H1"):
            raise ValueError(f"plant variant must be 'H2' or 'H1', got {self.variant!r}")

    @property
    def coefficients(self) -> "_Coeffs":
        """The parameters mapped to their roles (cached per instance)."""
        c = self.__dict__.get("_coeffs")
        if c is None:
            c = _Coeffs.of(self)
            object.__setattr__(self, "_coeffs", c)
        return c

    def scaled(self, factor: float) -> "PlantParams":
        """Every p multiplied by ``factor`` (model-error studies: 1.2 is a 20 % error)."""
        return PlantParams(tuple(v * factor for v in self.p), self.variant, self.g_m_s2)


def nominal_params(variant: Variant = "H2") -> PlantParams:
    """The article's nominal parameters under ``variant``."""
    return PlantParams(P_NOMINAL, variant)


def load_params(variant: Variant = "H2") -> PlantParams:
    """The disturbed parameters of the carried load (paper-model.md 1.4) under ``variant``."""
    return PlantParams(P_LOAD_H2 if variant == "H2" else P_LOAD_H1, variant)


@dataclass(frozen=True, slots=True)   # slots: the hot path reads a dozen of these per call
class _Coeffs:
    """p mapped to roles: inertia (i1..i4, m22x, m33x), gravity (ga, gb times g), friction.

    ``i23``, ``i4x2`` and ``m33`` are sums and products the formulas below use every time,
    computed once; each equals the expression it replaces to the last bit (same operands, same
    order), so the hot path gives the same floats as the formulas written out."""

    i1: float
    i2: float
    i3: float
    i4: float
    m22x: float
    m33x: float
    gga: float
    ggb: float
    visc: tuple[float, float, float]
    coul: tuple[float, float, float]
    i23: float = 0.0
    i4x2: float = 0.0
    m33: float = 0.0

    @staticmethod
    def of(params: PlantParams) -> "_Coeffs":
        p = params.p
        g = params.g_m_s2
        if params.variant == "H2":
            m22x, m33x, ga, gb = p[4], 0.0, p[5], p[6]
        else:  # H1: p7 is a reflected drive inertia of joints 2 and 3; gravity uses p5, p6
            m22x, m33x, ga, gb = p[6], p[6], p[4], p[5]
        return _Coeffs(p[0], p[1], p[2], p[3], m22x, m33x, g * ga, g * gb,
                       (p[7], p[8], p[9]), (p[10], p[11], p[12]),
                       p[1] + p[2], 2.0 * p[3], p[2] + m33x)


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _mass_entries(c: _Coeffs, c2: float, c23: float, c3: float) -> tuple[float, float, float, float]:
    """M11, M22, M23 (= M32), M33 from cos q2, cos(q2 + q3), cos q3; every other entry is zero."""
    m11 = c.i1 + c.i2 * c2 * c2 + c.i3 * c23 * c23 + c.i4x2 * c2 * c23
    m22 = c.i23 + c.i4x2 * c3 + c.m22x
    m23 = c.i3 + c.i4 * c3
    return m11, m22, m23, c.m33


def _mass_at(c: _Coeffs, q: Sequence[float]) -> tuple[float, float, float, float]:
    q2, q3 = q[1], q[2]
    return _mass_entries(c, math.cos(q2), math.cos(q2 + q3), math.cos(q3))


def _bias(c: _Coeffs, q2: float, q3: float, c2: float, c23: float,
          v1: float, v2: float, v3: float) -> tuple[float, float, float]:
    """C(q, q') q' + F(q') + G(q) (paper-model.md 1.3), given cos q2 and cos(q2 + q3)."""
    s3 = math.sin(q3)
    s23 = math.sin(q2 + q3)
    t2 = 2.0 * q2
    a = c.i2 * math.sin(t2) + c.i3 * math.sin(t2 + 2.0 * q3) + c.i4x2 * math.sin(t2 + q3)
    b = (c.i3 * c23 + c.i4 * c2) * s23
    p4s3 = c.i4 * s3
    visc, coul = c.visc, c.coul
    # sgn(v) written out: this runs 40 times per simulated 10 ms
    f1 = visc[0] * v1 + coul[0] * (1.0 if v1 > 0.0 else (-1.0 if v1 < 0.0 else 0.0))
    f2 = visc[1] * v2 + coul[1] * (1.0 if v2 > 0.0 else (-1.0 if v2 < 0.0 else 0.0))
    f3 = visc[2] * v3 + coul[2] * (1.0 if v3 > 0.0 else (-1.0 if v3 < 0.0 else 0.0))
    g3 = c.ggb * c23
    return (-v1 * (a * v2 + 2.0 * b * v3) + f1,
            0.5 * a * v1 * v1 - p4s3 * (2.0 * v2 * v3 + v3 * v3) + f2 + (c.gga * c2 + g3),
            b * v1 * v1 + p4s3 * v2 * v2 + f3 + g3)


def _solve(m: tuple[float, float, float, float], r1: float, r2: float, r3: float) -> tuple[float, float, float]:
    """M^-1 r using the block structure of M (joint 1 decoupled, a 2x2 block for joints 2-3)."""
    m11, m22, m23, m33 = m
    det = m22 * m33 - m23 * m23
    return r1 / m11, (m33 * r2 - m23 * r3) / det, (m22 * r3 - m23 * r2) / det


def _accel(c: _Coeffs, q2: float, q3: float, v1: float, v2: float, v3: float,
           w1: float, w2: float, w3: float, t1: float, t2: float, t3: float) -> tuple[float, float, float]:
    """q'' = M^-1 (w - bias - t) on floats: the one hot path of the model (RK4 calls it 4 times a
    step).  t = 0.0 when there is no disturbance (x - 0.0 is x to the bit)."""
    c2 = math.cos(q2)
    c23 = math.cos(q2 + q3)
    b1, b2, b3 = _bias(c, q2, q3, c2, c23, v1, v2, v3)
    return _solve(_mass_entries(c, c2, c23, math.cos(q3)), w1 - b1 - t1, w2 - b2 - t2, w3 - b3 - t3)


def accel(params: PlantParams, q: Sequence[float], qd: Sequence[float], u: Sequence[float],
          tau_d: Sequence[float] | None = None) -> tuple[float, float, float]:
    """Forward dynamics q'' = M^-1 (u - C q' - F - G - tau_d) as a float tuple (the fast path)."""
    t1, t2, t3 = (0.0, 0.0, 0.0) if tau_d is None else tau_d
    return _accel(params.coefficients, q[1], q[2], qd[0], qd[1], qd[2], u[0], u[1], u[2], t1, t2, t3)


def forward_dynamics(params: PlantParams, q: Sequence[float], qd: Sequence[float], u: Sequence[float],
                     tau_d: Sequence[float] | None = None) -> np.ndarray:
    """q'' [rad/s^2] for state (q, q') under drive command u and disturbance tau_d."""
    return np.array(accel(params, q, qd, u, tau_d))


def mass_matrix(params: PlantParams, q: Sequence[float]) -> np.ndarray:
    """M(q), 3x3, symmetric positive definite for the nominal parameters under H2 and H1."""
    m11, m22, m23, m33 = _mass_at(params.coefficients, q)
    return np.array([[m11, 0.0, 0.0], [0.0, m22, m23], [0.0, m23, m33]])


def mass_times(params: PlantParams, q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """M(q) v as a float tuple."""
    m11, m22, m23, m33 = _mass_at(params.coefficients, q)
    return m11 * v[0], m22 * v[1] + m23 * v[2], m23 * v[1] + m33 * v[2]


def inverse_mass_times(params: PlantParams, q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """M(q)^-1 v as a float tuple."""
    return _solve(_mass_at(params.coefficients, q), v[0], v[1], v[2])


def coriolis_matrix(params: PlantParams, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
    """C(q, q') from the Christoffel symbols of M, so that M' - 2C is skew-symmetric."""
    c = params.coefficients
    q2, q3 = q[1], q[2]
    v1, v2, v3 = qd[0], qd[1], qd[2]
    a = c.i2 * math.sin(2 * q2) + c.i3 * math.sin(2 * q2 + 2 * q3) + 2 * c.i4 * math.sin(2 * q2 + q3)
    b = (c.i3 * math.cos(q2 + q3) + c.i4 * math.cos(q2)) * math.sin(q2 + q3)
    p4s3 = c.i4 * math.sin(q3)
    return np.array([
        [-0.5 * a * v2 - b * v3, -0.5 * a * v1, -b * v1],
        [0.5 * a * v1, -p4s3 * v3, -p4s3 * (v2 + v3)],
        [b * v1, p4s3 * v2, 0.0],
    ])


def friction(params: PlantParams, qd: Sequence[float]) -> np.ndarray:
    """F(q') = viscous q' + Coulomb sgn(q')."""
    c = params.coefficients
    return np.array([c.visc[j] * qd[j] + c.coul[j] * _sgn(qd[j]) for j in range(3)])


def gravity(params: PlantParams, q: Sequence[float]) -> np.ndarray:
    """G(q), the gradient of :func:`potential_energy`."""
    c = params.coefficients
    c23 = math.cos(q[1] + q[2])
    return np.array([0.0, c.gga * math.cos(q[1]) + c.ggb * c23, c.ggb * c23])


def bias_forces(params: PlantParams, q: Sequence[float], qd: Sequence[float]) -> tuple[float, float, float]:
    """C(q, q') q' + F(q') + G(q) as a float tuple."""
    q2, q3 = q[1], q[2]
    return _bias(params.coefficients, q2, q3, math.cos(q2), math.cos(q2 + q3), qd[0], qd[1], qd[2])


def kinetic_energy(params: PlantParams, q: Sequence[float], qd: Sequence[float]) -> float:
    """1/2 q'^T M(q) q' in the model's units (u-scale times rad)."""
    mv = mass_times(params, q, qd)
    return 0.5 * (qd[0] * mv[0] + qd[1] * mv[1] + qd[2] * mv[2])


def potential_energy(params: PlantParams, q: Sequence[float]) -> float:
    """P(q) with G = dP/dq (zero when links 2 and 3 are horizontal)."""
    c = params.coefficients
    return c.gga * math.sin(q[1]) + c.ggb * math.sin(q[1] + q[2])


def euler_step(params: PlantParams, q: Sequence[float], qd: Sequence[float], u: Sequence[float], h: float,
               tau_d: Sequence[float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One step of the article's discrete model (eq. 4), the forward rectangular rule:

        z1(k+1) = z1(k) + h z2(k)
        z2(k+1) = z2(k) - h M^-1(z1) [C(z1, z2) z2 + F(z2) + G(z1) + tau_d - u]
    """
    a = accel(params, q, qd, u, tau_d)
    q_next = np.array([q[j] + h * qd[j] for j in range(3)])
    qd_next = np.array([qd[j] + h * a[j] for j in range(3)])
    return q_next, qd_next


def rk4_step(params: PlantParams, q: Sequence[float], qd: Sequence[float], u: Sequence[float], h: float,
             substeps: int = 10, tau_d: Sequence[float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate over ``h`` seconds with ``substeps`` classic RK4 steps, u held constant (zero-order hold).

    More accurate than :func:`euler_step` by design: the controller must never be tested against
    its own exact model.  The fastest mode of M^-1 F has a time constant of about 4.5 ms, so keep
    h / substeps at or below about 2 ms.
    """
    if substeps < 1:
        raise ValueError("substeps must be at least 1")
    x = (float(q[0]), float(q[1]), float(q[2]), float(qd[0]), float(qd[1]), float(qd[2]))
    w = (float(u[0]), float(u[1]), float(u[2]))
    t = (0.0, 0.0, 0.0) if tau_d is None else (float(tau_d[0]), float(tau_d[1]), float(tau_d[2]))
    c = params.coefficients
    dt = h / substeps
    for _ in range(substeps):
        x = _rk4(c, x, w, t, dt)
    return np.array(x[:3]), np.array(x[3:])


def rk4_floats(params: PlantParams, x: tuple[float, float, float, float, float, float],
               u: tuple[float, float, float], dt: float) -> tuple[float, float, float, float, float, float]:
    """One classic RK4 step of ``dt`` seconds on the state x = (q1, q2, q3, q'1, q'2, q'3) as
    floats, u [-] held, no disturbance: the same numbers as ``rk4_step(..., dt, substeps=1)``
    without the arrays (the simulated arm calls it ten times per simulated 10 ms)."""
    return _rk4(params.coefficients, x, u, (0.0, 0.0, 0.0), dt)


def _rk4(c: _Coeffs, x: tuple[float, ...], w: tuple[float, float, float], t: tuple[float, float, float],
         dt: float) -> tuple[float, float, float, float, float, float]:
    q1, q2, q3, v1, v2, v3 = x
    w1, w2, w3 = w
    t1, t2, t3 = t
    hd = 0.5 * dt
    a1, a2, a3 = _accel(c, q2, q3, v1, v2, v3, w1, w2, w3, t1, t2, t3)
    k21, k22, k23 = v1 + hd * a1, v2 + hd * a2, v3 + hd * a3
    b1, b2, b3 = _accel(c, q2 + hd * v2, q3 + hd * v3, k21, k22, k23, w1, w2, w3, t1, t2, t3)
    k31, k32, k33 = v1 + hd * b1, v2 + hd * b2, v3 + hd * b3
    c1, c2, c3 = _accel(c, q2 + hd * k22, q3 + hd * k23, k31, k32, k33, w1, w2, w3, t1, t2, t3)
    k41, k42, k43 = v1 + dt * c1, v2 + dt * c2, v3 + dt * c3
    d1, d2, d3 = _accel(c, q2 + dt * k32, q3 + dt * k33, k41, k42, k43, w1, w2, w3, t1, t2, t3)
    s = dt / 6.0
    return (q1 + s * (v1 + 2 * k21 + 2 * k31 + k41),
            q2 + s * (v2 + 2 * k22 + 2 * k32 + k42),
            q3 + s * (v3 + 2 * k23 + 2 * k33 + k43),
            v1 + s * (a1 + 2 * b1 + 2 * c1 + d1),
            v2 + s * (a2 + 2 * b2 + 2 * c2 + d2),
            v3 + s * (a3 + 2 * b3 + 2 * c3 + d3))
