"""The homing sequence: find each joint's home switch edge and make it the joint's reference.

Per joint, in ``ArmConfig.homing.order`` (shoulder, elbow, base by default), with the other
joints held where they are:

1. *leave*: if the switch is already closed, move against ``search_direction`` at the back-off
   speed until it opens, then on by twice the switch width, and brake;
2. *search*: ramp up to ``search_speed_rad_s`` in ``search_direction`` until the switch closes,
   then brake (the reference decelerates at ``SafetyConfig.homing_accel_rad_s2``);
3. *back off*: move against the search direction at ``backoff_speed_rad_s`` until the switch
   goes from closed to open on the side where the search found it closing: that is the edge.  In that cycle the loop zeroes the encoder
   (``driver.zero_encoders``) and sets the joint's calibration offset to ``switch_edge_rad``;
4. brake, and go on with the next joint.

After the last joint a quintic move takes the arm to ``ready_pose_rad``.  Failures (a search
longer than ``max_search_rad``, a joint taking longer than ``timeout_s``, a back-off or leave
longer than ``homing_backoff_max_rad``) end the sequence with a reason; the loop latches the
category-1 fault "homing_failed".

The sequence only produces references (tracked by the hold law in the loop) and tells the loop
when to zero; it does no I/O.  All angles are calibrated angles [rad] (raw encoder angle plus
the joint's offset, which is 0 before the joint is homed).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controller.arm import ArmConfig
from controller.base import Reference
from controller.trajectory import point_to_point
from daemon.motion import BrakingProfile, JointRamp, Profile, reference_at
from daemon.safety import SafetyConfig


@dataclass(frozen=True)
class HomingStep:
    """What the loop does this cycle.

    Attributes:
        reference: the reference to track.
        zero_joint: 1-based joint whose encoder to zero now (its offset becomes ``offset_rad``).
        offset_rad: the calibration offset of ``zero_joint``.
        done: the sequence ended successfully (the reference is the ready pose).
        failure: why the sequence failed (the loop latches "homing_failed").
        joint: the 1-based joint being homed (for the fault record and the status).
        progress: 0..1.
    """

    reference: Reference
    zero_joint: int | None = None
    offset_rad: float = 0.0
    done: bool = False
    failure: str | None = None
    joint: int | None = None
    progress: float = 0.0


class HomingSequence:
    """Homing as a per-cycle generator of references.  Call :meth:`step` once per cycle.

    Args:
        arm: the homing parameters and limits.
        safety: ramp acceleration, back-off travel limit, ready move speed.
        q_start: the calibrated pose measured when homing starts [rad].
        t_start_s: loop time when homing starts [s].
    """

    def __init__(self, arm: ArmConfig, safety: SafetyConfig, q_start: Sequence[float], t_start_s: float) -> None:
        self.arm = arm
        self.safety = safety
        self.h = arm.homing
        self.order = [j - 1 for j in self.h.order]
        self._k = 0                       # index into order
        self._phase = "begin"
        self._profile: Profile = BrakingProfile(q_start, (0.0, 0.0, 0.0), arm.limits, 1.0)
        self._t_profile = t_start_s
        self._t_joint = t_start_s
        self._seen_closed = False
        self._travel_start = 0.0
        self._meas_start = 0.0
        self._q_closed = 0.0              # measured angle where the search saw the switch close
        self._last_ref = Reference.hold(np.asarray(q_start, dtype=float))

    @property
    def joint(self) -> int | None:
        """The 1-based joint being homed, None once every joint is done."""
        return self.order[self._k] + 1 if self._k < len(self.order) else None

    def _start(self, profile: Profile, t: float, phase: str) -> None:
        self._profile, self._t_profile, self._phase = profile, t, phase

    def _brake_from_ref(self, ref: Reference, t: float, phase: str) -> None:
        self._last_ref = ref
        self._start(BrakingProfile(ref.q, ref.qd, self.arm.limits,
                                   min(1.0, self.safety.homing_accel_rad_s2 / max(self.arm.limits.a_max_rad_s2))),
                    t, phase)

    def progress(self) -> float:
        """How far the sequence is, 0..1 (joints done over joints + the ready move)."""
        return min(1.0, self._k / (len(self.order) + 1))

    def _step(self, ref: Reference, **kw: object) -> HomingStep:
        self._last_ref = ref
        return HomingStep(ref, joint=self.joint, progress=self.progress(), **kw)  # type: ignore[arg-type]

    def _fail(self, ref: Reference, why: str) -> HomingStep:
        self._phase = "failed"
        return HomingStep(ref, failure=why, joint=self.joint, progress=self.progress())

    def step(self, t: float, q: Sequence[float], qd: Sequence[float], switches: Sequence[bool]) -> HomingStep:
        """The reference for this cycle, given loop time ``t`` [s], the calibrated pose [rad], the
        joint velocities [rad/s] and the home switches."""
        h, lim, sf = self.h, self.arm.limits, self.safety
        ref = reference_at(self._profile, t - self._t_profile)
        if self._phase in ("failed", "done"):
            return HomingStep(ref, done=self._phase == "done", joint=self.joint, progress=self.progress())
        if self._k >= len(self.order):
            if self._phase != "ready":
                self._start(point_to_point(ref.q, h.ready_pose_rad, lim, name="ready pose",
                                           speed_fraction=sf.homing_ready_speed_fraction, settle_s=0.5), t, "ready")
                ref = reference_at(self._profile, 0.0)
            elif t - self._t_profile >= self._profile.duration_s:
                self._phase = "done"
                return HomingStep(ref, done=True, progress=1.0)
            return self._step(ref)
        j = self.order[self._k]
        d = h.search_direction[j]
        if self._phase == "begin":
            self._t_joint = t
            self._seen_closed = False
            self._travel_start = float(ref.q[j])
            self._meas_start = float(q[j])
            if switches[j]:
                self._start(JointRamp(ref.q, j, -d * h.backoff_speed_rad_s[j], sf.homing_accel_rad_s2), t, "leave")
            else:
                self._start(JointRamp(ref.q, j, d * h.search_speed_rad_s[j], sf.homing_accel_rad_s2), t, "search")
            ref = reference_at(self._profile, 0.0)
        if t - self._t_joint > h.timeout_s:
            return self._fail(ref, f"joint {j + 1}: homing took longer than {h.timeout_s:g} s (phase {self._phase})")
        travel = abs(float(ref.q[j]) - self._travel_start)
        # back-off and leave are judged on the measured travel: the slow reference may lead an
        # arm that the hold law holds softly against gravity and friction.
        travel_meas = abs(float(q[j]) - self._meas_start)
        profile_done = t - self._t_profile >= self._profile.duration_s
        if self._phase == "leave":
            if travel_meas > sf.homing_backoff_max_rad:
                return self._fail(ref, f"joint {j + 1}: the home switch stayed closed over "
                                       f"{sf.homing_backoff_max_rad:g} rad of travel off it")
            if not switches[j] and not self._seen_closed:
                self._seen_closed = True          # here: "open seen"; go on by two widths
                self._travel_start = float(ref.q[j])
            elif self._seen_closed and travel >= 2.0 * h.switch_width_rad[j]:
                self._brake_from_ref(ref, t, "leave_brake")
        elif self._phase == "leave_brake" and profile_done:
            self._travel_start = float(ref.q[j])
            self._start(JointRamp(ref.q, j, d * h.search_speed_rad_s[j], sf.homing_accel_rad_s2), t, "search")
            self._seen_closed = False
        elif self._phase == "search":
            if switches[j]:
                self._q_closed = float(q[j])
                self._brake_from_ref(ref, t, "search_brake")
            elif travel > h.max_search_rad[j]:
                return self._fail(ref, f"joint {j + 1}: no home switch within {h.max_search_rad[j]:g} rad of search")
        elif self._phase == "search_brake" and profile_done:
            self._travel_start = float(ref.q[j])
            self._seen_closed = bool(switches[j])
            self._meas_start = float(q[j])
            self._start(JointRamp(ref.q, j, -d * h.backoff_speed_rad_s[j], sf.homing_accel_rad_s2), t, "backoff")
        elif self._phase == "backoff":
            if travel_meas > sf.homing_backoff_max_rad + h.switch_width_rad[j]:
                return self._fail(ref, f"joint {j + 1}: the home switch did not open within "
                                       f"{sf.homing_backoff_max_rad:g} rad of back-off")
            was_closed, self._seen_closed = self._seen_closed, bool(switches[j])
            near_edge = (float(q[j]) - self._q_closed) * d < 0.5 * h.switch_width_rad[j]
            if was_closed and not switches[j] and near_edge:
                # The edge: closed last cycle, open now, on the side where the search found it
                # closing (an arm that coasted through the switch leaves by the far edge, a switch
                # width further on: that does not count, it comes back through the switch).  The
                # position decides, not the sign of the velocity: at the back-off speed a cycle
                # moves about one encoder count, so a differenced velocity is often exactly 0 in
                # the crossing cycle (a late cycle on the real clock makes that likely).  Zero
                # here.  Shift this joint's reference into the new frame so the brake continues
                # from where the arm is.
                shift = h.switch_edge_rad[j] - float(q[j])
                q_new = ref.q.copy()
                q_new[j] += shift
                self._brake_from_ref(Reference(q_new, ref.qd, ref.qdd), t, "zeroed")
                return HomingStep(self._last_ref, zero_joint=j + 1, offset_rad=h.switch_edge_rad[j],
                                  joint=j + 1, progress=self.progress())
        elif self._phase == "zeroed" and profile_done:
            self._k += 1
            self._phase = "begin"
        return self._step(ref)
