"""The simulated Scorbot hardware: one source of truth for the loopback driver and both emulators.

:class:`SimArm` is the arm *plus* the generic part of a device box (protocols.md "Box behaviour"):

- physics: the plant of :mod:`controller.plant_model` integrated with RK4 under a zero-order hold
  on the applied output, rigid end stops at ``arm.limits.hard_min_rad``/``hard_max_rad``;
- sensors: incremental (or absolute) encoder counts, home microswitches, the e-stop input;
- device rules: outputs clamped to +-1 and applied as 0 on disabled axes, a watchdog that zeroes
  and disables the outputs and latches "watchdog" when commands stop, an over-current latch on a
  stalled joint, the e-stop latch, enable refused while anything is latched or the input is
  pressed, clear that only clears latches whose cause is gone and never enables anything;
- fault injection (:class:`FaultInjection`), switchable at run time.

Time is the device's own: :meth:`SimArm.advance_to` integrates up to a time the caller chooses
(the loopback driver passes its injected clock, the emulators the monotonic clock), so a
simulated clock makes every run deterministic.  Device rules that fire between two calls
(watchdog, over-current) fire at the right simulated instant, not at the next call.

Units: q [rad], q' [rad/s], time [s], outputs u in the normalised drive scale [-].  Joints are
1-based in every method argument (``zero((2, 3))``) and 0-based in arrays.

Thread safety: every public method takes one re-entrant lock, so an emulator thread may advance
the arm while a test thread injects faults or reads ``q_true``.
"""
from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from config.schema import spec
from controller import plant_model
from controller.arm import ArmConfig
from controller.plant_model import Plant
from controller.plants import PlantOptions, plant_pair
from drivers.base import clamp_finite

Vec3 = tuple[float, float, float]

#: Integration interval that ``SimArmOptions.substeps`` refers to [s] (the paper's h).
REFERENCE_INTERVAL_S = 0.01

_TIME_EPS_S = 1e-12


@dataclass(frozen=True)
class SimArmOptions:
    """How the simulated hardware behaves.  Built with ``config.schema.build`` (limits below).

    The default park pose lies before every home switch in its search direction (with the
    shipped arm config: switch edges (0, 1.0, -1.2) rad, search directions (+1, +1, -1)), so
    homing from power-up finds every switch.
    """

    initial_q_rad: Vec3 = spec((-0.3, 0.2, -0.6), ge=-math.pi, le=math.pi,
                               doc="pose at power-up [rad]; clamped into the end stops")
    absolute_encoders: bool = spec(False, doc="counts referenced to the paper frame (no homing needed)")
    substeps: int = spec(10, ge=1, le=1000, doc="RK4 steps per 10 ms of integration (scaled with the span)")
    max_step_s: float = spec(0.002, gt=0.0, le=0.01, doc="longest RK4 step [s]")
    noise_counts: float = spec(0.0, ge=0.0, le=1000.0, doc="standard deviation of Gaussian count noise")
    seed: int = spec(0, ge=0, doc="seed of the count noise")
    switch_offset_rad: Vec3 = spec((0.0, 0.0, 0.0), ge=-1.0, le=1.0,
                                   doc="home switches mis-placed by this much relative to arm.homing.switch_edge_rad")
    watchdog_timeout_s: float = spec(0.05, gt=0.0, le=10.0,
                                     doc="device watchdog: no command for this long while enabled trips it")
    overcurrent_u: float = spec(0.6, gt=0.0, le=1.0,
                                doc="|u| above this on a stalled joint (locked rotor or end stop) ...")
    overcurrent_after_s: float = spec(0.3, gt=0.0, le=60.0, doc="... for this long latches 'overcurrent'")
    plant: PlantOptions = field(default_factory=PlantOptions,
                                metadata={"doc": "the arm's own plant, apart from the controllers' model "
                                                 "(controller/plants.py)"})
    motor_direction: tuple[int, int, int] = spec((1, 1, 1),
                                                 doc="the wiring: +1 where a positive device output drives the "
                                                     "joint toward a positive angle, -1 where it drives it back")

    def __post_init__(self) -> None:
        if any(isinstance(d, bool) or d not in (-1, 1) for d in self.motor_direction):
            raise ValueError("motor_direction entries must be +1 or -1")

    @property
    def step_s(self) -> float:
        """The RK4 step the arm aims for [s]: min(10 ms / substeps, max_step_s)."""
        return min(REFERENCE_INTERVAL_S / self.substeps, self.max_step_s)


