"""The safety state machine: ONE transition table, the fault catalogue and the safety settings.

States (``State``; the telemetry stores the integer code):

    DISABLED  power off, outputs zero.  Where the daemon starts and where a reset leads.
    ENABLED   power on, holding the pose measured when it was entered (hold law).
    HOMING    the homing sequence is moving one joint at a time.
    RUNNING   approach to the trajectory start, then tracking with the chosen controller.
    STOPPING  a controlled stop along a braking profile, PD holding; ends in ENABLED (category 2)
              or FAULT (category 1).
    FAULT     latched: power off, outputs zero.  Only ``reset`` leaves it, to DISABLED.
    ESTOP     latched emergency stop: as FAULT, and the device was told to latch its e-stop.
    COMMISSIONING  power on, no law: bounded open-loop pulses measure the motor directions
              (daemon/commission.py); entered only from DISABLED, ends in DISABLED.  Every fault
              powers off at once (a controlled stop needs the very direction being measured).

Rules (enforced here, tested by hypothesis over random event sequences):

- every (state, event) pair is either in :data:`TRANSITIONS` or refused;
- RUNNING is entered only when every joint is homed (absolute encoders count as homed);
- FAULT and ESTOP are left only by RESET, only when no latched cause is still present, and only
  to DISABLED: a reset never starts motion; motion needs a fresh ``start`` afterwards;
- ENABLED is always entered holding the *measured* pose (the loop captures it on entry);
- a category-0 fault powers off in the same cycle; a category-1 fault stops along the braking
  profile and then powers off (a second, different category-1 fault while stopping powers off at
  once; a repeat of a soft-limit breach or of overruns being braked for is not a new fault, any
  other repeat means the braking law itself failed: "controlled stop failed", power off);
  category 2 (operator stop, finished trajectory, a start that did not settle) stops and keeps holding.

See docs/safety.md for the table in prose and every fault with its category.
"""
from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field

from config.schema import spec
from daemon.commission import CommissionSettings
from daemon.operator import FaultRecord

Vec3 = tuple[float, float, float]


class State(enum.IntEnum):
    """Safety states; the integer is the telemetry code."""

    DISABLED = 0
    ENABLED = 1
    HOMING = 2
    RUNNING = 3
    STOPPING = 4
    FAULT = 5
    ESTOP = 6
    COMMISSIONING = 7


#: States with axis power on.
POWERED = frozenset({State.ENABLED, State.HOMING, State.RUNNING, State.STOPPING, State.COMMISSIONING})
#: Latched states: only RESET leaves them.
LATCHED = frozenset({State.FAULT, State.ESTOP})
#: Fault kinds expected to persist while braking for them: a joint beyond its soft limit is still
#: beyond it (and moving outward) in the first braking cycles, a loaded machine is still late.
#: Any other kind repeating while STOPPING means the braking law itself failed.
PERSIST_WHILE_BRAKING = frozenset({"soft_limit", "overruns"})
#: The cause prefix of a repeat that made the controlled stop fail.
STOP_FAILED = "controlled stop failed: "


class Event(enum.Enum):
    """Inputs of the state machine: operator requests and what the loop detects."""

    START = "start"            # operator: power on and hold
    STOP = "stop"              # operator: controlled stop (category 2); from ENABLED power off
    HOME = "home"              # operator: run the homing sequence
    RUN = "run"                # operator: approach and track a trajectory
    RESET = "reset"            # operator: leave FAULT/ESTOP for DISABLED
    ESTOP = "estop"            # operator or e-stop input
    FAULT0 = "fault0"          # category-0 fault detected
    FAULT1 = "fault1"          # category-1 fault detected
    STOP2 = "stop2"            # category-2 stop: trajectory finished, or its start did not settle
    STOPPED = "stopped"        # the braking profile has ended (the loop reports it)
    HOMING_DONE = "homing_done"
    COMMISSION = "commission"  # operator: measure the motor directions (scorbotctl commission)
    COMMISSION_DONE = "commission_done"   # the pulses are over (or refused): power off


S, E = State, Event

