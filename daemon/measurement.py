"""What the loop knows of the arm: one driver read per cycle, calibrated and sanity-checked.

:class:`Measurement` owns the joint angles and velocities the laws see, the homing offsets and
homed flags, and the checks on the raw feedback (in this order, as the loop's cycle does them):

    read (driver timeout / link error) -> zero kept (outage, device clock back) -> finite angles
    -> absolute encoders referenced -> encoder jump -> encoder freeze -> calibrated q, velocity
    -> finite velocity

and, on request, the position checks (hard limits, home switch) of homed joints and the causes a
reset would be refused for.  A failed check reports a fault through the ``fault`` callback the
loop gives (the loop latches it; the state machine decides what it does).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence

import numpy as np

from controller import plant_model
from controller.arm import ArmConfig
from daemon.safety import POWERED, SafetyConfig, SafetyMachine, State
from daemon.velocity import VelocityEstimator
from drivers.base import Driver, Feedback, Vec3

#: fault(kind, cause, now_s, joint or None): latch a fault (daemon/safety.py's FAULTS kinds).
FaultSink = Callable[..., None]

#: The encoder-jump check allows the motion of at most this many periods, however long since the
#: last good read (after a 2 s outage 5 v_max dt let a wrong zero of 10 rad through).
JUMP_CHECK_MAX_PERIODS = 3
#: Failed reads for longer than this many periods (or than safety.driver_miss_span_s, if longer)
#: lose an incremental encoder's zero (the device may have rebooted with its counters at 0, or
#: the arm moved unobserved).
OUTAGE_UNHOMES_PERIODS = 5
#: The serial box's clock wraps at 2^32 us; a step back by that much is a wrap, not a reboot.
DEVICE_CLOCK_WRAP_S = 2 ** 32 * 1e-6


class Measurement:
    """The calibrated feedback of the loop and its sanity checks.

    Args:
        arm: limits (jump check, hard limits) and homing geometry (switch check).
        safety: the checks' thresholds.
        model: the controller's plant model (gravity for the freeze check).
        driver: read once a cycle by :meth:`read`.
        period_s: the loop period [s].
        velocity_filter_hz: cutoff of the differentiated velocity (0: plain difference).
        machine: the safety state machine (read only: the freeze check runs while powered).
        fault: where failed checks go, ``fault(kind, cause, now, joint=...)``.
        new_frame: called when absolute encoders become the position frame (the hold law
            forgets positions of the old frame).

    Attributes:
        q, qd: calibrated joint angles [rad] and velocities [rad/s] of the last good read.
        fb: the last feedback (None after a failed read); read_error says why.
        offset: homing offsets [rad] added to the raw angles; homed: per joint.
        unhomed_why: why a joint lost its zero (the refusal of run says so).
        calibration_kept: un-homed by hard_limit or home_switch; the offset is still the last
            calibration and a reset judges those causes on it (docs/safety.md).
    """

    def __init__(self, *, arm: ArmConfig, safety: SafetyConfig, model: plant_model.PlantParams, driver: Driver,
                 period_s: float, velocity_filter_hz: float, machine: SafetyMachine, fault: FaultSink,
                 new_frame: Callable[[], None]) -> None:
        self._arm, self._safety, self._model, self._driver = arm, safety, model, driver
        self._h = period_s
        self._machine = machine
        self._fault = fault
        self._new_frame = new_frame
        self.velocity = VelocityEstimator(period_s, velocity_filter_hz)
        self.offset = [0.0, 0.0, 0.0]      # floats: the cycle adds them per joint
        self.homed = [False, False, False]
        self.q = np.zeros(3)
        self.qd = np.zeros(3)
        #: Per joint, the velocity one encoder count makes in ``qd`` over the last sample interval
        #: [rad/s] (times the velocity filter's gain; 0 when the device measures velocity): the
        #: quantization noise of ``qd`` at rest.
        self.qd_resolution: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._inv_counts = tuple(1.0 / abs(c) for c in arm.encoders.counts_per_rad)
        self.fb: Feedback | None = None
        self.read_error: str | None = None
        self.failed_reads = 0
        self.missed_reads = 0           # failed reads in total, tolerated ones included
        self._last_reply_s: float | None = None
        self.unhomed_why = ["", "", ""]
        self.calibration_kept = [False, False, False]
        self._prev_q_raw: list[float] | None = None
        self._prev_counts: tuple[int, int, int] | None = None
        self._prev_time: float | None = None
        self._prev_dev_time: float | None = None
        self._freeze_cycles = [0, 0, 0]
        self._freeze_window = safety.freeze_window_cycles(period_s)
        # Per joint, over the current freeze count: the sign of u - G last cycle and how often it
        # changed.  A drive alternating every cycle with no count is a chattering loop, which the
        # fault's cause then says (the fault is the same: no count under a large drive).
        self._freeze_sign = [0, 0, 0]
        self._freeze_flips = [0, 0, 0]
        # The jump check allows the motion of a few periods, and of any gap the miss span lets the
        # loop ride out without a fault (the arm keeps moving meanwhile).
        self._outage_unhomes_s = max(OUTAGE_UNHOMES_PERIODS * period_s, safety.driver_miss_span_s)
        self._jump_dt_cap = max(JUMP_CHECK_MAX_PERIODS * period_s, safety.driver_miss_span_s + period_s)
        # Per-joint thresholds, computed once (the same expressions, the same floats).
        self._jump_rate = tuple(safety.encoder_jump_factor * v for v in arm.limits.v_max_rad_s)
        lim, hm = arm.limits, safety.hard_limit_margin_rad
        self._hard_lo = tuple(v - hm for v in lim.hard_min_rad)
        self._hard_hi = tuple(v + hm for v in lim.hard_max_rad)

    # ------------------------------------------------------------------ the cycle's read
    def read(self, now: float, u_written: Vec3) -> None:
        """Read the driver and run the feedback checks; ``u_written``: last command [N m]."""
        try:
            fb = self._driver.read()
        except TimeoutError as exc:
            self.failed_reads += 1
            self.missed_reads += 1
            if self.fb is not None and self.tolerates_miss(now):
                return      # within safety.driver_miss_span_s: this cycle works on the last sample
            self.fb, self.read_error = None, f"driver timeout: {exc}"
            self._fault("driver_timeout", self.timeout_cause(str(exc) or "no reply", now), now)
            return
        except (OSError, ValueError) as exc:
            self.fb, self.read_error = None, f"driver link: {exc}"
            self.failed_reads += 1
            self._fault("driver_io", f"{type(exc).__name__}: {exc}", now)
            return
        self.fb, self.read_error = fb, None
        self._last_reply_s = now
        if not fb.referenced:
            self._check_zero_kept(fb, now)
        self.failed_reads = 0
        # Floats, not a numpy 3-vector: each of the checks below looks at single joints.
        r1, r2, r3 = fb.q_rad
        q_raw = [float(r1), float(r2), float(r3)]
        if not (math.isfinite(q_raw[0]) and math.isfinite(q_raw[1]) and math.isfinite(q_raw[2])):
            qa = np.asarray(q_raw)
            j = int(np.flatnonzero(~np.isfinite(qa))[0]) + 1
            self._fault("nonfinite_feedback", f"joint {j} angle {qa[j - 1]!r}", now, joint=j)
            return
        if fb.referenced and not all(self.homed):
            self.homed = [True, True, True]
            self.offset = [0.0, 0.0, 0.0]
            self._new_frame()
        dt = now - self._prev_time if self._prev_time is not None else self._h
        if self._prev_dev_time is not None:
            ddev = fb.device_time_s - self._prev_dev_time
            if 0.0 < ddev < 10.0 * self._h:
                dt = ddev
        self._jump_check(q_raw, min(max(dt, self._h), self._jump_dt_cap), now)
        self._freeze_check(fb, u_written, now)
        self._prev_q_raw, self._prev_counts = q_raw, fb.counts
        self._prev_time, self._prev_dev_time = now, fb.device_time_s
        off = self.offset
        q = [q_raw[0] + off[0], q_raw[1] + off[1], q_raw[2] + off[2]]
        self.q = np.array(q)
        self.qd = self.velocity.update(q, fb.qd_rad_s, dt)    # the same floats as self.q
        vdt = self.velocity.last_dt_s
        inv = self._inv_counts
        if vdt is None:
            self.qd_resolution = (0.0, 0.0, 0.0)
        else:
            g = self.velocity.last_gain / vdt
            self.qd_resolution = (inv[0] * g, inv[1] * g, inv[2] * g)
        qd = self.qd.tolist()
        if not (math.isfinite(qd[0]) and math.isfinite(qd[1]) and math.isfinite(qd[2])):
            self._fault("nonfinite_feedback", "velocity not finite", now)
            self.qd = np.zeros(3)

    def tolerates_miss(self, now: float) -> bool:
        """True while a failed driver call is inside ``safety.driver_miss_span_s`` of the last
        good reply (no fault yet: the device keeps its last output, its watchdog bounds it)."""
        span = self._safety.driver_miss_span_s
        return span > 0 and self._last_reply_s is not None and now - self._last_reply_s < span

    def timeout_cause(self, what: str, now: float) -> str:
        """The driver_timeout fault's text: what failed, for how long, what to check and which
        settings set the deadlines."""
        gap = f"no reply for {now - self._last_reply_s:.3g} s" if self._last_reply_s is not None else "no reply yet"
        settings = self._driver.timeout_settings()
        return (f"{what} ({gap}, tolerated up to safety.driver_miss_span_s = {self._safety.driver_miss_span_s:g} s). "
                "Check the cable and the device's power; on a loaded host give the loop SCHED_FIFO and locked "
                "memory (loop.realtime_priority, loop.lock_memory)" + (f"; deadlines: {settings}" if settings else ""))

    def _check_zero_kept(self, fb: Feedback, now: float) -> None:
        """Un-home the incremental joints when their zero may be gone: after a read outage longer
        than a few periods, or when the device clock went backwards (the device rebooted)."""
        if self._prev_time is None:
            return
        why = ""
        gap = now - self._prev_time
        if self.failed_reads and gap > self._outage_unhomes_s:
            why = f"no feedback for {gap:.3g} s"
        elif self._prev_dev_time is not None and fb.device_time_s < self._prev_dev_time:
            back = self._prev_dev_time - fb.device_time_s
            if abs(back - DEVICE_CLOCK_WRAP_S + gap) > OUTAGE_UNHOMES_PERIODS * self._h:
                why = f"the device clock went back {back:.3g} s (the device restarted)"
        if why:
            self.unhome(range(3), f"encoder zero lost: {why}")

    def _jump_check(self, q_raw: list[float], dt: float, now: float) -> None:
        if self._prev_q_raw is None:
            return
        prev, rate, floor = self._prev_q_raw, self._jump_rate, self._safety.encoder_jump_floor_rad
        for j in range(3):
            if math.isnan(prev[j]):
                continue
            allowed = rate[j] * dt + floor      # encoder_jump_factor * v_max * dt + floor
            step = abs(q_raw[j] - prev[j])
            if step > allowed:
                self._fault("encoder_jump", f"joint {j + 1} moved {step:.4g} rad in one cycle "
                                            f"(at most {allowed:.4g} rad possible)", now, joint=j + 1)

    def _freeze_check(self, fb: Feedback, u_written: Vec3, now: float) -> None:
        if self._prev_counts is None or self._machine.state not in POWERED:
            self._freeze_cycles = [0, 0, 0]
            return
        counts, prev = fb.counts, self._prev_counts
        if counts[0] != prev[0] and counts[1] != prev[1] and counts[2] != prev[2]:
            self._freeze_cycles = [0, 0, 0]    # every encoder moved (the usual cycle): G not needed
            return
        # While commissioning the pose is not known (not homed, the direction being measured):
        # the drive itself counts, not its part beyond the model's gravity.
        g = (0.0, 0.0, 0.0) if self._machine.state is State.COMMISSIONING else plant_model.gravity(self._model, self.q)
        for j in range(3):
            pushing = abs(u_written[j] - g[j]) > self._safety.encoder_freeze_u
            if pushing and counts[j] == prev[j]:
                sign = 1 if u_written[j] > g[j] else -1
                if self._freeze_cycles[j] == 0:
                    self._freeze_flips[j] = 0
                elif sign != self._freeze_sign[j]:
                    self._freeze_flips[j] += 1
                self._freeze_sign[j] = sign
                self._freeze_cycles[j] += 1
                if self._freeze_cycles[j] >= self._freeze_window:
                    self._fault("encoder_freeze", self._freeze_cause(j), now, joint=j + 1)
            else:
                self._freeze_cycles[j] = 0

    def _freeze_cause(self, j: int) -> str:
        """The encoder_freeze cause for joint ``j`` (0-based), with the chatter diagnosis when the
        drive changed sign in more than half of the counted cycles."""
        n, flips = self._freeze_cycles[j], self._freeze_flips[j]
        cause = f"joint {j + 1}: |u - G| > {self._safety.encoder_freeze_u:g} for {n} cycles without a count"
        if 2 * flips > n:
            cause += (f"; u - G changed sign {flips} times in them: a loop that chatters (its gain too high "
                      "for this arm, e.g. K_D: docs/operations.md, bring-up step 8) more likely than a "
                      "frozen encoder")
        return cause

    # ------------------------------------------------------------------ calibration
    def unhome(self, joints: Iterable[int], why: str, keep_calibration: bool = False) -> None:
        """Joints (0-based) lose their zero; ``keep_calibration``: a reset still judges the
        position checks on their offsets (hard_limit, home_switch)."""
        for j in joints:
            if self.homed[j]:
                self.homed[j] = False
                self.unhomed_why[j] = why
                self.calibration_kept[j] = keep_calibration
            elif not keep_calibration:
                self.calibration_kept[j] = False

    def zeroed(self, j: int, offset_rad: float) -> None:
        """Joint ``j`` (0-based) was zeroed on the device at ``offset_rad`` [rad]: it is homed."""
        self.offset[j] = float(offset_rad)
        self.q[j] = offset_rad         # what the zeroed encoder reads from now on
        self.homed[j] = True
        self.unhomed_why[j] = ""
        self.calibration_kept[j] = False
        if self._prev_q_raw is not None:
            self._prev_q_raw[j] = math.nan   # no jump check across the re-zeroing
        self.velocity.reset([j])

    def reset_checks(self) -> None:
        """After an accepted fault reset: velocity history and freeze counts start again."""
        self.velocity.reset()
        self._freeze_cycles = [0, 0, 0]

    # ------------------------------------------------------------------ position checks
    def position_checks(self, fb: Feedback, for_reset: bool = False) -> list[tuple[str, str, int]]:
        """Switch and hard-limit consistency of homed joints (for a reset also of the joints
        these very checks un-homed, on their last calibration): (cause, kind, joint) each."""
        out: list[tuple[str, str, int]] = []
        h, lim, sf = self._arm.homing, self._arm.limits, self._safety
        qs, homed, lo_hard, hi_hard = self.q.tolist(), self.homed, self._hard_lo, self._hard_hi
        for j in range(3):
            if not (homed[j] or (for_reset and self.calibration_kept[j])):
                continue
            q = qs[j]
            if q < lo_hard[j] or q > hi_hard[j]:
                out.append((f"joint {j + 1} reads {q:.4f} rad, beyond its span "
                            f"[{lim.hard_min_rad[j]:.4f}, {lim.hard_max_rad[j]:.4f}] rad", "hard_limit", j + 1))
            if fb.home_switch[j]:
                lo = min(h.switch_edge_rad[j], h.switch_edge_rad[j] + h.search_direction[j] * h.switch_width_rad[j])
                hi = lo + h.switch_width_rad[j]
                if q < lo - sf.switch_check_margin_rad or q > hi + sf.switch_check_margin_rad:
                    out.append((f"joint {j + 1} home switch closed at {q:.4f} rad; it closes only over "
                                f"[{lo:.4f}, {hi:.4f}] rad", "home_switch", j + 1))
        return out

    def reset_causes(self) -> tuple[str, ...]:
        """Descriptions of latched causes still present (RESET is refused while any is)."""
        fb = self.fb
        if fb is None:
            return (self.read_error or "no reply from the device",)
        causes = []
        if fb.estop_input:
            causes.append("the EMERGENCY button is still pressed: release it")
        if fb.faults:
            causes.append("the device still latches " + ", ".join(sorted(fb.faults)))
        causes.extend(msg for msg, _, _ in self.position_checks(fb, for_reset=True))
        return tuple(causes)

    def unhomed_reasons(self) -> Sequence[str]:
        """Why the un-homed joints lost their zero, each once, sorted."""
        return unhomed_reasons(self.unhomed_why, self.homed)


def unhomed_reasons(unhomed_why: Sequence[str], homed: Sequence[bool]) -> list[str]:
    """Why the un-homed joints lost their zero, each once, sorted (``Measurement.unhomed_reasons``
    of these values)."""
    return sorted({w for w, h in zip(unhomed_why, homed) if w and not h})
