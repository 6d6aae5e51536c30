"""Kinematics of point C (the gripper tip) for the three driven joints (paper-model.md 1.6).

    r   = d1 + l2 cos q2 + l3 cos(q2 + q3)
    x_C = r cos q1,   y_C = r sin q1,   z_C = l1 + l2 sin q2 + l3 sin(q2 + q3)

Lengths in metres, angles in radians.  :func:`forward` is vectorised over leading axes.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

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
    rho = horizontal - g.d1_m
    zeta = z - g.l1_m
    d = (rho * rho + zeta * zeta - g.l2_m ** 2 - g.l3_m ** 2) / (2.0 * g.l2_m * g.l3_m)
    if d > 1.0 + 1e-12 or d < -1.0 - 1e-12:
        dist = math.hypot(rho, zeta)
        raise UnreachableError(
            f"point ({x:.4f}, {y:.4f}, {z:.4f}) m is {dist:.4f} m from the shoulder pivot; "
            f"reachable is {abs(g.l2_m - g.l3_m):.4f} to {g.l2_m + g.l3_m:.4f} m")
    d = min(1.0, max(-1.0, d))
    q1 = math.atan2(y, x)
    q3 = -math.acos(d)
    q2 = math.atan2(zeta, rho) - math.atan2(g.l3_m * math.sin(q3), g.l2_m + g.l3_m * math.cos(q3))
    return np.array([q1, q2, q3])


def jacobian(geometry: Geometry, q: Sequence[float]) -> np.ndarray:
    """d(x_C, y_C, z_C)/dq, 3x3 [m/rad]; singular when sin q3 = 0 or r = 0."""
    q1, q2, q3 = (float(v) for v in q)
    g = geometry
    r = g.d1_m + g.l2_m * math.cos(q2) + g.l3_m * math.cos(q2 + q3)
    dr2 = -g.l2_m * math.sin(q2) - g.l3_m * math.sin(q2 + q3)
    dr3 = -g.l3_m * math.sin(q2 + q3)
    dz2 = g.l2_m * math.cos(q2) + g.l3_m * math.cos(q2 + q3)
    dz3 = g.l3_m * math.cos(q2 + q3)
    c1, s1 = math.cos(q1), math.sin(q1)
    return np.array([
        [-r * s1, dr2 * c1, dr3 * c1],
        [r * c1, dr2 * s1, dr3 * s1],
        [0.0, dz2, dz3],
    ])


def singularity_margin(geometry: Geometry, q: np.ndarray | Sequence[float]) -> np.ndarray:
    """A dimensionless distance from singular poses, vectorised over (..., 3).

    The smaller of |sin q3| (elbow stretched or folded) and r / l2 (point C over the base axis,
    where q1 is undefined).  Zero at a singularity.
    """
    q = np.asarray(q, dtype=float)
    r = geometry.d1_m + geometry.l2_m * np.cos(q[..., 1]) + geometry.l3_m * np.cos(q[..., 1] + q[..., 2])
    return np.minimum(np.abs(np.sin(q[..., 2])), np.abs(r) / geometry.l2_m)