#: THE transition table.  A pair not listed is refused (the state does not change).  Guards:
#: RUN needs every joint homed; RESET needs every latched cause gone; STOPPED goes to FAULT
#: instead of ENABLED when the stop was for a category-1 fault (see :meth:`SafetyMachine.handle`).
TRANSITIONS: dict[tuple[State, Event], State] = {
    (S.DISABLED, E.START): S.ENABLED,
    (S.DISABLED, E.ESTOP): S.ESTOP,
    (S.DISABLED, E.FAULT0): S.FAULT,
    (S.DISABLED, E.FAULT1): S.FAULT,
    (S.DISABLED, E.COMMISSION): S.COMMISSIONING,

    # No controlled stop while commissioning: braking needs the motor direction it measures.
    (S.COMMISSIONING, E.COMMISSION_DONE): S.DISABLED,
    (S.COMMISSIONING, E.STOP): S.DISABLED,
    (S.COMMISSIONING, E.ESTOP): S.ESTOP,
    (S.COMMISSIONING, E.FAULT0): S.FAULT,
    (S.COMMISSIONING, E.FAULT1): S.FAULT,

    (S.ENABLED, E.STOP): S.DISABLED,
    (S.ENABLED, E.HOME): S.HOMING,
    (S.ENABLED, E.RUN): S.RUNNING,
    (S.ENABLED, E.ESTOP): S.ESTOP,
    (S.ENABLED, E.FAULT0): S.FAULT,
    (S.ENABLED, E.FAULT1): S.STOPPING,

    (S.HOMING, E.STOP): S.STOPPING,
    (S.HOMING, E.STOP2): S.STOPPING,
    (S.HOMING, E.HOMING_DONE): S.ENABLED,
    (S.HOMING, E.ESTOP): S.ESTOP,
    (S.HOMING, E.FAULT0): S.FAULT,
    (S.HOMING, E.FAULT1): S.STOPPING,

    (S.RUNNING, E.STOP): S.STOPPING,
    (S.RUNNING, E.STOP2): S.STOPPING,
    (S.RUNNING, E.ESTOP): S.ESTOP,
    (S.RUNNING, E.FAULT0): S.FAULT,
    (S.RUNNING, E.FAULT1): S.STOPPING,

    (S.STOPPING, E.STOP): S.STOPPING,
    (S.STOPPING, E.STOP2): S.STOPPING,
    (S.STOPPING, E.STOPPED): S.ENABLED,
    (S.STOPPING, E.ESTOP): S.ESTOP,
    (S.STOPPING, E.FAULT0): S.FAULT,
    (S.STOPPING, E.FAULT1): S.FAULT,

    (S.FAULT, E.RESET): S.DISABLED,
    (S.FAULT, E.ESTOP): S.ESTOP,
    (S.FAULT, E.FAULT0): S.FAULT,
    (S.FAULT, E.FAULT1): S.FAULT,

    (S.ESTOP, E.RESET): S.DISABLED,
    (S.ESTOP, E.ESTOP): S.ESTOP,
    (S.ESTOP, E.FAULT0): S.ESTOP,
    (S.ESTOP, E.FAULT1): S.ESTOP,
}


@dataclass(frozen=True)
class FaultSpec:
    """A fault kind: IEC 60204-1 stop category, what it means, what the operator should do."""

    category: int
    meaning: str
    remedy: str