@dataclass
class FaultInjection:
    """Faults switchable at run time (tests of the drivers and of the daemon).

    Arrays are indexed by joint - 1; the helper methods take 1-based joints.  Every field may be
    set directly; the helpers only make tests read better.

    Attributes:
        frozen: per joint, the encoder count holds the value it had when it froze.
        count_jump: per joint, a pending one-shot delta [counts]; the next ``counts()`` adds it
            to the counter for good (a glitch that lost or gained counts) and resets it to 0.
        drop_replies: replies to drop: a count that each dropped reply decrements, or "all".
            The loopback driver turns a drop into a ``TimeoutError`` from ``read()``; the
            emulators simply do not answer.  Consumers call :meth:`take_drop`.
        stalled: per joint, a locked rotor: the joint's velocity is held at 0 (with
            |u| > overcurrent_u for overcurrent_after_s the device latches "overcurrent").
        estop_pressed: the EMERGENCY button is pressed (latches "estop" while pressed).
        switch_forced: per joint, None = the real switch, True = forced closed, False = forced open.
        amplifier_fault: an amplifier reports a fault (latches "amplifier" while set).
        encoder_error: the encoder interface reports an error (latches "encoder" while set).
        heartbeat_stopped: a networked device (the CAN DAQ emulator) stops its heartbeat.
    """

    frozen: list[bool] = field(default_factory=lambda: [False, False, False])
    count_jump: list[int] = field(default_factory=lambda: [0, 0, 0])
    drop_replies: int | Literal["all"] = 0
    stalled: list[bool] = field(default_factory=lambda: [False, False, False])
    estop_pressed: bool = False
    switch_forced: list[bool | None] = field(default_factory=lambda: [None, None, None])
    amplifier_fault: bool = False
    encoder_error: bool = False
    heartbeat_stopped: bool = False

    # -- helpers (1-based joints) -----------------------------------------------------------
    def freeze(self, joint: int, on: bool = True) -> None:
        """Freeze (or release) the encoder of ``joint``."""
        self.frozen[_index(joint)] = on

    def jump(self, joint: int, delta_counts: int) -> None:
        """Make the counter of ``joint`` jump by ``delta_counts`` once."""
        self.count_jump[_index(joint)] += int(delta_counts)

    def drop(self, replies: int | Literal["all"] = 1) -> None:
        """Drop the next ``replies`` replies (or all of them until :meth:`stop_dropping`)."""
        if replies != "all" and (isinstance(replies, bool) or not isinstance(replies, int) or replies < 0):
            raise ValueError(f"drop_replies must be a count >= 0 or 'all', got {replies!r}")
        self.drop_replies = replies

    def stop_dropping(self) -> None:
        self.drop_replies = 0

    def take_drop(self) -> bool:
        """True if this reply is to be dropped (and count it)."""
        if self.drop_replies == "all":
            return True
        if self.drop_replies > 0:
            self.drop_replies -= 1
            return True
        return False

    def stall(self, joint: int, on: bool = True) -> None:
        """Lock (or free) the rotor of ``joint``."""
        self.stalled[_index(joint)] = on

    def press_estop(self) -> None:
        self.estop_pressed = True

    def release_estop(self) -> None:
        self.estop_pressed = False

    def force_switch(self, joint: int, closed: bool | None) -> None:
        """Force the home switch of ``joint`` closed (True), open (False) or back to real (None)."""
        self.switch_forced[_index(joint)] = closed

    def reset(self) -> None:
        """Remove every injected fault (pending count jumps included)."""
        fresh = FaultInjection()
        for name in fresh.__dataclass_fields__:
            setattr(self, name, getattr(fresh, name))


