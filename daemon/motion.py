"""Reference profiles the loop generates itself: braking, velocity ramps (homing), holds.

Each profile has ``duration_s`` and ``sample(t) -> (q_d, q'_d, q''_d)`` with t measured from the
profile's start [s], like :class:`controller.trajectory.Trajectory`, so the loop treats them the
same way.  After ``duration_s`` a profile rests where it ended.  Units: rad, rad/s, rad/s^2.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from controller.arm import JointLimits
from controller.base import Reference


class Profile(Protocol):
    """Anything the loop can follow: a trajectory or one of the profiles below."""

    @property
    def duration_s(self) -> float: ...

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...


def reference_at(profile: Profile, t: float) -> Reference:
    """The profile's sample at ``t`` as a controller :class:`Reference`."""
    q, qd, qdd = profile.sample(t)
    return Reference(q, qd, qdd)


class HoldProfile:
    """Rest at ``q`` for ever."""

    duration_s = 0.0

    def __init__(self, q: Sequence[float]) -> None:
        self.q = np.array(q, dtype=float)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.q.copy(), np.zeros(3), np.zeros(3)


class BrakingProfile:
    """Each joint decelerates at a constant rate from (q0, v0) to rest, then holds.

    ``v0`` is clipped to ``v_max`` first (a noisy velocity estimate must never make the stop
    longer than the joint could physically be moving); the deceleration of joint j is
    ``decel_fraction * a_max_j``.
    """

    def __init__(self, q0: Sequence[float], v0: Sequence[float], limits: JointLimits, decel_fraction: float) -> None:
        self.q0 = np.array(q0, dtype=float)
        self.v0 = np.array([max(-limits.v_max_rad_s[j], min(limits.v_max_rad_s[j], float(v0[j])))
                            if math.isfinite(float(v0[j])) else 0.0 for j in range(3)])
        self.a = np.array([decel_fraction * limits.a_max_rad_s2[j] for j in range(3)])
        self.t_stop = np.abs(self.v0) / self.a
        self.duration_s = float(self.t_stop.max())

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tt = np.minimum(max(t, 0.0), self.t_stop)
        sgn = np.sign(self.v0)
        q = self.q0 + self.v0 * tt - 0.5 * sgn * self.a * tt * tt
        qd = self.v0 - sgn * self.a * tt
        qdd = np.where(max(t, 0.0) < self.t_stop, -sgn * self.a, 0.0)
        return q, qd, qdd

    @property
    def end_q(self) -> np.ndarray:
        return self.sample(self.duration_s)[0]


class JointRamp:
    """One joint accelerates from rest at ``q0`` to ``velocity`` [rad/s] (signed) at ``accel``
    [rad/s^2] and keeps that speed; the other joints hold.  ``duration_s`` is the ramp time."""

    def __init__(self, q0: Sequence[float], joint: int, velocity: float, accel: float) -> None:
        if not (accel > 0.0):
            raise ValueError("ramp acceleration must be > 0")
        self.q0 = np.array(q0, dtype=float)
        self.joint = joint
        self.velocity = float(velocity)
        self.accel = float(accel)
        self.duration_s = abs(self.velocity) / self.accel

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = max(t, 0.0)
        sgn = math.copysign(1.0, self.velocity)
        q, qd, qdd = self.q0.copy(), np.zeros(3), np.zeros(3)
        j = self.joint
        if t < self.duration_s:
            q[j] += 0.5 * sgn * self.accel * t * t
            qd[j] = sgn * self.accel * t
            qdd[j] = sgn * self.accel
        else:
            q[j] += 0.5 * self.velocity * self.duration_s + self.velocity * (t - self.duration_s)
            qd[j] = self.velocity
        return q, qd, qdd

    def travel(self, t: float) -> float:
        """|distance| covered by the moving joint after ``t`` seconds [rad]."""
        return abs(float(self.sample(t)[0][self.joint] - self.q0[self.joint]))
