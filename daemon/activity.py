"""What the powered arm is doing, and the laws that drive it: the loop's activity.

:class:`Activity` owns the activity state (the hold or braking profile and its start time, the
homing sequence, the trajectory and its tracking controller, the phase, the approach's end, the
payload) and computes each powered cycle's output (:meth:`Activity.control`): the reference, the
law, the following-error check and the limit chain.  The loop (daemon/loop.py) keeps the cycle's
order, the watchdogs and the fault path; the activity reports faults through the loop's
``fault`` callback, which may change the state and call back :meth:`Activity.enter_stopping`.

Which law drives the arm: the hold law (controller/hold.py: the PD law plus the model's gravity,
with the controller's model) holds and brakes in ENABLED, HOMING, STOPPING and during the
approach to a trajectory's start; the chosen tracking controller (built fresh, zero weights)
runs the trajectory itself (phase 2).
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from controller.arm import ArmConfig
from controller.base import ControlOutput, ControllerError, Reference, TrackingController
from controller.delay_compensation import DelayCompensated
from controller.trajectory import Trajectory, point_to_point
from daemon.homing import HomingSequence
from daemon.limits import LimitChain
from daemon.measurement import Measurement
from daemon.motion import BrakingProfile, HoldProfile, Profile, reference_at
from daemon.safety import POWERED, Event, SafetyConfig, SafetyMachine, State
from daemon.sessions import ZERO3
from daemon.telemetry import PHASE_APPROACH, PHASE_HOLD, PHASE_HOMING, PHASE_STOPPING, PHASE_TRAJECTORY
from drivers.base import Driver, Vec3, floats3

#: ``fault(kind, cause, now_s, joint=None)``: latch a fault (the loop's fault path).
FaultFn = Callable[..., None]


class StateChanged(ControllerError):
    """A law changed the state; the output is computed again for the new state."""


class Activity:
    """The activity state and the laws.  Built by :class:`daemon.loop.ControlLoop`, which reads
    ``phase``, ``tracker``, ``payload``, ``homing`` and ``end_reason`` for its record, status and
    session ends.

    Args:
        arm, safety: the arm's description and the safety thresholds (approach, stop, following error).
        period_s: the cycle period, the laws' h [s].
        holder: the hold law (shared with the measurement, which resets it on a new frame).
        limits: the limit chain applied to every law's output.
        measured: this cycle's measurement (q [rad], qd [rad/s], feedback, homing offsets).
        machine: the safety state machine.
        driver: for zeroing encoders while homing and switching the payload.
        fault: the loop's fault path, ``fault(kind, cause, now_s, joint=None)``.
        driver_fault: ``driver_fault(exc, where, now_s)`` for a failed driver call in a law.
        end_session: ``end_session(reason)``, the loop's end of the current telemetry session.
    """

    def __init__(self, *, arm: ArmConfig, safety: SafetyConfig, period_s: float, holder: TrackingController,
                 limits: LimitChain, measured: Measurement, machine: SafetyMachine, driver: Driver,
                 fault: FaultFn, driver_fault: Callable[[BaseException, str, float], None],
                 end_session: Callable[[str], None]) -> None:
        self.arm, self.safety, self.h = arm, safety, period_s
        self.holder = holder
        self._limits, self._measured, self._machine, self._driver = limits, measured, machine, driver
        self._fault, self._driver_fault, self._end_session = fault, driver_fault, end_session
        self.profile: Profile = HoldProfile(np.zeros(3))
        self.t_profile = 0.0            # loop time the profile began [s]
        self.homing: HomingSequence | None = None
        self.trajectory: Trajectory | None = None
        self.tracker: TrackingController | None = None
        self.phase = PHASE_HOLD
        self.t_traj0 = 0.0              # loop time the trajectory itself began [s]
        self.approach_end = 0.0         # loop time the approach profile ends [s]
        self.payload = False
        self.end_reason = ""            # why the current session ends when it does ("": by its state)

    # ------------------------------------------------------------------ transitions
    def enter_enabled(self, now: float, hold_q: np.ndarray | None = None) -> None:
        """Hold ``hold_q`` [rad] (None: the measured position) from ``now`` on."""
        q = self._measured.q.copy() if hold_q is None else hold_q
        self.set_profile(HoldProfile(q), now)
        self.phase = PHASE_HOLD
        self.homing = None

    def enter_stopping(self, now: float) -> None:
        """Brake from the measured position and velocity, from ``now`` on."""
        self.set_profile(BrakingProfile(self._measured.q, self._measured.qd, self.arm.limits,
                                        self.safety.stop_deceleration_fraction), now)
        self.phase = PHASE_STOPPING
        self.homing = None

    def set_profile(self, profile: Profile, now: float) -> None:
        self.profile, self.t_profile = profile, now

    def stop(self, reason: str, now: float) -> None:
        """A controlled stop (category 2) for ``reason``; braking begins now if it was not already."""
        tr = self._machine.handle(Event.STOP2, reason=reason)
        if tr.accepted and tr.before is not State.STOPPING:
            self.end_reason = reason
            self.enter_stopping(now)

    def begin_homing(self, now: float) -> None:
        self.homing = HomingSequence(self.arm, self.safety, self._measured.q, now)
        self.phase = PHASE_HOMING

    def begin_run(self, trajectory: Trajectory, tracker: TrackingController, now: float) -> None:
        """Approach the trajectory's start on the hold law; the tracker takes over there."""
        self.trajectory, self.tracker = trajectory, tracker
        approach = point_to_point(self._measured.q, trajectory.start_q, self.arm.limits, name="approach",
                                  speed_fraction=self.safety.approach_speed_fraction, settle_s=0.5)
        self.set_profile(approach, now)
        self.approach_end = now + approach.duration_s
        self.phase = PHASE_APPROACH

    def drop_payload(self) -> None:
        """The payload off (a session ended with it on).  Raises what the driver's call raises."""
        if self.payload:
            self.set_payload(False)

    def forget_run(self) -> None:
        self.trajectory = self.tracker = None
        self.end_reason = ""

    def set_payload(self, on: bool) -> None:
        setter = getattr(self._driver, "set_payload", None)
        self.payload = on
        if setter is not None:
            setter(on)

    def progress(self, now: float) -> float:
        """The homing's or the trajectory's progress, 0..1 (0: neither)."""
        if self.homing is not None:
            return self.homing.progress()
        if self.trajectory is not None and self.phase == PHASE_TRAJECTORY:
            return min(1.0, max(0.0, (now - self.t_traj0) / self.trajectory.duration_s))
        return 0.0

    def recorded_tracker(self) -> TrackingController | None:
        """The controller whose internals the telemetry records (the tracker, in phase 2)."""
        return self.tracker if self.phase == PHASE_TRAJECTORY else None

    # ------------------------------------------------------------------ control
    def control(self, now: float) -> tuple[ControlOutput | None, Reference | None, Vec3, Vec3]:
        """Reference, law and limit chain for the state after this cycle's events: (output,
        reference, u from the law, u after the limit chain) [N m]; (None, None, 0, 0) when not
        powered.  A fault raised on the way changes the state; the output is then recomputed for
        the new state in the same cycle (at most a few times: every change moves toward a safer
        state)."""
        for _ in range(4):
            state = self._machine.state
            if state not in POWERED or self._measured.fb is None:
                return None, None, ZERO3, ZERO3
            try:
                ref, out = self.law(state, now)
            except StateChanged:
                continue
            except ControllerError as exc:
                self._fault("controller_diverged", str(exc), now)
                continue
            except (OSError, TimeoutError) as exc:    # a driver call in the law (zeroing, payload)
                self._driver_fault(exc, "in the law", now)
                continue
            except Exception as exc:  # noqa: BLE001 - a controller bug: power off, not a dead cycle
                self._fault("internal", f"internal: {state.name} law: {type(exc).__name__}: {exc}", now)
                continue
            if self._machine.state is not state:
                continue
            if self._following_error(ref, now):
                continue
            u_ctrl = floats3(out.u)
            lim = self._limits.apply(u_ctrl, self._measured.q, self._measured.qd, self._measured.homed,
                                     self._measured.qd_resolution)
            if lim.nonfinite is not None:
                self._fault("nonfinite_output", f"joint {lim.nonfinite} u = {u_ctrl[lim.nonfinite - 1]!r}", now,
                            joint=lim.nonfinite)
                continue
            if lim.soft_limit_breach is not None:
                j = lim.soft_limit_breach
                self._fault("soft_limit", f"joint {j} at {self._measured.q[j - 1]:.4f} rad moving outward", now, joint=j)
                if self._machine.state is not state:
                    continue
            return out, ref, u_ctrl, lim.u  # type: ignore[return-value]
        return None, None, ZERO3, ZERO3

    def law(self, state: State, now: float) -> tuple[Reference, ControlOutput]:
        """The reference and the law's output for a powered ``state``.

        Raises:
            StateChanged: the law changed the state (homing done or failed, the trajectory
                finished or stale, the stop settled).
            ControllerError: the law failed; OSError, TimeoutError: a driver call in it failed.
        """
        if state is State.HOMING and self.homing is not None:
            return self._homing_law(now)
        if state is State.RUNNING:
            return self._running_law(now)
        if state is State.STOPPING and now - self.t_profile >= self.profile.duration_s + self.safety.stop_settle_s:
            tr = self._machine.handle(Event.STOPPED)
            if tr.after is State.ENABLED:
                end = reference_at(self.profile, now - self.t_profile).q
                self.enter_enabled(now, end)
                self._end_session(self.end_reason or "stopped")
            else:
                self._end_session(f"fault: {self._machine.faults[0].kind}" if self._machine.faults else "fault")
            raise StateChanged()
        ref = reference_at(self.profile, now - self.t_profile)
        return ref, self.holder.step(self._measured.q, self._measured.qd, ref, self.h)

    def _homing_law(self, now: float) -> tuple[Reference, ControlOutput]:
        assert self.homing is not None and self._measured.fb is not None
        step = self.homing.step(now, self._measured.q, self._measured.qd, self._measured.fb.home_switch)
        if step.zero_joint is not None:
            j = step.zero_joint - 1
            self._driver.zero_encoders([step.zero_joint])
            if isinstance(self.holder, DelayCompensated):   # its last position, in the new frame
                self.holder.shift_frame(j, float(step.offset_rad) - float(self._measured.q[j]))
            self._measured.zeroed(j, step.offset_rad)
        if step.failure is not None:
            self._fault("homing_failed", step.failure, now, joint=step.joint)
            raise StateChanged()
        if step.done:
            self._machine.handle(Event.HOMING_DONE)
            self.enter_enabled(now, step.reference.q)
            self._end_session("finished")
        return step.reference, self.holder.step(self._measured.q, self._measured.qd, step.reference, self.h)

    def _running_law(self, now: float) -> tuple[Reference, ControlOutput]:
        traj, tracker = self.trajectory, self.tracker
        assert traj is not None and tracker is not None
        if self.phase == PHASE_APPROACH:
            ref = reference_at(self.profile, now - self.t_profile)
            if now >= self.approach_end:
                if float(np.max(np.abs(self._measured.q - traj.start_q))) <= self.safety.approach_tolerance_rad:
                    self.phase = PHASE_TRAJECTORY
                    self.t_traj0 = now
                    if isinstance(tracker, DelayCompensated) and isinstance(self.holder, DelayCompensated):
                        tracker.adopt_history(self.holder)   # the hold law's commands are in flight
                elif now - self.approach_end > self.safety.stale_trajectory_timeout_s:
                    self.stop("stale_trajectory", now)
                    raise StateChanged()
            if self.phase == PHASE_APPROACH:
                return ref, self.holder.step(self._measured.q, self._measured.qd, ref, self.h)
        t = now - self.t_traj0
        if t > traj.duration_s + 1e-9:
            self.stop("finished", now)
            raise StateChanged()
        load = traj.load_active(t)
        if load != self.payload:
            self.set_payload(load)
        q_d, qd_d, qdd_d = traj.sample(t)
        ref = Reference(q_d, qd_d, qdd_d)
        return ref, tracker.step(self._measured.q, self._measured.qd, ref, self.h)

    def _following_error(self, ref: Reference, now: float) -> bool:
        """Latch following_error for the first joint past its limit; True if one was."""
        q, q_d, qd_d = floats3(self._measured.q), floats3(ref.q), floats3(ref.qd)
        for j in range(3):
            e = abs(q[j] - q_d[j])
            limit = self.safety.following_error_limit(j, qd_d[j])
            if e > limit:
                self._fault("following_error", f"joint {j + 1}: |e| = {e:.4f} rad > {limit:.4f} rad", now, joint=j + 1)
                return True
        return False