_NO_FAULTS: frozenset[str] = frozenset()


def _index(joint: int) -> int:
    if isinstance(joint, bool) or not isinstance(joint, int) or not 1 <= joint <= 3:
        raise ValueError(f"joint must be 1, 2 or 3, got {joint!r}")
    return joint - 1


class SimArm:
    """The simulated arm and device box.  See the module docstring for the rules.

    Args:
        arm: geometry, end stops, encoders (counts per rad, direction) and home switches.
        options: simulation and device options.
        plant: the true plant; default the one ``options.plant`` names (``nominal``: the nominal
            parameters of ``arm.plant_variant``).
        load: the plant while the payload is carried; default the load set of ``options.plant``.
        t0_s: the device time at power-up [s].
    """

    def __init__(self, arm: ArmConfig, options: SimArmOptions = SimArmOptions(),
                 plant: Plant | None = None, load: Plant | None = None,
                 t0_s: float = 0.0) -> None:
        self.arm = arm
        self.options = options
        default_plant, default_load = plant_pair(options.plant, arm.plant_variant)
        self._plant = plant or default_plant
        self._load = load or default_load
        self._params = self._plant
        self._payload = False
        self._lock = threading.RLock()
        self._rng = np.random.default_rng(options.seed)
        lim = arm.limits
        self._lo = tuple(float(v) for v in lim.hard_min_rad)
        self._hi = tuple(float(v) for v in lim.hard_max_rad)
        self._lo_array, self._hi_array = np.array(self._lo), np.array(self._hi)  # for the compiled RK4
        self._step_s = options.step_s     # options are frozen: the property once, not every cycle
        # Home switch spans [lo, hi] per joint (options and arm are frozen): computed as switches()
        # used to compute them on every call, so the same floats.
        h = arm.homing
        spans = []
        for j in range(3):
            edge = h.switch_edge_rad[j] + options.switch_offset_rad[j]
            other = edge + h.search_direction[j] * h.switch_width_rad[j]
            spans.append((min(edge, other), max(edge, other)))
        self._switch_spans = tuple(spans)
        self._q = [min(self._hi[j], max(self._lo[j], float(options.initial_q_rad[j]))) for j in range(3)]
        self._qd = [0.0, 0.0, 0.0]
        self._t = float(t0_s)
        enc = arm.encoders
        self._scale = tuple(enc.counts_per_rad[j] * enc.direction[j] for j in range(3))
        # counts = round(q * scale) - offset; an incremental counter reads 0 at power-up
        self._offset = [0, 0, 0] if options.absolute_encoders else list(self._raw_counts())
        self._held = [r - o for r, o in zip(self._raw_counts(), self._offset)]
        self._requested = [0.0, 0.0, 0.0]
        self._applied = [0.0, 0.0, 0.0]      # the device output (duty / DAC scale), before the wiring
        self._wiring = np.array(options.motor_direction, dtype=np.float64)   # device output -> joint drive
        self._drive_of: list[float] | None = None     # the _applied list that _drive_array is of
        self._drive_array = np.zeros(3)
        self._enabled = False
        self._latched: set[str] = set()
        self._last_feed_s = self._t
        self._stall_time_s = [0.0, 0.0, 0.0]
        self._watchdog_timeout_s = options.watchdog_timeout_s
        self.faults = FaultInjection()

    # -- state for tests and drivers --------------------------------------------------------
    @property
    def time_s(self) -> float:
        """The device time [s]."""
        return self._t

    @property
    def q_true(self) -> np.ndarray:
        """The true joint angles [rad] (a copy)."""
        with self._lock:
            return np.array(self._q)

    @property
    def qd_true(self) -> np.ndarray:
        """The true joint velocities [rad/s] (a copy)."""
        with self._lock:
            return np.array(self._qd)

    @property
    def enabled(self) -> tuple[bool, bool, bool]:
        with self._lock:
            self._sync_latches()
            return (self._enabled,) * 3  # type: ignore[return-value]

    @property
    def applied(self) -> Vec3:
        """The output the device applies now, in the u scale [-]."""
        with self._lock:
            self._sync_latches()
            return tuple(self._applied)  # type: ignore[return-value]

    @property
    def latched(self) -> frozenset[str]:
        """Latched faults, names from ``drivers.base.DEVICE_FAULTS``."""
        with self._lock:
            self._sync_latches()
            return frozenset(self._latched) if self._latched else _NO_FAULTS

    @property
    def estop_input(self) -> bool:
        """The EMERGENCY button is pressed right now."""
        return self.faults.estop_pressed

    @property
    def payload(self) -> bool:
        return self._payload

    @property
    def params(self) -> Plant:
        """The plant in force (without or with the load)."""
        return self._params

    @property
    def watchdog_timeout_s(self) -> float:
        return self._watchdog_timeout_s

    @watchdog_timeout_s.setter
    def watchdog_timeout_s(self, value: float) -> None:
        v = float(value)
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"watchdog_timeout_s must be a positive number of seconds, got {value!r}")
        with self._lock:
            self._watchdog_timeout_s = v

    # -- sensors -----------------------------------------------------------------------------
    def counts(self) -> tuple[int, int, int]:
        """Encoder counts: round(q * counts_per_rad * direction) relative to the encoder zero
        (absolute encoders: relative to the paper's frame until zeroed), with the configured
        noise, frozen joints holding their last value and pending count jumps applied."""
        with self._lock:
            raw = self._raw_counts()
            f = self.faults
            if not (f.count_jump[0] or f.count_jump[1] or f.count_jump[2] or f.frozen[0] or f.frozen[1]
                    or f.frozen[2]):
                # No injected fault (every cycle of a normal run): the loop below without branches.
                # One draw of three normals is the same numbers as three single draws.
                off = self._offset
                c = [raw[0] - off[0], raw[1] - off[1], raw[2] - off[2]]
                if self.options.noise_counts > 0.0:
                    noise = self._rng.normal(0.0, self.options.noise_counts, 3).tolist()
                    c = [c[j] + int(round(noise[j])) for j in range(3)]
                self._held = c
                return c[0], c[1], c[2]
            out = []
            for j in range(3):
                if self.faults.count_jump[j]:
                    self._offset[j] -= int(self.faults.count_jump[j])
                    self.faults.count_jump[j] = 0
                if self.faults.frozen[j]:
                    out.append(self._held[j])
                    continue
                c = raw[j] - self._offset[j]
                if self.options.noise_counts > 0.0:
                    c += int(round(self._rng.normal(0.0, self.options.noise_counts)))
                self._held[j] = c
                out.append(c)
            return tuple(out)  # type: ignore[return-value]

    def switches(self) -> tuple[bool, bool, bool]:
        """Home switches: closed over [edge, edge + search_direction * width] of ``arm.homing``
        (shifted by ``switch_offset_rad``), or as forced by the fault injection."""
        with self._lock:
            return self._switches()

    def sample(self) -> tuple[tuple[int, int, int], tuple[bool, bool, bool], bool, tuple[bool, bool, bool],
                              frozenset[str], float, Vec3, Vec3]:
        """What a device reports in one reply, under one lock: (:meth:`counts`, :meth:`switches`,
        :attr:`estop_input`, :attr:`enabled`, :attr:`latched`, :attr:`time_s`, :attr:`applied`,
        the true velocities [rad/s]).  Same values (and the same count-noise draws) as those
        calls one after the other."""
        with self._lock:
            self._sync_latches()
            f = self.faults
            e = self._enabled
            return (self.counts(), self._switches(), f.estop_pressed, (e, e, e),
                    frozenset(self._latched) if self._latched else _NO_FAULTS, self._t,
                    tuple(self._applied), tuple(self._qd))  # type: ignore[return-value]

    # -- device rules -------------------------------------------------------------------------
    def command(self, u: Sequence[float]) -> None:
        """Request output ``u`` [-] per joint (clamped to +-1; non-finite -> 0); feeds the watchdog.
        Disabled axes apply 0.

        Raises:
            ValueError: ``u`` does not have three entries.
        """
        if len(u) != 3:
            raise ValueError(f"a command needs 3 outputs, got {len(u)}")
        req = [clamp_finite(float(u[0]), 1.0), clamp_finite(float(u[1]), 1.0), clamp_finite(float(u[2]), 1.0)]
        with self._lock:
            self._sync_latches()
            self._requested = req
            self._last_feed_s = self._t
            self._update_applied()

    def set_enabled(self, on: bool) -> bool:
        """Power all axes on or off.  Enabling is refused (returns False, nothing changes) while
        a fault is latched or the e-stop input is pressed; it starts with a zero request, so
        motion needs a new :meth:`command`.  Disabling always succeeds."""
        with self._lock:
            self._sync_latches()
            if on:
                if self._latched or self.faults.estop_pressed:
                    return False
                if not self._enabled:
                    self._requested = [0.0, 0.0, 0.0]
                    self._last_feed_s = self._t
                self._enabled = True
            else:
                self._enabled = False
            self._update_applied()
            return True

    def estop(self) -> None:
        """Zero every output, disable every axis and latch "estop"."""
        with self._lock:
            self._trip("estop")

    def clear(self) -> bool:
        """Clear the latches whose cause is gone; enables nothing.

        Returns:
            True when nothing is latched afterwards (False: a cause is still present, e.g. the
            e-stop button is still pressed).
        """
        with self._lock:
            present = self._present_causes()
            self._latched &= present
            self._stall_time_s = [0.0, 0.0, 0.0]
            return not self._latched

    def zero(self, joints: Sequence[int]) -> None:
        """Make the encoder counters of ``joints`` (1-based) read 0 at the present position.

        Raises:
            ValueError: a joint is not 1, 2 or 3.
        """
        idx = [_index(j) for j in joints]
        with self._lock:
            raw = self._raw_counts()
            for j in idx:
                self._offset[j] = raw[j]
                self._held[j] = 0

    def set_payload(self, on: bool) -> None:
        """Switch the plant parameters to the load set (True) or back to the plant's (False)."""
        with self._lock:
            self._payload = bool(on)
            self._params = self._load if on else self._plant

    # -- time -----------------------------------------------------------------------------------
    def advance_to(self, t_s: float) -> None:
        """Integrate the physics with the applied outputs held (zero-order hold) up to device
        time ``t_s`` [s], running the watchdog and over-current rules on the way.  A time at or
        before the present one does nothing (the device never runs backwards).

        Raises:
            ValueError: ``t_s`` is not finite.
        """
        t_s = float(t_s)
        if not math.isfinite(t_s):
            raise ValueError(f"advance_to needs a finite time, got {t_s!r}")
        with self._lock:
            self._sync_latches()
            while self._t < t_s - _TIME_EPS_S:
                t_end = t_s
                if self._enabled:
                    deadline = self._last_feed_s + self._watchdog_timeout_s
                    if deadline <= self._t + _TIME_EPS_S:
                        self._trip("watchdog")
                        continue
                    t_end = min(t_end, deadline)
                self._integrate(t_end - self._t)
                self._t = t_end
            self._t = max(self._t, t_s)  # a remainder below _TIME_EPS_S is not integrated

    # -- internals ------------------------------------------------------------------------------
    def _switches(self) -> tuple[bool, bool, bool]:
        forced = self.faults.switch_forced
        q, (s0, s1, s2) = self._q, self._switch_spans
        return (s0[0] <= q[0] <= s0[1] if forced[0] is None else bool(forced[0]),
                s1[0] <= q[1] <= s1[1] if forced[1] is None else bool(forced[1]),
                s2[0] <= q[2] <= s2[1] if forced[2] is None else bool(forced[2]))

    def _raw_counts(self) -> tuple[int, int, int]:
        q, k = self._q, self._scale
        return int(round(q[0] * k[0])), int(round(q[1] * k[1])), int(round(q[2] * k[2]))

    def _present_causes(self) -> set[str]:
        f = self.faults
        causes = set()
        if f.estop_pressed:
            causes.add("estop")
        if f.amplifier_fault:
            causes.add("amplifier")
        if f.encoder_error:
            causes.add("encoder")
        return causes

    def _sync_latches(self) -> None:
        """Latch the faults whose cause is present now (a pressed button, a failed amplifier)."""
        f = self.faults
        if not (f.estop_pressed or f.amplifier_fault or f.encoder_error):
            return   # no cause present (what _present_causes would say), checked on every access
        for cause in self._present_causes():
            if cause not in self._latched:
                self._trip(cause)

    def _trip(self, fault: str) -> None:
        self._latched.add(fault)
        self._enabled = False
        self._requested = [0.0, 0.0, 0.0]
        self._applied = [0.0, 0.0, 0.0]

    def _update_applied(self) -> None:
        self._applied = list(self._requested) if self._enabled else [0.0, 0.0, 0.0]

    def _drive(self) -> np.ndarray:
        """The joint drives of the applied outputs (applied * wiring), as the compiled RK4 takes
        them.  Kept until ``_applied`` is replaced (it always is replaced, never changed in
        place): a cycle integrates twice (at the read and at the write) with the same output."""
        applied = self._applied
        if applied is not self._drive_of:
            self._drive_of = applied
            self._drive_array = np.array(applied, dtype=np.float64) * self._wiring
        return self._drive_array

    def _integrate(self, span_s: float) -> None:
        n = max(1, math.ceil(span_s / self._step_s - 1e-9))
        dt = span_s / n
        x = np.array(self._q + self._qd, dtype=np.float64)
        u = self._drive()
        while n > 0:
            stalled = self.faults.stalled
            if stalled[0] or stalled[1] or stalled[2]:
                # A locked rotor: one step at a time, each constrained (fault injection only).
                taken, out = plant_model.rk4_run(self._params, x, u, dt, 1)
                taken = -1
            else:
                # Free motion until a joint reaches an end stop (the compiled loop stops there).
                taken, out = plant_model.rk4_run(self._params, x, u, dt, n, self._lo_array, self._hi_array)
            steps = abs(taken)
            if taken > 0 or steps > 1:
                # At least one free step: no joint was stalled, so the over-current timers restart
                # (what _constrain does, without the lists).
                if self._stall_time_s[0] or self._stall_time_s[1] or self._stall_time_s[2]:
                    self._stall_time_s = [0.0, 0.0, 0.0]
            if taken < 0:
                x = np.array(self._constrain(tuple(out[:6].tolist()), tuple(out[6:].tolist()), dt),
                             dtype=np.float64)
                u = self._drive()  # an over-current trip zeroes it at once
            else:
                x = out[6:]
            n -= steps
        state = x.tolist()
        self._q, self._qd = state[:3], state[3:]

    def _constrain(self, x0: tuple[float, ...], x: tuple[float, ...], dt: float) -> tuple[float, ...]:
        """Locked rotors and rigid, inelastic end stops after one RK4 step from state ``x0`` to
        state ``x``; runs the over-current rule.  Returns the constrained state."""
        q0 = x0
        q, qd = list(x[:3]), list(x[3:])
        stalled = list(self.faults.stalled)
        for j in range(3):
            if stalled[j]:
                q[j], qd[j] = q0[j], 0.0
            elif q[j] <= self._lo[j]:
                q[j], qd[j] = self._lo[j], max(0.0, qd[j])
                stalled[j] = self._applied[j] * self._wiring[j] < 0.0
            elif q[j] >= self._hi[j]:
                q[j], qd[j] = self._hi[j], min(0.0, qd[j])
                stalled[j] = self._applied[j] * self._wiring[j] > 0.0
        self._check_overcurrent(stalled, dt)
        return (*q, *qd)

    def _check_overcurrent(self, stalled: list[bool], dt: float) -> None:
        o = self.options
        for j in range(3):
            if stalled[j] and abs(self._applied[j]) > o.overcurrent_u:
                self._stall_time_s[j] += dt
            else:
                self._stall_time_s[j] = 0.0
        if any(s >= o.overcurrent_after_s - _TIME_EPS_S for s in self._stall_time_s):
            self._stall_time_s = [0.0, 0.0, 0.0]
            self._trip("overcurrent")
