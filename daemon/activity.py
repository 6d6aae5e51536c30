"""What the powered arm is doing, and the laws that drive it: the loop's activity.

:class:`Activity` owns the activity state (the hold or braking profile and its start time, the
homing sequence, the trajectory and its tracking controller, the phase, the approach's end, the
payload) and computes each powered cycle's output (:meth:`Activity.control`): the reference, the
law, the following-error check and the limit chain.  The loop (daemon/loop.py) keeps the cycle's
order, the watchdogs and the fault path; the activity reports faults through the loop's
``fault`` callback, which may change the state and call back :meth:`Activity.enter_stopping`.

Which law drives the arm: the hold law (controller/hold.py: the PD law plus the model's gravity,
with the controller's model, plus a bounded integrator) holds and brakes in ENABLED, HOMING,
STOPPING and during the approach to a trajectory's start; the chosen tracking controller (built
fresh, zero weights) runs the trajectory itself (phase 2).  The integrator is frozen while
braking.  Tracking begins only once the arm has settled at the start (daemon/settle.py), and the
tracking controller's first command continues the hold law's last one (controller/handover.py).
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from controller.arm import ArmConfig
from controller.base import ControlOutput, ControllerError, Reference, TrackingController
from controller.delay_compensation import DelayCompensated
from controller.hold import hold_law
from controller.trajectory import Trajectory, point_to_point
from daemon.commission import Commissioning
from daemon.homing import HomingSequence
from daemon.limits import LimitChain
from daemon.measurement import Measurement
from daemon.motion import BrakingProfile, HoldProfile, Profile, reference_at
from daemon.safety import POWERED, Event, SafetyConfig, SafetyMachine, State
from daemon.sessions import ZERO3
from daemon.settle import Settle, SettleRule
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
        self._hold_law = hold_law(holder)       # its integrator is frozen while braking
        self._hold_u: np.ndarray = np.zeros(3)  # the hold law's last command (handed over to a tracker)
        self._settle: SettleRule | None = None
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
        self.commissioning: Commissioning | None = None
        self.commission_report: dict | None = None   # the last commissioning's report, plain data

    # ------------------------------------------------------------------ transitions
    def enter_enabled(self, now: float, hold_q: np.ndarray | None = None) -> None:
        """Hold ``hold_q`` [rad] (None: the measured position) from ``now`` on."""
        q = self._measured.q.copy() if hold_q is None else hold_q
        self.set_profile(HoldProfile(q), now)
        self.phase = PHASE_HOLD
        self.homing = None
        self._freeze_integrator(False)

    def enter_stopping(self, now: float) -> None:
        """Brake from the measured position and velocity, from ``now`` on (the hold law's
        integrator frozen: it must not learn the braking profile's lag)."""
        self.set_profile(BrakingProfile(self._measured.q, self._measured.qd, self.arm.limits,
                                        self.safety.stop_deceleration_fraction), now)
        self.phase = PHASE_STOPPING
        self.homing = None
        self._freeze_integrator(True)

    def _freeze_integrator(self, on: bool) -> None:
        if self._hold_law is not None:
            self._hold_law.freeze(on)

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
        self._freeze_integrator(False)

    def begin_commission(self, joints: tuple[int, ...], now: float) -> None:
        """Bounded open-loop pulses on ``joints`` (daemon/commission.py), from ``now`` on."""
        fb = self._measured.fb
        assert fb is not None     # the loop refuses commission without feedback
        self.commissioning = Commissioning(self.arm, self.safety.commission, joints, self._measured.q, fb.counts, now)
        self.commission_report = self.commissioning.report.to_dict()
        self.phase = PHASE_HOLD

    def end_commission(self, why: str) -> None:
        """A commissioning in progress ends now (a fault, an e-stop, a stop): the report says why."""
        c = self.commissioning
        if c is not None:
            c.abort(why)
            self.commission_report = c.report.to_dict()
            self.commissioning = None

    def begin_run(self, trajectory: Trajectory, tracker: TrackingController, now: float) -> None:
        """Approach the trajectory's start on the hold law; the tracker takes over there once the
        arm has settled (daemon/settle.py)."""
        self.trajectory, self.tracker = trajectory, tracker
        approach = point_to_point(self._measured.q, trajectory.start_q, self.arm.limits, name="approach",
                                  speed_fraction=self.safety.approach_speed_fraction, settle_s=0.5)
        self.set_profile(approach, now)
        self.approach_end = now + approach.duration_s
        sf = self.safety
        self._settle = SettleRule(sf.start_position_tolerance_rad, sf.start_velocity_tolerance_rad_s,
                                  sf.start_settled_s, sf.start_settle_timeout_s, self.approach_end)
        self.phase = PHASE_APPROACH
        self._freeze_integrator(False)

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
        """The homing's, the commissioning's or the trajectory's progress, 0..1 (0: none)."""
        if self.homing is not None:
            return self.homing.progress()
        if self.commissioning is not None:
            return self.commissioning.progress()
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
                finished, its start did not settle, the stop settled).
            ControllerError: the law failed; OSError, TimeoutError: a driver call in it failed.
        """
        if state is State.HOMING and self.homing is not None:
            return self._homing_law(now)
        if state is State.COMMISSIONING:
            return self._commission_law(now)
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

    def _commission_law(self, now: float) -> tuple[Reference, ControlOutput]:
        """The pulse of this cycle, open loop; the reference is the measured pose (no following
        error: nothing is tracked).  The end powers off (COMMISSION_DONE -> DISABLED)."""
        c, fb, m = self.commissioning, self._measured.fb, self._measured
        if c is None or fb is None:
            self._fault("internal", "internal: COMMISSIONING without a commissioning in progress", now)
            raise StateChanged()
        u = np.array(c.step(now, m.q, fb.counts, fb.home_switch))
        self.commission_report = c.report.to_dict()
        if c.done:
            self.commissioning = None
            self._machine.handle(Event.COMMISSION_DONE)
            raise StateChanged()
        z = np.zeros(3)
        ref = Reference(m.q.copy(), z, z)
        # The pulse is no law's output: it is recorded as the whole command, in U_PD.
        return ref, ControlOutput(u=u, U_A=z, U_PD=u, U_S=z, U_D=z, e=z, e2=z, s=z)

    def _running_law(self, now: float) -> tuple[Reference, ControlOutput]:
        traj, tracker = self.trajectory, self.tracker
        assert traj is not None and tracker is not None
        if self.phase == PHASE_APPROACH:
            ref = reference_at(self.profile, now - self.t_profile)
            assert self._settle is not None
            verdict = self._settle.update(now, self._measured.q - traj.start_q, self._measured.qd,
                                          self._measured.qd_resolution)
            if verdict.state is Settle.SETTLED:
                self.phase = PHASE_TRAJECTORY
                self.t_traj0 = now
                if isinstance(tracker, DelayCompensated) and isinstance(self.holder, DelayCompensated):
                    tracker.adopt_history(self.holder)   # the hold law's commands are in flight
                hold = self._hold_law
                if hold is not None:                     # bumpless: continue the hold law's last command
                    tracker.hand_over(self._hold_u, hold.handover.decay_s)
            elif verdict.state is Settle.TIMED_OUT:
                self.stop(f"not_settled: {verdict.reason}", now)
                raise StateChanged()
            if self.phase == PHASE_APPROACH:
                out = self.holder.step(self._measured.q, self._measured.qd, ref, self.h)
                self._hold_u = out.u
                return ref, out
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

