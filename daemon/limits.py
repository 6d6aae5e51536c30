"""The limit chain: what happens to the controller's u before it reaches the driver.

In order, per joint (limits from ``ArmConfig.limits``):

1. soft position limits: a homed joint beyond its soft limit gets no drive pushing it further out
   (the component of u pointing outward is removed); a breach by more than
   ``SafetyConfig.soft_limit_margin_rad`` *while moving outward* faster than
   ``soft_limit_deadband_rad_s`` plus the velocity one encoder count makes in the estimate over
   the sample interval (``qd_resolution``, the velocity filter's share of it when one is set) is
   reported (the loop makes it a category-1 fault).  Both keep the velocity noise of an arm at
   rest from counting as motion: a count flickering at a 5 ms sample interval (a real-clock
   cycle soon after a late one) reads 0.031 rad/s on the shoulder,
   above the 0.02 rad/s deadband alone, which faulted an arm resting on its end stop;
2. velocity limit: above ``velocity_limit_factor * v_max`` the drive pushing the joint faster in
   its direction of motion is removed;
3. saturation to the driver's ``u_limit``;
4. finite check: a non-finite u becomes 0 and is reported (category 0).

Pure: no state, no I/O.  Units: q [rad], q' [rad/s], u [-].
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from controller.arm import JointLimits
from daemon.safety import SafetyConfig
from drivers.base import floats3

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class LimitResult:
    """The limited u and what each stage did (joint numbers are 1-based)."""

    u: Vec3
    soft_limit_breach: int | None = None     # first joint beyond a soft limit moving outward
    nonfinite: int | None = None             # first joint whose u was not finite
    position_limited: tuple[bool, bool, bool] = (False, False, False)
    velocity_limited: tuple[bool, bool, bool] = (False, False, False)
    saturated: tuple[bool, bool, bool] = (False, False, False)


class LimitChain:
    """Applies the four stages above.  ``u_limit`` is the driver's saturation per joint."""

    def __init__(self, limits: JointLimits, safety: SafetyConfig, u_limit: Sequence[float]) -> None:
        self.limits = limits
        self.safety = safety
        self.u_limit = tuple(min(float(a), float(b)) for a, b in zip(u_limit, limits.u_max))
        # The per-joint thresholds, computed once (the same expressions, the same floats).
        margin = safety.soft_limit_margin_rad
        self._q_max, self._q_min = tuple(limits.q_max_rad), tuple(limits.q_min_rad)
        self._q_max_breach = tuple(v + margin for v in limits.q_max_rad)
        self._q_min_breach = tuple(v - margin for v in limits.q_min_rad)
        self._v_cap = tuple(safety.velocity_limit_factor * v for v in limits.v_max_rad_s)

    def apply(self, u: Sequence[float], q: Sequence[float], qd: Sequence[float],
              homed: Sequence[bool], qd_resolution: Sequence[float] = (0.0, 0.0, 0.0)) -> LimitResult:
        """``qd_resolution``: per joint, the velocity one encoder count makes in ``qd`` over the last
        sample interval [rad/s] (0 for a measured velocity), added to the deadband of the breach check."""
        deadband = self.safety.soft_limit_deadband_rad_s
        q, qd = floats3(q), floats3(qd)
        q_max, q_min, q_max_b, q_min_b = self._q_max, self._q_min, self._q_max_breach, self._q_min_breach
        v_cap, u_cap = self._v_cap, self.u_limit
        out = [0.0, 0.0, 0.0]
        pos_l = [False, False, False]
        vel_l = [False, False, False]
        sat = [False, False, False]
        breach: int | None = None
        nonfinite: int | None = None
        for j in range(3):
            v = float(u[j])
            if not math.isfinite(v):
                nonfinite = nonfinite or j + 1
                out[j] = 0.0
                continue
            qj, qdj = q[j], qd[j]
            # 1. soft limits: only meaningful once the joint's zero is known.
            if homed[j]:
                if qj > q_max[j]:
                    if v > 0.0:
                        v, pos_l[j] = 0.0, True
                    if qj > q_max_b[j] and qdj > deadband + qd_resolution[j] and breach is None:
                        breach = j + 1
                elif qj < q_min[j]:
                    if v < 0.0:
                        v, pos_l[j] = 0.0, True
                    if qj < q_min_b[j] and qdj < -(deadband + qd_resolution[j]) and breach is None:
                        breach = j + 1
            # 2. velocity: no drive that makes an over-speed joint faster.
            if abs(qdj) > v_cap[j] and v * qdj > 0.0:
                v, vel_l[j] = 0.0, True
            # 3. saturation.
            cap = u_cap[j]
            if v > cap or v < -cap:
                v, sat[j] = max(-cap, min(cap, v)), True
            out[j] = v
        return LimitResult((out[0], out[1], out[2]), breach, nonfinite, tuple(pos_l), tuple(vel_l),  # type: ignore[arg-type]
                           tuple(sat))  # type: ignore[arg-type]