#: Every fault the daemon latches.  Category 2 stops are not faults (nothing latches).
FAULTS: dict[str, FaultSpec] = {
    "driver_timeout": FaultSpec(0, "the device did not answer for longer than safety.driver_miss_span_s",
                                "check the cable and the device's power; on a loaded host grant the loop "
                                "SCHED_FIFO and locked memory (loop.realtime_priority, loop.lock_memory, the unit's "
                                "LimitRTPRIO/LimitMEMLOCK); the deadlines are the driver's reply_timeout_s / "
                                "sync_reply_timeout_s and max_consecutive_misses; then reset"),
    "driver_io": FaultSpec(0, "the device link failed", "check the port or bus, then reset"),
    "device_fault": FaultSpec(0, "the device latched a fault (watchdog, amplifier, over-current, encoder, heartbeat)",
                              "remove the cause, then reset (reset clears the device latch)"),
    "encoder_jump": FaultSpec(0, "an encoder moved more in one cycle than the joint can", "check the encoder wiring, then reset"),
    "encoder_freeze": FaultSpec(0, "a large drive command and no encoder count change",
                                "check the encoder and the motor (the gains if the cause says the drive changed sign), "
                                "then reset"),
    "home_switch": FaultSpec(0, "a home switch closed far from where a homed joint expects it",
                             "check the switch and re-home after reset"),
    "hard_limit": FaultSpec(0, "a homed joint is beyond its mechanical span", "move the joint inside its span by hand, then reset"),
    "estop_input": FaultSpec(0, "the EMERGENCY button chain is open", "release the button, then reset"),
    "operator_estop": FaultSpec(0, "an operator asked for an emergency stop", "reset when safe"),
    "nonfinite_feedback": FaultSpec(0, "the device reported a non-finite angle", "check the driver, then reset"),
    "nonfinite_output": FaultSpec(0, "the drive command was not finite", "report a bug; reset"),
    "internal": FaultSpec(0, "an unexpected error in the control cycle or a controller (a bug)",
                          "report it with the daemon's log; reset"),
    "following_error": FaultSpec(1, "a joint left its following-error band", "check the load and the gains, then reset"),
    "soft_limit": FaultSpec(1, "a joint passed its soft position limit moving outward", "reset, start, and run inward"),
    "controller_diverged": FaultSpec(1, "the tracking controller diverged", "reset; check the controller settings"),
    "overruns": FaultSpec(1, "too many consecutive cycles missed their deadline", "reduce the load on the machine, then reset"),
    "server_lost": FaultSpec(1, "the service's server process ended (operator socket, telemetry writer)",
                             "systemd restarts the service; then reset"),
    "homing_failed": FaultSpec(1, "homing did not find or leave a home switch in time", "check the switch, then reset and home"),
}


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the sanity checks, watchdogs, limit chain, stops and homing.

    Joint-wise tuples are (base, shoulder, elbow).
    """

    following_error_floor_rad: Vec3 = spec((0.3, 0.3, 0.3), gt=0.0, le=1.0,
                                           doc="following-error limit at standstill (LinuxCNC min_ferror)")
    following_error_gain_s: Vec3 = spec((1.5, 1.5, 1.5), ge=0.0, le=10.0,
                                        doc="growth of the following-error limit per |q'_d| [s]: limit = floor + gain |q'_d|")
    encoder_jump_factor: float = spec(5.0, gt=1.0, le=100.0,
                                      doc="an angle change beyond factor * v_max * period (+ the floor) in one cycle is a jump")
    encoder_jump_floor_rad: float = spec(0.002, ge=0.0, le=0.1,
                                         doc="added to the jump threshold so quantisation and noise never trip it")
    encoder_freeze_s: float = spec(0.1, gt=0.0, le=10.0,
                                   doc="time with |u - G^(q)| large and no count change that makes a freeze (at least 2 cycles)")
    encoder_freeze_u: float = spec(0.4, gt=0.0, le=1.0,
                                   doc="|u - G^(q)| [-] (drive beyond gravity holding) counted as large for the freeze check")
    velocity_limit_factor: float = spec(1.2, ge=1.0, le=3.0,
                                        doc="above factor * v_max the limit chain removes drive pushing faster")
    stop_deceleration_fraction: float = spec(0.8, gt=0.0, le=1.0,
                                             doc="braking deceleration as a fraction of a_max")
    stop_settle_s: float = spec(0.2, ge=0.0, le=10.0, doc="hold after the braking profile before the stop counts as done")
    soft_limit_margin_rad: float = spec(0.01, ge=0.0, le=0.5,
                                        doc="beyond a soft limit by more than this while moving outward is a fault")
    soft_limit_deadband_rad_s: float = spec(0.02, ge=0.0, le=1.0,
                                            doc="outward speed that counts as moving for the soft-limit fault "
                                                "(velocity noise of an arm resting on its end stop does not)")
    hard_limit_margin_rad: float = spec(0.02, ge=0.0, le=0.5,
                                        doc="a homed joint reading beyond its mechanical span by more than this is a fault")
    switch_check_margin_rad: float = spec(0.05, ge=0.0, le=1.0,
                                          doc="a homed joint's switch may close only this close to its expected span")
    approach_speed_fraction: float = spec(0.3, gt=0.0, le=1.0,
                                          doc="approach move to the trajectory start: fraction of v_max and a_max")
    start_position_tolerance_rad: float = spec(0.0008, gt=0.0, le=0.2,
                                               doc="settled start: every joint this close to the trajectory's start ...")
    start_velocity_tolerance_rad_s: float = spec(0.05, gt=0.0, le=1.0,
                                                 doc="... and no faster than this plus one encoder count per sample interval ...")
    start_settled_s: float = spec(0.1, ge=0.0, le=10.0, doc="... without a break for this long before tracking begins")
    start_settle_timeout_s: float = spec(10.0, gt=0.0, le=120.0,
                                         doc="after the approach's planned end, the time the arm has to settle; "
                                             "then the run is refused with the reason (category-2 stop)")
    driver_miss_span_s: float = spec(0.03, ge=0.0, le=1.0,
                                     doc="failed driver calls latch driver_timeout only once no reply came for this "
                                         "long; the cycles in between reuse the last sample (keep it under the "
                                         "device watchdog, 50 ms) [s]; 0: the first failed call")
    commission: CommissionSettings = spec(default_factory=CommissionSettings,
                                          doc="limits of scorbotctl commission (daemon/commission.py)")
    homing_accel_rad_s2: float = spec(0.5, gt=0.0, le=10.0, doc="acceleration of the homing velocity ramps")
    homing_backoff_max_rad: float = spec(0.2, gt=0.0, le=1.0,
                                         doc="back-off travel (and travel off a switch closed at start) after which homing fails")
    homing_ready_speed_fraction: float = spec(0.3, gt=0.0, le=1.0,
                                              doc="move to the ready pose after homing: fraction of v_max and a_max")

    def freeze_window_cycles(self, period_s: float) -> int:
        """``encoder_freeze_s`` in whole cycles of ``period_s`` (at least 2)."""
        return max(2, math.ceil(self.encoder_freeze_s / period_s - 1e-9))

    def following_error_limit(self, joint: int, qd_ref: float) -> float:
        """The following-error limit [rad] of ``joint`` (0-based) at reference speed ``qd_ref`` [rad/s]."""
        return self.following_error_floor_rad[joint] + self.following_error_gain_s[joint] * abs(qd_ref)


@dataclass(frozen=True)
class Transition:
    """The outcome of one event: accepted or refused, the states before and after, why."""

    accepted: bool
    before: State
    after: State
    message: str = ""


@dataclass
class SafetyMachine:
    """The state, the latched faults and the category of the stop in progress.

    Pure logic: the loop feeds events and acts on the resulting state (outputs, profiles).
    """

    state: State = State.DISABLED
    faults: list[FaultRecord] = field(default_factory=list)
    stop_category: int | None = None      # 1 or 2 while STOPPING
    stop_reason: str = ""

    def handle(self, event: Event, *, homed: tuple[bool, ...] = (False, False, False),
               causes_present: tuple[str, ...] = (), reason: str = "") -> Transition:
        """Apply ``event``.  ``homed`` guards RUN; ``causes_present`` (descriptions of latched
        causes still there) guards RESET; ``reason`` names a stop.  Refused events change nothing."""
        before = self.state
        target = TRANSITIONS.get((before, event))
        if target is None:
            return Transition(False, before, before, self.refusal(event, homed))
        if event is Event.RUN and not all(homed):
            missing = ", ".join(str(j + 1) for j, h in enumerate(homed) if not h)
            return Transition(False, before, before, f"joint(s) {missing} not homed: run scorbotctl home first")
        if event is Event.RESET and causes_present:
            return Transition(False, before, before,
                              f"state {before.name}: cannot reset while the cause is present: "
                              f"{'; '.join(causes_present)}")
        if event is Event.STOPPED and self.stop_category == 1:
            target = State.FAULT
        if target is State.STOPPING and before is not State.STOPPING:
            self.stop_category = 1 if event is Event.FAULT1 else 2
            self.stop_reason = reason or event.value
        elif target is State.STOPPING and event is Event.FAULT1:
            self.stop_category = 1
        if target is not State.STOPPING:
            self.stop_category = None
        if event is Event.RESET:
            self.faults.clear()
            self.stop_reason = ""
        self.state = target
        return Transition(True, before, target, reason)

    def is_repeat(self, kind: str, joint: int | None) -> bool:
        """True when a fault of ``kind`` on ``joint`` is already being acted on: latched (FAULT,
        ESTOP), or being braked for (STOPPING) and of a kind in :data:`PERSIST_WHILE_BRAKING`.
        A repeat is not a new fault: the soft-limit breach that started a stop is still there in
        the braking cycles and must not power off at once."""
        if self.state is State.STOPPING and kind not in PERSIST_WHILE_BRAKING:
            return False
        if self.state not in LATCHED and self.state is not State.STOPPING:
            return False
        return self._latched(kind, joint)

    def _latched(self, kind: str, joint: int | None) -> bool:
        return any(f.kind == kind and f.joint == joint for f in self.faults)

    def latch(self, record: FaultRecord) -> Transition:
        """Record a fault and apply its category's event (ESTOP for the e-stop kinds).  A repeat
        (:meth:`is_repeat`) changes nothing and is reported as not accepted.  The same kind and
        joint again while braking for it (not a repeat: the braking law failed) is recorded with
        the cause prefixed :data:`STOP_FAILED`; as a second category-1 fault it powers off."""
        if self.is_repeat(record.kind, record.joint):
            return Transition(False, self.state, self.state, f"{record.kind} already latched")
        if self.state is State.STOPPING and self._latched(record.kind, record.joint):
            self.faults.append(dataclasses.replace(record, cause=STOP_FAILED + record.cause))
        elif not self._latched(record.kind, record.joint):
            self.faults.append(record)
        if record.kind in ("estop_input", "operator_estop"):
            return self.handle(Event.ESTOP, reason=record.cause)
        return self.handle(Event.FAULT0 if record.category == 0 else Event.FAULT1, reason=record.cause)

    def already_holds(self, event: Event) -> str | None:
        """What to tell the operator when the state ``event`` asks for already holds (the
        command then succeeds without changing anything), else None.  Start when powered and
        holding; stop when powered off (DISABLED, or latched in FAULT/ESTOP); reset when nothing
        is latched; estop when already in ESTOP."""
        st = self.state
        if event is Event.START and st is State.ENABLED:
            return "already ENABLED (powered and holding): nothing to do"
        if event is Event.STOP and st is State.DISABLED:
            return "already DISABLED (stopped and powered off): nothing to do"
        if event is Event.STOP and st in LATCHED:
            return f"already stopped: state {st.name}, outputs off; run scorbotctl reset when safe"
        if event is Event.RESET and st in (State.DISABLED, State.ENABLED):
            return f"state {st.name}: no latched fault, nothing to reset"
        if event is Event.ESTOP and st is State.ESTOP:
            return "already in ESTOP (latched, outputs off); run scorbotctl reset when safe"
        return None

    def refusal(self, event: Event, homed: tuple[bool, ...]) -> str:
        """Why ``event`` is not allowed now, and what to do instead."""
        st = self.state
        if st in LATCHED:
            cause = self.faults[0].describe() if self.faults else "no cause recorded"
            return f"state {st.name} ({cause}): run scorbotctl reset"
        if event is Event.RESET:
            return f"state {st.name}: nothing to reset (reset only leaves FAULT or ESTOP)"
        if st is State.DISABLED:
            if event is Event.STOP:
                return "state DISABLED: already stopped and powered off"
            return f"state DISABLED: run scorbotctl start first (power on and hold)"
        if st is State.ENABLED and event is Event.START:
            return "state ENABLED: already powered and holding"
        if st in (State.HOMING, State.RUNNING, State.STOPPING, State.COMMISSIONING):
            return f"state {st.name}: busy; wait for it to end or run scorbotctl stop"
        if event is Event.COMMISSION:
            return f"state {st.name}: commission only from DISABLED: run scorbotctl stop first"
        return f"state {st.name}: {event.value} is not allowed"


def refusal_in(state: State, faults: tuple[FaultRecord, ...], event: Event, homed: tuple[bool, ...]) -> str | None:
    """Why ``event`` would be refused in ``state`` (a published status), None when it may be
    taken: the service refuses a request the state cannot accept before any expensive work
    (the loop decides again when it takes it)."""
    machine = SafetyMachine(state=state, faults=list(faults))
    if TRANSITIONS.get((state, event)) is None:
        return machine.refusal(event, homed)
    if event is Event.RUN and not all(homed):
        missing = ", ".join(str(j + 1) for j, h in enumerate(homed) if not h)
        return f"joint(s) {missing} not homed: run scorbotctl home first"
    return None


__all__ = ["State", "Event", "TRANSITIONS", "POWERED", "LATCHED", "PERSIST_WHILE_BRAKING", "STOP_FAILED", "FAULTS", "FaultSpec", "SafetyConfig",
           "SafetyMachine", "Transition", "refusal_in"]
