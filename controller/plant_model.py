"""Lagrange model of the three-joint Scorbot-ER 4pc (paper-model.md sections 1-2).

    M(q) q'' + C(q, q') q' + F(q') + G(q) + tau_d = u

This one module is the plant for the loopback driver and the device emulators (integrated with
:func:`rk4_step`) *and* the predictive model of the DHP controller (evaluated with the nominal
parameters, stepped with the Euler rule :func:`euler_step` of the article's eq. 4).  There is no
second copy anywhere.

Units: q [rad], q' [rad/s], q'' [rad/s^2], u and tau_d in the normalised drive scale [-]
(paper-model.md 1.5: +-1 is about +-10 V at the DAC).  ``p`` holds identified lumped
coefficients, not masses and lengths.

The hot paths (the model terms, forward dynamics and the RK4 loop) are numba kernels compiled at
import (controller/jit.py): the same Python source, on a float64 coefficient array; the public
functions accept any length-3 sequence and return float tuples or ``numpy.ndarray`` where that is
the natural type.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from controller.jit import kernel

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
    def coefficients(self) -> "Coefficients":
        """The parameters mapped to their roles (cached per instance)."""
        c = self.__dict__.get("_coeffs")
        if c is None:
            c = Coefficients.of(self)
            object.__setattr__(self, "_coeffs", c)
        return c

    @property
    def coefficient_array(self) -> np.ndarray:
        """:attr:`coefficients` as the float64 array the compiled kernels take (cached; treat it as
        read-only: numba types a read-only array differently, so the flag is not set)."""
        a = self.__dict__.get("_coeff_array")
        if a is None:
            a = self.coefficients.coefficient_array
            object.__setattr__(self, "_coeff_array", a)
        return a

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
class Coefficients:
    """The model's terms by role: inertia (i1..i4, m22x, m33x, and i5, i6 for an offset shoulder),
    gravity (ga, gb times g), friction, and the drive gain that turns u into joint torque.

        M11 = i1 + i2 cos^2 q2 + i3 cos^2(q2+q3) + 2 i4 cos q2 cos(q2+q3) + i5 cos q2 + i6 cos(q2+q3)
        M22 = i2 + i3 + 2 i4 cos q3 + m22x,  M23 = i3 + i4 cos q3,  M33 = i3 + m33x
        G2 = gga cos q2 + ggb cos(q2+q3),  G3 = ggb cos(q2+q3)
        M q'' + C q' + G = gain * (u - F(q') - tau_d)            (per joint)

    For the article's lumped parameters (:class:`PlantParams`, H2 or H1) everything is in the u
    scale: i5 = i6 = 0 and gain = 1.  A rigid-body arm (controller/rigid_body.py) gives the
    inertia in kg m^2 and gravity in N m; ``gain`` [N m per unit u] is then its drive, and the
    friction stays in the u scale (it is the drive's: back-EMF and gearbox).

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
    i5: float = 0.0
    i6: float = 0.0
    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @staticmethod
    def of(params: "PlantParams") -> "Coefficients":
        p = params.p
        g = params.g_m_s2
        if params.variant == "H2":
            m22x, m33x, ga, gb = p[4], 0.0, p[5], p[6]
        else:  # H1: p7 is a reflected drive inertia of joints 2 and 3; gravity uses p5, p6
            m22x, m33x, ga, gb = p[6], p[6], p[4], p[5]
        return Coefficients.build(p[0], p[1], p[2], p[3], m22x, m33x, g * ga, g * gb,
                                  (p[7], p[8], p[9]), (p[10], p[11], p[12]))

    @staticmethod
    def build(i1: float, i2: float, i3: float, i4: float, m22x: float, m33x: float, gga: float, ggb: float,
              visc: tuple[float, float, float], coul: tuple[float, float, float], i5: float = 0.0,
              i6: float = 0.0, gain: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> "Coefficients":
        """The terms with the derived sums filled in.

        Raises:
            ValueError: a value is not finite, or a gain is not positive.
        """
        values = (i1, i2, i3, i4, m22x, m33x, gga, ggb, *visc, *coul, i5, i6, *gain)
        if len(visc) != 3 or len(coul) != 3 or len(gain) != 3 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"plant coefficients must be finite, three per joint for friction and gain, got {values}")
        if min(gain) <= 0.0:
            raise ValueError(f"the drive gain must be positive on every joint, got {gain}")
        return Coefficients(i1, i2, i3, i4, m22x, m33x, gga, ggb, tuple(visc), tuple(coul),  # type: ignore[arg-type]
                            i2 + i3, 2.0 * i4, i3 + m33x, i5, i6, tuple(gain))  # type: ignore[arg-type]

    @property
    def coefficients(self) -> "Coefficients":
        """Itself: every model function takes a :class:`PlantParams` or its coefficients."""
        return self

    @property
    def coefficient_array(self) -> np.ndarray:
        """The float64 array the compiled kernels take (built on each call: cache it, as
        :attr:`PlantParams.coefficient_array` and the simulated arm do)."""
        return np.array((self.i1, self.i2, self.i3, self.i4, self.m22x, self.m33x, self.gga, self.ggb,
                         *self.visc, *self.coul, self.i23, self.i4x2, self.m33, self.i5, self.i6, *self.gain),
                        dtype=np.float64)


class Plant(Protocol):
    """What the model functions need: the terms and their kernel array (:class:`PlantParams`,
    :class:`Coefficients`, ``controller.rigid_body.RigidBodyPlant``)."""

    @property
    def coefficients(self) -> Coefficients: ...

    @property
    def coefficient_array(self) -> np.ndarray: ...


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


# --------------------------------------------------------------------------- compiled hot path
# The coefficient array (PlantParams.coefficient_array) holds _Coeffs in this order:
_C_I1, _C_I2, _C_I3, _C_I4, _C_M22X, _C_M33X, _C_GGA, _C_GGB = range(8)
_C_VISC, _C_COUL = 8, 11            # three entries each
_C_I23, _C_I4X2, _C_M33, _C_I5, _C_I6 = 14, 15, 16, 17, 18
_C_GAIN = 19                        # three entries
N_COEFFICIENTS = 22


@kernel("UniTuple(float64, 4)(float64[::1], float64, float64, float64)")
def _mass_entries(c: np.ndarray, c2: float, c23: float, c3: float) -> tuple[float, float, float, float]:
    """M11, M22, M23 (= M32), M33 from cos q2, cos(q2 + q3), cos q3; every other entry is zero."""
    m11 = c[_C_I1] + c[_C_I2] * c2 * c2 + c[_C_I3] * c23 * c23 + c[_C_I4X2] * c2 * c23
    if c[_C_I5] != 0.0 or c[_C_I6] != 0.0:     # an offset shoulder (rigid-body plants only)
        m11 += c[_C_I5] * c2 + c[_C_I6] * c23
    m22 = c[_C_I23] + c[_C_I4X2] * c3 + c[_C_M22X]
    m23 = c[_C_I3] + c[_C_I4] * c3
    return m11, m22, m23, c[_C_M33]


@kernel("UniTuple(float64, 4)(float64[::1], float64, float64)")
def _mass_at(c: np.ndarray, q2: float, q3: float) -> tuple[float, float, float, float]:
    return _mass_entries(c, math.cos(q2), math.cos(q2 + q3), math.cos(q3))


@kernel("UniTuple(float64, 3)(float64[::1], float64, float64, float64, float64, float64, float64, float64)")
def _coriolis_gravity(c: np.ndarray, q2: float, q3: float, c2: float, c23: float,
                      v1: float, v2: float, v3: float) -> tuple[float, float, float]:
    """C(q, q') q' + G(q) (paper-model.md 1.3), given cos q2 and cos(q2 + q3)."""
    s3 = math.sin(q3)
    s23 = math.sin(q2 + q3)
    t2 = 2.0 * q2
    i3, i4 = c[_C_I3], c[_C_I4]
    a = c[_C_I2] * math.sin(t2) + i3 * math.sin(t2 + 2.0 * q3) + c[_C_I4X2] * math.sin(t2 + q3)
    b = (i3 * c23 + i4 * c2) * s23
    if c[_C_I5] != 0.0 or c[_C_I6] != 0.0:     # -dM11/dq2 and -dM11/dq3 / 2 of the offset terms
        a += c[_C_I5] * math.sin(q2) + c[_C_I6] * s23
        b += 0.5 * c[_C_I6] * s23
    p4s3 = i4 * s3
    g3 = c[_C_GGB] * c23
    return (-v1 * (a * v2 + 2.0 * b * v3),
            0.5 * a * v1 * v1 - p4s3 * (2.0 * v2 * v3 + v3 * v3) + (c[_C_GGA] * c2 + g3),
            b * v1 * v1 + p4s3 * v2 * v2 + g3)


@kernel("UniTuple(float64, 3)(float64[::1], float64, float64, float64)")
def _friction(c: np.ndarray, v1: float, v2: float, v3: float) -> tuple[float, float, float]:
    """F(q'): viscous plus Coulomb, in the u scale."""
    return (c[_C_VISC] * v1 + c[_C_COUL] * (1.0 if v1 > 0.0 else (-1.0 if v1 < 0.0 else 0.0)),
            c[_C_VISC + 1] * v2 + c[_C_COUL + 1] * (1.0 if v2 > 0.0 else (-1.0 if v2 < 0.0 else 0.0)),
            c[_C_VISC + 2] * v3 + c[_C_COUL + 2] * (1.0 if v3 > 0.0 else (-1.0 if v3 < 0.0 else 0.0)))


@kernel("UniTuple(float64, 3)(float64[::1], float64, float64, float64, float64, float64, float64, float64)")
def _bias(c: np.ndarray, q2: float, q3: float, c2: float, c23: float,
          v1: float, v2: float, v3: float) -> tuple[float, float, float]:
    """C(q, q') q' + F(q') + G(q) of a model in the u scale (gain 1: the controllers' models)."""
    n1, n2, n3 = _coriolis_gravity(c, q2, q3, c2, c23, v1, v2, v3)
    f1, f2, f3 = _friction(c, v1, v2, v3)
    return n1 + f1, n2 + f2, n3 + f3


@kernel("UniTuple(float64, 3)(UniTuple(float64, 4), float64, float64, float64)")
def _solve(m: tuple[float, float, float, float], r1: float, r2: float, r3: float) -> tuple[float, float, float]:
    """M^-1 r using the block structure of M (joint 1 decoupled, a 2x2 block for joints 2-3)."""
    m11, m22, m23, m33 = m
    det = m22 * m33 - m23 * m23
    return r1 / m11, (m33 * r2 - m23 * r3) / det, (m22 * r3 - m23 * r2) / det


@kernel("UniTuple(float64, 3)(float64[::1], float64, float64, float64, float64, float64, "
        "float64, float64, float64, float64, float64, float64)")
def _accel(c: np.ndarray, q2: float, q3: float, v1: float, v2: float, v3: float,
           w1: float, w2: float, w3: float, t1: float, t2: float, t3: float) -> tuple[float, float, float]:
    """q'' = M^-1 (gain (w - F - t) - C q' - G): the one hot path of the model (RK4 calls it 4
    times a step).  t = 0.0 when there is no disturbance; gain = 1 in the u scale."""
    c2 = math.cos(q2)
    c23 = math.cos(q2 + q3)
    n1, n2, n3 = _coriolis_gravity(c, q2, q3, c2, c23, v1, v2, v3)
    f1, f2, f3 = _friction(c, v1, v2, v3)
    return _solve(_mass_entries(c, c2, c23, math.cos(q3)), c[_C_GAIN] * (w1 - f1 - t1) - n1,
                  c[_C_GAIN + 1] * (w2 - f2 - t2) - n2, c[_C_GAIN + 2] * (w3 - f3 - t3) - n3)


@kernel("UniTuple(float64, 3)(float64[::1], float64, float64, float64, float64, float64)")
def _inverse_mass_bias(c: np.ndarray, q2: float, q3: float, v1: float, v2: float, v3: float
                       ) -> tuple[float, float, float]:
    """M^-1 (C q' + F + G): the controllers' Y^_f / h."""
    c2 = math.cos(q2)
    c23 = math.cos(q2 + q3)
    b1, b2, b3 = _bias(c, q2, q3, c2, c23, v1, v2, v3)
    return _solve(_mass_entries(c, c2, c23, math.cos(q3)), b1, b2, b3)


@kernel("int64(float64[::1], float64[::1], float64[::1], float64[::1], float64, int64, float64[::1], "
        "float64[::1], float64[::1])")
def _rk4_run(c: np.ndarray, x: np.ndarray, w: np.ndarray, t: np.ndarray, dt: float, n: int,
             lo: np.ndarray, hi: np.ndarray, out: np.ndarray) -> int:
    """Up to ``n`` classic RK4 steps of ``dt`` from state x = (q1, q2, q3, q'1, q'2, q'3), drive
    w and disturbance t held.  Stops after the first step that leaves the open box lo < q < hi
    (an end stop: the caller constrains that step).  ``out[:6]`` is the state before the last
    step taken, ``out[6:]`` the state after it.  Returns the steps taken, negated if the last
    one left the box."""
    q1, q2, q3, v1, v2, v3 = x[0], x[1], x[2], x[3], x[4], x[5]
    w1, w2, w3 = w[0], w[1], w[2]
    t1, t2, t3 = t[0], t[1], t[2]
    hd = 0.5 * dt
    s = dt / 6.0
    taken = 0
    outside = False
    for _ in range(n):
        out[0], out[1], out[2], out[3], out[4], out[5] = q1, q2, q3, v1, v2, v3
        a1, a2, a3 = _accel(c, q2, q3, v1, v2, v3, w1, w2, w3, t1, t2, t3)
        k21, k22, k23 = v1 + hd * a1, v2 + hd * a2, v3 + hd * a3
        b1, b2, b3 = _accel(c, q2 + hd * v2, q3 + hd * v3, k21, k22, k23, w1, w2, w3, t1, t2, t3)
        k31, k32, k33 = v1 + hd * b1, v2 + hd * b2, v3 + hd * b3
        c1, c2, c3 = _accel(c, q2 + hd * k22, q3 + hd * k23, k31, k32, k33, w1, w2, w3, t1, t2, t3)
        k41, k42, k43 = v1 + dt * c1, v2 + dt * c2, v3 + dt * c3
        d1, d2, d3 = _accel(c, q2 + dt * k32, q3 + dt * k33, k41, k42, k43, w1, w2, w3, t1, t2, t3)
        q1, q2, q3, v1, v2, v3 = (q1 + s * (v1 + 2 * k21 + 2 * k31 + k41),
                                  q2 + s * (v2 + 2 * k22 + 2 * k32 + k42),
                                  q3 + s * (v3 + 2 * k23 + 2 * k33 + k43),
                                  v1 + s * (a1 + 2 * b1 + 2 * c1 + d1),
                                  v2 + s * (a2 + 2 * b2 + 2 * c2 + d2),
                                  v3 + s * (a3 + 2 * b3 + 2 * c3 + d3))
        taken += 1
        if not (lo[0] < q1 < hi[0] and lo[1] < q2 < hi[1] and lo[2] < q3 < hi[2]):
            outside = True
            break
    out[6], out[7], out[8], out[9], out[10], out[11] = q1, q2, q3, v1, v2, v3
    return -taken if outside else taken


_NO_BOX_LO = np.full(3, -np.inf)
_NO_BOX_HI = np.full(3, np.inf)


def rk4_run(params: Plant, x: np.ndarray, u: np.ndarray, dt: float, n: int,
            lo: np.ndarray = _NO_BOX_LO, hi: np.ndarray = _NO_BOX_HI,
            tau_d: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """Up to ``n`` RK4 steps of ``dt`` [s] from x = (q [rad], q' [rad/s]) with u [-] (and tau_d)
    held, stopping after the first step that leaves lo < q < hi (the simulated arm's end stops).

    Returns (steps taken, negated if the last step left the box; a (12,) array: the state before
    the last step, then after it).

    Raises:
        ValueError: n < 1, or x is not of shape (6,) or u, lo, hi, tau_d not of shape (3,) (the compiled
            kernel does not check bounds, so the shapes are checked here).
        TypeError: an array is not contiguous float64 (numba finds no matching signature).
    """
    if n < 1:
        raise ValueError(f"rk4_run needs at least one step, got n = {n}")
    t = _ZERO3_ARRAY if tau_d is None else tau_d
    if x.shape != (6,) or u.shape != (3,) or lo.shape != (3,) or hi.shape != (3,) or t.shape != (3,):
        raise ValueError(f"rk4_run needs x of shape (6,) and u, lo, hi, tau_d of shape (3,), got "
                         f"{x.shape}, {u.shape}, {lo.shape}, {hi.shape}, {t.shape}")
    out = np.empty(12)
    taken = _rk4_run(params.coefficient_array, x, u, t, dt, n, lo, hi, out)
    return taken, out


_ZERO3_ARRAY = np.zeros(3)


def accel(params: Plant, q: Sequence[float], qd: Sequence[float], u: Sequence[float],
          tau_d: Sequence[float] | None = None) -> tuple[float, float, float]:
    """Forward dynamics q'' = M^-1 (u - C q' - F - G - tau_d) as a float tuple (the fast path)."""
    t1, t2, t3 = (0.0, 0.0, 0.0) if tau_d is None else tau_d
    return _accel(params.coefficient_array, float(q[1]), float(q[2]), float(qd[0]), float(qd[1]), float(qd[2]),
                  float(u[0]), float(u[1]), float(u[2]), float(t1), float(t2), float(t3))


def forward_dynamics(params: Plant, q: Sequence[float], qd: Sequence[float], u: Sequence[float],
                     tau_d: Sequence[float] | None = None) -> np.ndarray:
    """q'' [rad/s^2] for state (q, q') under drive command u and disturbance tau_d."""
    return np.array(accel(params, q, qd, u, tau_d))


def mass_matrix(params: Plant, q: Sequence[float]) -> np.ndarray:
    """M(q), 3x3, symmetric positive definite for the nominal parameters under H2 and H1."""
    m11, m22, m23, m33 = _mass_at(params.coefficient_array, float(q[1]), float(q[2]))
    return np.array([[m11, 0.0, 0.0], [0.0, m22, m23], [0.0, m23, m33]])


def mass_times(params: Plant, q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """M(q) v as a float tuple."""
    m11, m22, m23, m33 = _mass_at(params.coefficient_array, float(q[1]), float(q[2]))
    return m11 * v[0], m22 * v[1] + m23 * v[2], m23 * v[1] + m33 * v[2]


def inverse_mass_times(params: Plant, q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """M(q)^-1 v as a float tuple."""
    return _solve(_mass_at(params.coefficient_array, float(q[1]), float(q[2])), float(v[0]), float(v[1]), float(v[2]))


def inverse_mass_bias(params: Plant, q: Sequence[float], qd: Sequence[float]) -> tuple[float, float, float]:
    """M(q)^-1 (C(q, q') q' + F(q') + G(q)) as a float tuple (the controllers' Y^_f / h; a model
    in the u scale: gain 1)."""
    return _inverse_mass_bias(params.coefficient_array, float(q[1]), float(q[2]),
                              float(qd[0]), float(qd[1]), float(qd[2]))


def coriolis_matrix(params: Plant, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
    """C(q, q') from the Christoffel symbols of M, so that M' - 2C is skew-symmetric."""
    c = params.coefficients
    q2, q3 = q[1], q[2]
    v1, v2, v3 = qd[0], qd[1], qd[2]
    a = (c.i2 * math.sin(2 * q2) + c.i3 * math.sin(2 * q2 + 2 * q3) + 2 * c.i4 * math.sin(2 * q2 + q3)
         + c.i5 * math.sin(q2) + c.i6 * math.sin(q2 + q3))
    b = (c.i3 * math.cos(q2 + q3) + c.i4 * math.cos(q2) + 0.5 * c.i6) * math.sin(q2 + q3)
    p4s3 = c.i4 * math.sin(q3)
    return np.array([
        [-0.5 * a * v2 - b * v3, -0.5 * a * v1, -b * v1],
        [0.5 * a * v1, -p4s3 * v3, -p4s3 * (v2 + v3)],
        [b * v1, p4s3 * v2, 0.0],
    ])


def friction(params: Plant, qd: Sequence[float]) -> np.ndarray:
    """F(q') = viscous q' + Coulomb sgn(q')."""
    c = params.coefficients
    return np.array([c.visc[j] * qd[j] + c.coul[j] * _sgn(qd[j]) for j in range(3)])


def gravity(params: Plant, q: Sequence[float]) -> np.ndarray:
    """G(q), the gradient of :func:`potential_energy`."""
    c = params.coefficients
    c23 = math.cos(q[1] + q[2])
    return np.array([0.0, c.gga * math.cos(q[1]) + c.ggb * c23, c.ggb * c23])


def bias_forces(params: Plant, q: Sequence[float], qd: Sequence[float]) -> tuple[float, float, float]:
    """C(q, q') q' + F(q') + G(q) as a float tuple (a model in the u scale: gain 1)."""
    q2, q3 = float(q[1]), float(q[2])
    return _bias(params.coefficient_array, q2, q3, math.cos(q2), math.cos(q2 + q3),
                 float(qd[0]), float(qd[1]), float(qd[2]))


def kinetic_energy(params: Plant, q: Sequence[float], qd: Sequence[float]) -> float:
    """1/2 q'^T M(q) q' in the model's units (u-scale times rad)."""
    mv = mass_times(params, q, qd)
    return 0.5 * (qd[0] * mv[0] + qd[1] * mv[1] + qd[2] * mv[2])


def potential_energy(params: Plant, q: Sequence[float]) -> float:
    """P(q) with G = dP/dq (zero when links 2 and 3 are horizontal)."""
    c = params.coefficients
    return c.gga * math.sin(q[1]) + c.ggb * math.sin(q[1] + q[2])


def euler_step(params: Plant, q: Sequence[float], qd: Sequence[float], u: Sequence[float], h: float,
               tau_d: Sequence[float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One step of the article's discrete model (eq. 4), the forward rectangular rule:

        z1(k+1) = z1(k) + h z2(k)
        z2(k+1) = z2(k) - h M^-1(z1) [C(z1, z2) z2 + F(z2) + G(z1) + tau_d - u]
    """
    a = accel(params, q, qd, u, tau_d)
    q_next = np.array([q[j] + h * qd[j] for j in range(3)])
    qd_next = np.array([qd[j] + h * a[j] for j in range(3)])
    return q_next, qd_next


def rk4_step(params: Plant, q: Sequence[float], qd: Sequence[float], u: Sequence[float], h: float,
             substeps: int = 10, tau_d: Sequence[float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate over ``h`` seconds with ``substeps`` classic RK4 steps, u held constant (zero-order hold).

    More accurate than :func:`euler_step` by design: the controller must never be tested against
    its own exact model.  The fastest mode of M^-1 F has a time constant of about 4.5 ms, so keep
    h / substeps at or below about 2 ms.
    """
    if substeps < 1:
        raise ValueError("substeps must be at least 1")
    x = np.array((q[0], q[1], q[2], qd[0], qd[1], qd[2]), dtype=np.float64)
    w = np.array((u[0], u[1], u[2]), dtype=np.float64)
    t = None if tau_d is None else np.array((tau_d[0], tau_d[1], tau_d[2]), dtype=np.float64)
    _, out = rk4_run(params, x, w, h / substeps, substeps, tau_d=t)
    return out[6:9], out[9:12]


def rk4_floats(params: Plant, x: tuple[float, float, float, float, float, float],
               u: tuple[float, float, float], dt: float) -> tuple[float, float, float, float, float, float]:
    """One classic RK4 step of ``dt`` seconds on the state x = (q1, q2, q3, q'1, q'2, q'3) as
    floats, u [-] held, no disturbance: the same numbers as ``rk4_step(..., dt, substeps=1)``."""
    _, out = rk4_run(params, np.array(x, dtype=np.float64), np.array(u, dtype=np.float64), dt, 1)
    return tuple(out[6:].tolist())  # type: ignore[return-value]


def _first_calls() -> None:
    """Call every kernel of this module once with valid inputs: the first call of a compiled
    function costs ~0.3 ms of numba dispatch set-up, which must happen at import, not in a cycle."""
    p = nominal_params()
    q, v = (0.0, 0.4, -0.9), (0.0, 0.0, 0.0)
    accel(p, q, v, v)
    bias_forces(p, q, v)
    inverse_mass_bias(p, q, v)
    inverse_mass_times(p, q, v)
    mass_matrix(p, q)
    rk4_run(p, np.zeros(6), np.zeros(3), 1e-3, 1)


_first_calls()
