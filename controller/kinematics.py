"""Kinematics of point C (the gripper tip) for the three driven joints (paper-model.md 1.6).

    r   = d1 + l2 cos q2 + l3 cos(q2 + q3)
    x_C = r cos q1,   y_C = r sin q1,   z_C = l1 + l2 sin q2 + l3 sin(q2 + q3)

Lengths in metres, angles in radians.  :func:`forward` is vectorised over leading axes;
:func:`inverse_many` and :func:`jacobian_many` are the vectorised forms of :func:`inverse` and
:func:`jacobian` (trajectory validation), which stay scalar for the per-cycle sampling (math on
floats is several times faster than numpy on a single pose).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from controller.arm import Geometry


class UnreachableError(ValueError):
    """A Cartesian point lies outside the arm's workspace (or on the base axis)."""


def forward(geometry: Geometry, q: np.ndarray | Sequence[float]) -> np.ndarray:
    """Position of C [m] for joint angles ``q`` of shape (..., 3); returns shape (..., 3)."""
    q = np.asarray(q, dtype=float)
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    r = geometry.d1_m + geometry.l2_m * np.cos(q2) + geometry.l3_m * np.cos(q2 + q3)
    z = geometry.l1_m + geometry.l2_m * np.sin(q2) + geometry.l3_m * np.sin(q2 + q3)
    return np.stack([r * np.cos(q1), r * np.sin(q1), z], axis=-1)


def inverse(geometry: Geometry, point_m: Sequence[float]) -> np.ndarray:
    """Joint angles [rad] placing C at ``point_m`` = (x, y, z), elbow-up branch (q3 <= 0).

    Raises:
        UnreachableError: the point is farther than l2 + l3 or nearer than |l2 - l3| from the
            shoulder pivot, or on the base axis where q1 is undefined.
    """
    x, y, z = (float(v) for v in point_m)
    if not all(math.isfinite(v) for v in (x, y, z)):
        raise UnreachableError(f"point {point_m!r} is not finite")
    horizontal = math.hypot(x, y)
    if horizontal < 1e-9:
        raise UnreachableError(f"point ({x:.4f}, {y:.4f}, {z:.4f}) m is on the base axis: q1 undefined")
    g = geometry
    rho, zeta, d = _elbow_cosine(g, horizontal, z)
    if d > 1.0 + 1e-12 or d < -1.0 - 1e-12:
        dist = math.hypot(rho, zeta)
        raise UnreachableError(
            f"point ({x:.4f}, {y:.4f}, {z:.4f}) m is {dist:.4f} m from the shoulder pivot; "
            f"reachable is {abs(g.l2_m - g.l3_m):.4f} to {g.l2_m + g.l3_m:.4f} m")
    q3 = -math.acos(min(1.0, max(-1.0, d)))
    q2 = _shoulder_angle(g, rho, zeta, q3, math.atan2, math.sin, math.cos)
    return np.array([math.atan2(y, x), q2, q3])


def _elbow_cosine(g: Geometry, horizontal: Any, z: Any) -> tuple[Any, Any, Any]:
    """rho, zeta (C relative to the shoulder pivot A) and cos q3 by the law of cosines: the
    elbow-up IK's first half, for one point (floats) or many (arrays) alike."""
    rho = horizontal - g.d1_m
    zeta = z - g.l1_m
    return rho, zeta, (rho * rho + zeta * zeta - g.l2_m ** 2 - g.l3_m ** 2) / (2.0 * g.l2_m * g.l3_m)


def _shoulder_angle(g: Geometry, rho: Any, zeta: Any, q3: Any, atan2: Callable[[Any, Any], Any],
                    sin: Callable[[Any], Any], cos: Callable[[Any], Any]) -> Any:
    """q2 of the elbow-up IK given q3, with math's or numpy's functions (written once)."""
    return atan2(zeta, rho) - atan2(g.l3_m * sin(q3), g.l2_m + g.l3_m * cos(q3))


def _jacobian_terms(g: Geometry, q1: Any, q2: Any, q3: Any, cos: Callable[[Any], Any],
                    sin: Callable[[Any], Any]) -> tuple[Any, ...]:
    """r, dr/dq2, dr/dq3, dz/dq2, dz/dq3, cos q1, sin q1: with math's cos/sin for one pose (the
    per-cycle path), numpy's for many (the same formulas, written once)."""
    return (g.d1_m + g.l2_m * cos(q2) + g.l3_m * cos(q2 + q3),
            -g.l2_m * sin(q2) - g.l3_m * sin(q2 + q3),
            -g.l3_m * sin(q2 + q3),
            g.l2_m * cos(q2) + g.l3_m * cos(q2 + q3),
            g.l3_m * cos(q2 + q3),
            cos(q1), sin(q1))


def jacobian(geometry: Geometry, q: Sequence[float]) -> np.ndarray:
    """d(x_C, y_C, z_C)/dq, 3x3 [m/rad]; singular when sin q3 = 0 or r = 0."""
    q1, q2, q3 = (float(v) for v in q)
    r, dr2, dr3, dz2, dz3, c1, s1 = _jacobian_terms(geometry, q1, q2, q3, math.cos, math.sin)
    return np.array([
        [-r * s1, dr2 * c1, dr3 * c1],
        [r * c1, dr2 * s1, dr3 * s1],
        [0.0, dz2, dz3],
    ])


def inverse_many(geometry: Geometry, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`inverse` vectorised over points of shape (..., 3): the joint angles [rad] and a mask
    of the points :func:`inverse` accepts (the angles are NaN where the mask is False; call
    :func:`inverse` on such a point for the reason).  Same branch, formulas and tolerances."""
    p = np.asarray(points_m, dtype=float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    g = geometry
    horizontal = np.hypot(x, y)
    rho, zeta, d = _elbow_cosine(g, horizontal, z)
    ok = np.isfinite(p).all(axis=-1) & (horizontal >= 1e-9) & (d <= 1.0 + 1e-12) & (d >= -1.0 - 1e-12)
    d = np.where(ok, np.clip(d, -1.0, 1.0), np.nan)
    q3 = -np.arccos(d)
    q2 = _shoulder_angle(g, rho, zeta, q3, np.arctan2, np.sin, np.cos)
    q1 = np.where(ok, np.arctan2(y, x), np.nan)
    return np.stack([q1, q2, q3], axis=-1), ok


def jacobian_many(geometry: Geometry, q: np.ndarray) -> np.ndarray:
    """:func:`jacobian` vectorised over joint angles of shape (..., 3); returns shape (..., 3, 3)."""
    q = np.asarray(q, dtype=float)
    q1 = q[..., 0]
    r, dr2, dr3, dz2, dz3, c1, s1 = _jacobian_terms(geometry, q1, q[..., 1], q[..., 2], np.cos, np.sin)
    zero = np.zeros_like(q1)
    return np.stack([np.stack([-r * s1, dr2 * c1, dr3 * c1], axis=-1),
                     np.stack([r * c1, dr2 * s1, dr3 * s1], axis=-1),
                     np.stack([zero, dz2, dz3], axis=-1)], axis=-2)


def singularity_margin(geometry: Geometry, q: np.ndarray | Sequence[float]) -> np.ndarray:
    """A dimensionless distance from singular poses, vectorised over (..., 3).

    The smaller of |sin q3| (elbow stretched or folded) and r / l2 (point C over the base axis,
    where q1 is undefined).  Zero at a singularity.
    """
    q = np.asarray(q, dtype=float)
    r = geometry.d1_m + geometry.l2_m * np.cos(q[..., 1]) + geometry.l3_m * np.cos(q[..., 1] + q[..., 2])
    return np.minimum(np.abs(np.sin(q[..., 2])), np.abs(r) / geometry.l2_m)
