"""The control loop: the only one, on a real or a simulated clock.

One cycle (:meth:`ControlLoop.run_cycle`):

    wait for the deadline -> read the driver -> sanity checks (finite, encoder jump and freeze)
    -> watchdogs (e-stop input, device faults, switches, hard limits, overruns) -> operator
    requests -> state machine -> reference and controller -> limit chain -> write
    -> resolve the requests' futures... (before the write) -> publish the status snapshot
    -> record telemetry

Nothing in the cycle waits on a client, the disk or a log writer: requests are prepared in the
caller's thread (:meth:`ControlLoop.submit` builds the controller and the telemetry session),
telemetry rows go into preallocated buffers drained by a writer thread, and the status is the
cycle's values published by one reference assignment, made a frozen snapshot when read.

The laws and what the powered arm is doing (hold, homing, approach, trajectory, braking) are
daemon/activity.py's :class:`~daemon.activity.Activity`; this module keeps the cycle's order,
the watchdogs, the fault path, the requests and the snapshot.
"""
from __future__ import annotations

import collections
import concurrent.futures
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from config.schema import spec, to_plain
from controller import plant_model
from controller.arm import ArmConfig
from controller.base import ControlOutput, Reference, TrackingController
from controller.factory import ControllersConfig, make_controller, make_hold_controller
from controller.trajectory import Trajectory
from daemon.activity import Activity
from daemon.clock import Clock, Tick
from daemon.cycle_timing import CycleTiming
from daemon.gc_guard import GcGuard
from daemon.limits import LimitChain
from daemon.measurement import Measurement, unhomed_reasons
from daemon.operator import (REQUEST_KINDS, FaultRecord, OperatorReply, OperatorRequest, RunInfo,
                             StatusSnapshot)
from daemon.realtime import apply_realtime
from daemon.request_queue import PendingRequest, Replies, RequestQueue, resolve
from daemon.safety import FAULTS, LATCHED, POWERED, Event, SafetyConfig, SafetyMachine, State
from daemon.sessions import ZERO3, Sessions
from daemon.telemetry import PHASE_HOLD, Session, TelemetryWriter
from daemon.velocity import velocity_setup_warnings
from drivers.base import SAFE_COMMAND, Command, Driver, Feedback, Vec3, floats3

#: At shutdown, how long the loop waits for the telemetry writer [s], and how long close() then
#: waits for its thread: together well inside the unit's TimeoutStopSec (20 s).
SHUTDOWN_DRAIN_S = 10.0
WRITER_STOP_S = 5.0
#: Failed cycles (the "internal" path) after a shutdown request before the shutdown finishes
#: anyway: the outputs are off, and a bug that fires every cycle must not keep the service up
#: until systemd's kill, its telemetry unflushed.
SHUTDOWN_FAILED_CYCLES = 3


@dataclass(frozen=True)
class LoopConfig:
    """Timing, real-time settings, telemetry sizes and the controller's model of the plant."""

    period_s: float = spec(0.01, ge=0.0002, le=0.1, doc="cycle period [s] (the controllers' h)")
    overrun_fault_count: int = spec(20, ge=1, le=100000,
                                    doc="consecutive cycles that missed their deadline or overran before a category-1 fault")
    gc_freeze: bool = spec(True, doc="freeze and disable Python's GC while powered; collect while DISABLED")
    realtime_priority: int | None = spec(None, ge=1, le=99, doc="SCHED_FIFO priority of the loop thread (None: default)")
    cpu_affinity: tuple[int, ...] | None = spec(None, ge=0, doc="CPUs the loop thread may use (None: all)")
    lock_memory: bool = spec(False, doc="mlockall the loop process (no page faults in a cycle)")
    timer_slack_ns: int | None = spec(1000, ge=1, le=10_000_000,
                                      doc="timer slack of the loop thread [ns] (None: the kernel's 50 us); "
                                          "see docs/operations.md \"Waiting for the deadline\"")
    spin_wait_s: float = spec(0.0, ge=0.0, le=0.01,
                              doc="busy-wait the last this-many seconds before each deadline instead of sleeping "
                                  "(0: sleep only; costs a core that long every period; see docs/operations.md)")
    telemetry_chunk_cycles: int = spec(1000, ge=10, le=1_000_000, doc="records per telemetry chunk file")
    telemetry_buffer_cycles: int = spec(10000, ge=20, le=10_000_000, doc="records held in memory for the writer")
    seed: int = spec(0, ge=0, doc="seed of the controllers' random input weights")
    model_param_scale: float = spec(1.0, gt=0.0, le=10.0,
                                    doc="the controller's plant model = nominal parameters times this (1.2: realism)")
    velocity_filter_hz: float = spec(0.0, ge=0.0, le=5000.0,
                                     doc="low-pass cutoff of the differentiated velocity (0: plain difference)")
    stats_window_cycles: int = spec(1024, ge=16, le=1_000_000, doc="recent cycles the timing statistics cover")
    status_interval_s: float = spec(0.01, ge=0.0, le=1.0,
                                    doc="shortest interval between status publications [s]: at shorter periods the "
                                        "status is published every ceil(interval / period)-th cycle, and at once "
                                        "when the state, the faults, homing, the phase or the run changes "
                                        "(0: every cycle)")
    controller_delay_cycles: int = spec(0, ge=0, le=10,
                                        doc="actuator delay [cycles] every law compensates by predicting the state "
                                            "(controller/delay_compensation.py); 0: none")

    @property
    def status_every_cycles(self) -> int:
        """Every how many cycles a quiet status is published (>= 1): ceil(status_interval_s /
        period_s); a change is published at once.  The operator server paces status polling to
        ``period_s * status_every_cycles``, so that it asks as often as there is news."""
        return max(1, math.ceil(self.status_interval_s / self.period_s - 1e-9))


class ControlLoop:
    """The daemon's control loop.  See the module docstring; the API is docs/architecture.md's.

    Args:
        arm: the arm's static description.
        driver: the device (opened by :meth:`open`); given ``clock.now`` as its clock by the caller.
        controllers: the settings of every controller (PD for holding, the tracking ones).
        loop: timing, telemetry, model scale, seed.
        safety: thresholds of checks, stops and homing.
        clock: :class:`~daemon.clock.RealClock` (service) or :class:`~daemon.clock.SimClock`.
        run_root: where run directories go (None: no files).
        config_snapshot: the whole config as plain data, copied into every run's header.json.
        realism: what a simulation changed to be realistic (noise, delays, a wrong model: see
            daemon.simulate.REALISM), recorded as header.json's ``realism`` (false: none).
        keep_telemetry: also keep every session's records in memory (``last_session``);
            ``scorbotctl simulate`` uses it, the service does not.
        telemetry: where sessions' chunks go instead of a :class:`TelemetryWriter` of its own
            (the service's loop process: :class:`daemon.loop_process.ring_telemetry.RingTelemetry`).
        status_sink: called with each cycle's :class:`Published` values (the loop process writes
            them into the status shared memory).
        cycle_inputs: called at the start of every cycle, before the operator requests are
            taken, with the cycle's time (the loop process drains its stop socket there).
    """

    def __init__(self, *, arm: ArmConfig, driver: Driver, controllers: ControllersConfig, loop: LoopConfig,
                 safety: SafetyConfig, clock: Clock, run_root: Path | None,
                 config_snapshot: dict | None = None, keep_telemetry: bool = False, telemetry: Any = None,
                 status_sink: Callable[[Published], None] | None = None,
                 cycle_inputs: Callable[[float], None] | None = None,
                 realism: dict | None = None) -> None:
        if abs(clock.period_s - loop.period_s) > 1e-12:
            raise ValueError(f"clock period {clock.period_s} s differs from loop.period_s {loop.period_s} s")
        self.arm, self.driver, self.controllers = arm, driver, controllers
        self.config, self.safety, self.clock = loop, safety, clock
        self.h = loop.period_s
        # Every how many cycles the status is published when nothing changes (_publish_when_due).
        self._publish_every = loop.status_every_cycles
        self._published_key: tuple[Any, ...] | None = None
        self._published_cycle = 0
        self.config_snapshot = config_snapshot if config_snapshot is not None else {
            "arm": to_plain(arm), "controllers": to_plain(controllers), "loop": to_plain(loop),
            "safety": to_plain(safety), "driver": driver.name}
        self.keep_telemetry = keep_telemetry
        driver.set_cycle_period(loop.period_s)     # reply deadlines derived from the period
        self.model = plant_model.nominal_params(arm.plant_variant).scaled(loop.model_param_scale)
        holder = make_hold_controller(controllers, self.model, loop.controller_delay_cycles,
                                      not driver.measures_velocity)
        self._limits = LimitChain(arm.limits, safety, driver.u_limit)
        self._machine = SafetyMachine()
        self._gc = GcGuard(loop.gc_freeze)
        self._writer = telemetry if telemetry is not None else TelemetryWriter(
            run_root, loop.telemetry_chunk_cycles, loop.telemetry_buffer_cycles)
        self._status_sink = status_sink
        self._cycle_inputs = cycle_inputs
        self._requests = RequestQueue(self._writer)
        self._timing = CycleTiming(loop.stats_window_cycles)
        self._t_last_start: float | None = None   # perf_counter at the last wake-up (the busy time)
        self._shutdown = threading.Event()
        self._finished = False
        self._failed_shutdown_cycles = 0
        self._recorded_cycle = 0        # the last cycle whose telemetry record was written
        self.realtime_warnings: list[str] = []
        #: Settings that work but will not work well, as (log event, sentence): the service logs
        #: them at start.
        self.setup_warnings = velocity_setup_warnings(arm.encoders.counts_per_rad, self.h, loop.velocity_filter_hz,
                                                      safety.start_velocity_tolerance_rad_s, driver.measures_velocity)
        self.writer_errors = self._writer.errors
        self._sessions = Sessions(self._writer, {"seed": loop.seed, "period_s": self.h, "driver": driver.name,
                                                 "model_param_scale": loop.model_param_scale,
                                                 "realism": realism or False, "config": self.config_snapshot},
                                  keep=keep_telemetry, block_when_full=not clock.sleeps)
        self._cycle = 0
        self._opened = False
        self._measured = Measurement(arm=arm, safety=safety, model=self.model, driver=driver, period_s=self.h,
                                     velocity_filter_hz=loop.velocity_filter_hz, machine=self._machine,
                                     fault=self._fault,
                                     new_frame=holder.reset)   # forget the old frame's positions
        self._activity = Activity(arm=arm, safety=safety, period_s=self.h, holder=holder, limits=self._limits,
                                  measured=self._measured, machine=self._machine, driver=driver,
                                  fault=self._fault, driver_fault=self._driver_fault, end_session=self._end_session)
        self._u_written: Vec3 = ZERO3
        self._estop_sent = False
        self._cycle_since_enable = 0
        self._pending_reset: PendingRequest | None = None
        self._initial_status()

    # ------------------------------------------------------------------ public API
    @property
    def last_session(self) -> Session | None:
        """The telemetry session of the last homing or run started (None: none or not recorded)."""
        return self._sessions.last_session

    @property
    def cycle_count(self) -> int:
        """Cycles run so far (the service's systemd watchdog checks that it advances)."""
        return self._cycle

    @property
    def state(self) -> State:
        return self._machine.state

    # Read-only views for tests and benches (the loop thread changes them every cycle).
    @property
    def activity(self) -> Activity:
        """The laws and the activity state (phase, profile, tracker, hold law)."""
        return self._activity

    @property
    def phase(self) -> int:
        """The telemetry phase (daemon.telemetry.PHASE_*) the activity is in."""
        return self._activity.phase

    @property
    def measurement(self) -> Measurement:
        """The measurement: q, qd, feedback, homing offsets and homed flags."""
        return self._measured

    @property
    def sessions(self) -> Sessions:
        """The telemetry sessions (the current one, the last result)."""
        return self._sessions

    @property
    def telemetry_writer(self) -> TelemetryWriter:
        """The telemetry writer (its health and final results feed the operator's status)."""
        return self._writer

    @property
    def timing(self) -> CycleTiming:
        """The cycle-timing statistics (lateness, execution time, consecutive bad cycles)."""
        return self._timing

    # Fault injection (tests only): explicit hooks instead of assigning private attributes.
    def replace_tracker(self, tracker: TrackingController) -> None:
        """Fault-injection hook for tests: the running trajectory's controller becomes ``tracker``."""
        self._activity.tracker = tracker

    def replace_position_checks(self, checks: Callable[[Feedback], list[tuple[str, str, int]]]) -> None:
        """Fault-injection hook for tests: the cycle's position watchdog becomes ``checks``
        (``checks(fb) -> [(message, fault kind, joint)]``)."""
        self._position_checks = checks  # type: ignore[method-assign]

    def open(self) -> None:
        """Open the driver (outputs off) and start the telemetry writer.

        Raises:
            OSError, TimeoutError: the driver cannot connect.
        """
        if self._opened:
            return
        self.driver.open()
        self._writer.start()
        self._opened = True
        self._t_last_start = None     # the first cycle after an open has no busy predecessor

    def close(self) -> None:
        """Outputs off (best effort), end any recording, close the driver, stop the writer.  Idempotent."""
        if not self._opened:
            return
        try:
            self.driver.write(SAFE_COMMAND)
        except (OSError, TimeoutError, ValueError):
            pass  # the link is gone; the device's own watchdog zeroes its outputs
        self._end_session("shutdown")
        self._sessions.finish_ending()
        self.driver.close()
        self._requests.answer_all(OperatorReply.refused("the daemon is shutting down"))  # nobody will take them
        self._writer.stop(WRITER_STOP_S)
        self._gc.release()
        self._opened = False

    def submit(self, request: OperatorRequest) -> concurrent.futures.Future:
        """Queue a request for the next cycle (thread-safe).  A "run" or "home" request is
        prepared here, in the caller's thread: the tracking controller is built and the run
        directory created.  Bad requests are answered at once with code "bad_request"."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        pending = PendingRequest(request, fut)
        if request.kind not in REQUEST_KINDS:
            fut.set_result(OperatorReply.bad_request(f"unknown request kind {request.kind!r}; "
                                                     f"one of {', '.join(REQUEST_KINDS)}"))
            return fut
        if self._shutdown.is_set() or self._finished:
            fut.set_result(OperatorReply.refused("the daemon is shutting down"))
            return fut
        try:
            if request.kind == "run":
                if not isinstance(request.trajectory, Trajectory):
                    fut.set_result(OperatorReply.bad_request("run needs a trajectory"))
                    return fut
                name = request.controller or "dhp"
                try:
                    pending.controller = self.new_tracker(name)
                except ValueError as exc:
                    fut.set_result(OperatorReply.bad_request(str(exc)))
                    return fut
                pending.session = self._sessions.begin(request.trajectory.name, name, pending.controller)
            elif request.kind == "home":
                pending.session = self._sessions.begin("homing", "hold", self._activity.holder)
        except OSError as exc:
            fut.set_result(OperatorReply.internal(f"cannot create the run directory: {exc}"))
            return fut
        self._requests.put(pending)
        return fut

    def new_tracker(self, name: str) -> TrackingController:
        """A fresh tracking controller ``name`` as this loop builds them for a run (the service's
        server process builds it with its copy of the loop, before the request crosses).

        Raises:
            ValueError: an unknown controller name or bad settings.
        """
        return make_controller(name, self.controllers, self.model, self.config.seed,
                               self.config.controller_delay_cycles, not self.driver.measures_velocity)

    def submit_prepared(self, request: OperatorRequest, *, controller: TrackingController | None = None,
                        session: Session | None = None) -> concurrent.futures.Future:
        """Queue a request already prepared elsewhere (the service's server process built the
        controller and the run directory; the loop process hands them in): taken next cycle."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        self._requests.put(PendingRequest(request, fut, controller, session))
        return fut

    def latch_fault(self, kind: str, cause: str) -> None:
        """Latch the fault ``kind`` now (loop thread only, inside a cycle: ``cycle_inputs``).
        The loop process uses it when the server process is gone ("server_lost")."""
        self._fault(kind, cause, self.clock.now())

    def status(self) -> StatusSnapshot:
        """The snapshot published at the end of the last cycle (thread-safe; the same object
        until the next cycle publishes)."""
        with self._status_lock:
            pub = self._published           # one read: a whole cycle's values
            cached = self._status_cache
            if cached is not None and cached[0] is pub:
                return cached[1]
            snap = status_of(pub, self.driver.name)
            self._status_cache = (pub, snap)
            return snap

    def published_run(self) -> bool:
        """``status().run is not None``, without building the snapshot (cheap: the simulation
        asks it after every cycle)."""
        return self._published.run is not None

    def request_shutdown(self) -> None:
        """Thread-safe: controlled stop, outputs zero, telemetry flushed, then :meth:`run` returns."""
        self._shutdown.set()

    @property
    def finished(self) -> bool:
        """True once a requested shutdown has completed (outputs zero, telemetry flushed)."""
        return self._finished

    def run(self, until: Callable[[], bool] | None = None) -> None:
        """Run cycles on the clock until a shutdown completes or ``until()`` is true.  Applies the
        real-time settings first when the clock really sleeps (warnings in ``realtime_warnings``)."""
        if self.clock.sleeps:
            self.realtime_warnings = apply_realtime(self.config.realtime_priority, self.config.cpu_affinity,
                                                    self.config.lock_memory, self.config.timer_slack_ns)
        while not self._finished:
            self.run_cycle()
            if until is not None and until():
                break

    def drain_telemetry(self, timeout_s: float = 30.0) -> bool:
        """Wait until the writer has written everything queued (tests, simulate)."""
        return self._writer.drain(timeout_s)

    # ------------------------------------------------------------------ the cycle
    def run_cycle(self) -> None:
        """One cycle.  Never raises for device, controller or request trouble: those become
        faults or replies.  Anything unexpected (a bug) latches the category-0 fault "internal"
        and writes the safe command: the cycle never dies with the power on."""
        if not self._opened:
            raise RuntimeError("ControlLoop.open() must be called before run_cycle()")
        if self._finished:
            return
        if self._t_last_start is not None:
            # The previous cycle's whole cost, its work after the write and the loop process's
            # (``run(until=...)``) included: lateness + this is what decides a missed deadline.
            self._timing.add_busy(time.perf_counter() - self._t_last_start)
        tick = self.clock.wait_next()
        t_start = self._t_last_start = time.perf_counter()
        now = self.clock.now()
        self._cycle += 1
        replies: Replies = []
        try:
            self._cycle_body(tick, t_start, now, replies)
        except Exception as exc:  # noqa: BLE001 - the last line of defence: power off, keep cycling
            self._internal_fault(exc, tick, t_start, now, replies)

    def _internal_fault(self, exc: Exception, tick: Tick, t_start: float, now: float, replies: Replies) -> None:
        """Zero the outputs first, then latch "internal", answer this cycle's requests, publish,
        record the cycle into its session (which the fault ended) and finish ending sessions.
        Each step is guarded: a bug in the fault path itself (``_fault``, ``_end_session``,
        ``_publish``, the record) must neither escape the cycle nor keep a shutdown from finishing
        (after :data:`SHUTDOWN_FAILED_CYCLES` failed cycles it finishes anyway)."""
        _guarded(self._write_safe)
        cause = f"internal: {type(exc).__name__}: {exc}"
        if not _guarded(self._fault, "internal", cause, now) and self._machine.state not in LATCHED:
            # The fault path is broken too: latch without its side effects (session end, un-homing).
            self._machine.latch(FaultRecord(now, self._cycle, "internal", FAULTS["internal"].category, cause))
        failed = OperatorReply.internal(f"the control cycle failed ({cause}); outputs are off")
        for p, _ in replies:
            resolve(p, failed)
        self._requests.answer_all(failed)      # the next cycle may fail the same way: nobody waits for it
        _guarded(self._publish, None, now)     # on failure the last status stays published
        if self._recorded_cycle != self._cycle:
            _guarded(self._record, now, tick.lateness_s, time.perf_counter() - t_start, None, None, ZERO3)
        _guarded(self._sessions.finish_ending)  # nothing is recorded into a session after its end
        if self._shutdown.is_set():
            self._failed_shutdown_cycles += 1
            if self._failed_shutdown_cycles >= SHUTDOWN_FAILED_CYCLES:
                _guarded(self._end_session, "shutdown")
                _guarded(self._sessions.finish_ending)
                self._finish_shutdown()

    def _cycle_body(self, tick: Tick, t_start: float, now: float, replies: Replies) -> None:
        self._measured.read(now, self._u_written)
        self._checks(now)
        if self._pending_reset is not None:
            replies.append((self._pending_reset, self._finish_reset(now)))
            self._pending_reset = None
        if self._cycle_inputs is not None:
            self._cycle_inputs(now)
        self._requests.take(self._handle, now, replies)
        if self._shutdown.is_set():
            self._shutdown_step(now)
        self._check_overruns(now, tick)      # before the law: a stop brakes from this cycle on
        out, ref, u_ctrl, u = self._activity.control(now)
        if out is None and self._machine.state in POWERED:
            # The last line: a powered cycle never ends without a law's output (enabled with
            # u = 0 the arm falls: no gravity feed-forward, no law).
            self._fault("internal", f"internal: no law output in state {self._machine.state.name}", now)
        command = self._command(u)
        for p, reply in replies:
            resolve(p, reply)
        self._write(command, now)
        shutting_down = self._shutdown.is_set() and self._machine.state not in POWERED
        if shutting_down:
            self._end_session("shutdown")
        exec_s = time.perf_counter() - t_start
        self._timing.add(tick.lateness_s, exec_s, tick.missed, self.h)
        if self._cycle % 64 == 1:
            self._timing.refresh()
        self._publish_when_due(out, now)
        self._record(now, tick.lateness_s, exec_s, ref, out, u_ctrl)
        self._sessions.finish_ending()
        if shutting_down:
            self._finish_shutdown()
        self._gc.update(self._machine.state in POWERED)

    def _record(self, now: float, lateness_s: float, exec_s: float, ref: Reference | None,
                out: ControlOutput | None, u_ctrl: Vec3) -> None:
        """This cycle's telemetry record (the state and what was written after the cycle's events)."""
        self._sessions.record(now=now, q=self._measured.q, qd=self._measured.qd, ref=ref, out=out, u_ctrl=u_ctrl,
                              u_written=self._u_written, lateness_s=lateness_s, exec_s=exec_s, cycle=self._cycle,
                              state=self._machine.state, phase=self._activity.phase,
                              tracker=self._activity.recorded_tracker(), payload=self._activity.payload)
        self._recorded_cycle = self._cycle

    def _finish_shutdown(self) -> None:
        """Wait (at most SHUTDOWN_DRAIN_S) for the telemetry writer; then :meth:`run` returns."""
        if not self._writer.drain(SHUTDOWN_DRAIN_S):
            self._writer.report_unwritten(f"shutdown waited {SHUTDOWN_DRAIN_S:g} s")
        self._finished = True

    # ------------------------------------------------------------------ read and checks
    def _checks(self, now: float) -> None:
        fb = self._measured.fb
        if fb is None:
            return
        if fb.estop_input:
            self._fault("estop_input", "the EMERGENCY button chain is open", now)
        if fb.faults:
            dev = set(fb.faults)
            if "estop" in dev and self._machine.state is not State.ESTOP:
                self._fault("estop_input", "the device latched its emergency stop", now)
            dev.discard("estop")
            if dev:
                self._fault("device_fault", "device latched: " + ", ".join(sorted(dev)), now)
        if self._machine.state in POWERED and not all(fb.enabled) and self._cycle_since_enable >= 2:
            # Powered by us but not by the device (it refused or dropped the enable).
            self._fault("device_fault", "the device does not report its axes enabled", now)
        for msg, kind, j in self._position_checks(fb):
            self._fault(kind, msg, now, joint=j)

    def _position_checks(self, fb: Feedback) -> list[tuple[str, str, int]]:
        """The cycle's position watchdog (hard limits, home switch); a seam for fault injection."""
        return self._measured.position_checks(fb)

    def _check_overruns(self, now: float, tick: Tick) -> None:
        # The bad cycles before this one, and this one if its deadline was already missed (its
        # execution time is not known yet: it counts from the next cycle's check).
        n = self._timing.consecutive_bad + (1 if tick.missed else 0)
        if n >= self.config.overrun_fault_count and self._machine.state in POWERED:
            self._fault("overruns", f"{n} consecutive cycles missed their deadline or overran "
                                    f"the {self.h * 1e3:g} ms period", now)
            self._timing.consecutive_bad = 0    # a new count: the stop is not a second fault

    # ------------------------------------------------------------------ faults and transitions
    def _fault(self, kind: str, cause: str, now: float, joint: int | None = None) -> None:
        spec_ = FAULTS[kind]
        if self._machine.is_repeat(kind, joint):
            return
        before = self._machine.state
        record = FaultRecord(now, self._cycle, kind, spec_.category, cause, joint)
        tr = self._machine.latch(record)
        if kind in ("encoder_jump", "encoder_freeze", "home_switch", "hard_limit", "driver_io") and not (
                self._measured.fb is not None and self._measured.fb.referenced):
            # The encoder's zero can no longer be trusted.
            self._measured.unhome([joint - 1] if joint else range(3), f"encoder zero lost: {kind.replace('_', ' ')}",
                                  keep_calibration=kind in ("home_switch", "hard_limit"))
        if before is State.COMMISSIONING and tr.after is not State.COMMISSIONING:
            self._activity.end_commission(f"{kind}: {cause}")
        if tr.after is State.STOPPING and before is not State.STOPPING:
            self._activity.enter_stopping(now)
        elif tr.after in LATCHED and before not in LATCHED:
            self._estop_sent = False
            self._end_session(f"fault: {kind}" if tr.after is State.FAULT else f"estop: {kind}")

    # ------------------------------------------------------------------ requests
    def _handle(self, p: PendingRequest, now: float) -> OperatorReply | None:
        kind = p.request.kind
        m = self._machine
        event = {"start": Event.START, "stop": Event.STOP, "home": Event.HOME, "run": Event.RUN,
                 "estop": Event.ESTOP, "reset": Event.RESET, "commission": Event.COMMISSION}[kind]
        already = m.already_holds(event)
        if already is not None:           # the wanted state holds: success, nothing changes
            return OperatorReply.success(already, state=m.state.name, changed=False)
        if kind == "reset":
            if m.state not in LATCHED:
                return OperatorReply.refused(m.refusal(Event.RESET, tuple(self._measured.homed)))
            if self._pending_reset is not None:
                return OperatorReply.refused(f"state {m.state.name}: a reset is already in progress; "
                                             "wait for its answer")
            try:
                self.driver.clear_faults()
            except (OSError, TimeoutError, ValueError) as exc:
                return OperatorReply.refused(f"state {m.state.name}: the device did not clear its faults ({exc}); "
                                             "check the link and reset again")
            self._pending_reset = p     # judged on the next cycle's feedback
            return None
        if self._shutdown.is_set() and kind != "estop":
            return OperatorReply.refused("the daemon is shutting down")
        if kind == "estop":
            self._fault("operator_estop", f"operator estop from {p.request.source}", now)
            return OperatorReply.success("emergency stop latched; run scorbotctl reset when safe",
                                         state=m.state.name)
        before = m.state
        if kind == "commission" and self._measured.fb is None:
            return OperatorReply.refused(f"state {before.name}: no feedback from the device "
                                         f"({self._measured.read_error or 'not read yet'})", state=before.name)
        tr = m.handle(event, homed=tuple(self._measured.homed), reason="operator_stop")
        if not tr.accepted:
            message = tr.message
            if event is Event.RUN and before is State.ENABLED:
                message += "".join(f" ({w})" for w in self._measured.unhomed_reasons())
            return OperatorReply.refused(message, state=before.name)
        if kind == "start":
            self._measured.velocity.reset()
            self._activity.holder.reset()  # no commands in flight from before the power-on, no old position
            self._activity.enter_enabled(now)
            self._cycle_since_enable = 0
        elif kind == "commission":
            self._activity.begin_commission(tuple(p.request.joints), now)
            self._cycle_since_enable = 0
        elif kind == "stop":
            if before is State.COMMISSIONING:
                self._activity.end_commission(f"operator stop from {p.request.source}")
            if tr.after is State.STOPPING and before is not State.STOPPING:
                self._activity.end_reason = "operator_stop"
                self._activity.enter_stopping(now)
        elif kind == "home":
            if not (self._measured.fb is not None and self._measured.fb.referenced):
                # The joints to home lose their old zero now: its switch and limit checks would
                # fault on a zero that drifted, mid-homing.
                self._measured.unhome([j - 1 for j in self.arm.homing.order], "homing did not finish")
            self._activity.begin_homing(now)
            self._start_session(p.session, "homing", "hold")
        elif kind == "run":
            assert p.request.trajectory is not None and p.controller is not None
            traj = p.request.trajectory
            self._activity.begin_run(traj, p.controller, now)
            self._start_session(p.session, traj.name, p.controller.name)
        return OperatorReply.success(f"{before.name} -> {tr.after.name}", state=tr.after.name,
                                     run_dir=str(p.session.run_dir) if p.session and p.session.run_dir else None)

    def _finish_reset(self, now: float) -> OperatorReply:
        causes = self._measured.reset_causes()
        tr = self._machine.handle(Event.RESET, causes_present=causes)
        if not tr.accepted:
            return OperatorReply.refused(tr.message + "; then reset again", state=tr.before.name)
        self._measured.reset_checks()
        self._activity.phase = PHASE_HOLD
        return OperatorReply.success(f"{tr.before.name} -> DISABLED; run scorbotctl start to power on",
                                     state="DISABLED")

    def _shutdown_step(self, now: float) -> None:
        st = self._machine.state
        if st is State.COMMISSIONING:
            self._machine.handle(Event.STOP)
            self._activity.end_commission("shutdown")
        elif st in (State.HOMING, State.RUNNING):
            self._activity.stop("shutdown", now)
        elif st is State.ENABLED:
            self._machine.handle(Event.STOP)
            self._end_session(self._activity.end_reason or "shutdown")

    # ------------------------------------------------------------------ output
    def _command(self, u: Vec3) -> Command:
        st = self._machine.state
        if st is State.ESTOP and not self._estop_sent:
            self._estop_sent = True
            return Command(ZERO3, False, True)
        if st in POWERED:
            self._cycle_since_enable += 1
            return Command(u, True, False)
        return SAFE_COMMAND

    def _write(self, command: Command, now: float) -> None:
        self._u_written = floats3(command.u) if command.enable else ZERO3
        try:
            self.driver.write(command)
        except TimeoutError as exc:
            if self._measured.tolerates_miss(now):
                return      # within safety.driver_miss_span_s: the device keeps its last output
            self._driver_fault(exc, "write", now)
            self._write_safe()
        except (OSError, ValueError) as exc:
            self._driver_fault(exc, "write", now)
            self._write_safe()

    def _driver_fault(self, exc: BaseException, where: str, now: float) -> None:
        """A failed driver call: driver_timeout for TimeoutError, driver_io otherwise (category 0)."""
        if isinstance(exc, TimeoutError):
            self._fault("driver_timeout", self._measured.timeout_cause(f"{where}: {exc}", now), now)
        else:
            self._fault("driver_io", f"{where}: {type(exc).__name__}: {exc}", now)

    def _write_safe(self) -> None:
        self._u_written = ZERO3
        try:
            self.driver.write(SAFE_COMMAND)
        except (OSError, TimeoutError, ValueError):
            pass  # the device's own watchdog zeroes its outputs when the host goes quiet

    # ------------------------------------------------------------------ sessions (telemetry)
    def _start_session(self, session: Session | None, trajectory: str, controller: str) -> None:
        self._end_session("superseded")
        self._sessions.start(session, trajectory, controller)
        self._activity.end_reason = ""

    def _end_session(self, reason: str) -> None:
        if not self._sessions.end(reason, self._machine.faults, self._cycle):
            return
        self._activity.drop_payload()
        self._sessions.clear()
        self._activity.forget_run()

    # ------------------------------------------------------------------ publish
    def _publish_when_due(self, out: ControlOutput | None, now: float) -> None:
        """Publish this cycle's status unless the last one is younger than ``status_interval_s``
        and nothing an operator or a test waits for has changed since (the state, the faults,
        homing, the activity's phase, the run, its result, a commissioning report).  At 1 kHz
        building and writing the status was ~10 % of a cycle; nobody reads it faster than every
        few milliseconds, and whatever changes is still published in the cycle it happens."""
        if self._publish_every > 1:
            m, act = self._measured, self._activity
            key = (self._machine.state, len(self._machine.faults), m.homed[0], m.homed[1], m.homed[2], act.phase,
                   self._sessions.status_key(), id(act.commission_report))
            if key == self._published_key and self._cycle - self._published_cycle < self._publish_every:
                return
            self._published_key = key
        self._published_cycle = self._cycle
        self._publish(out, now)

    def _publish(self, out: ControlOutput | None, now: float) -> None:
        """Publish the status of this cycle: its values, copied, in one tuple assigned at once.
        The :class:`StatusSnapshot` is built from it when someone reads it (:meth:`status`):
        most cycles nobody does (the server and the service's watcher read at their own pace)."""
        m = self._measured
        self._published = Published(
            self._machine.state, self._cycle, self.clock.now() if self._opened else 0.0,
            tuple(m.homed), tuple(self._machine.faults), floats3(m.q), floats3(m.qd),
            ZERO3 if out is None else floats3(out.e), ZERO3 if out is None else floats3(out.s), self._u_written,
            self._timing.stats, self._sessions.run_parts(self._activity.progress(now)), self._sessions.last_result(),
            tuple(m.unhomed_why), self._activity.commission_report)
        if self._status_sink is not None:
            self._status_sink(self._published)

    def _initial_status(self) -> None:
        self._status_lock = threading.Lock()    # status() only: the cycle never waits on it
        self._status_cache: tuple[Published, StatusSnapshot] | None = None
        self._publish(None, 0.0)


#: One cycle's status values, copies that nothing changes after the cycle publishes them: the
#: fields of StatusSnapshot before the status turns them into its own types (``run`` as
#: RunInfo's fields, ``unhomed_why`` per joint), without ``driver``.
Published = collections.namedtuple(
    "Published", "state cycle time_s homed faults q qd e s u loop run last_result unhomed_why commission")


def status_of(pub: Published, driver: str) -> StatusSnapshot:
    """The snapshot of one :meth:`ControlLoop._publish` tuple."""
    return StatusSnapshot(
        state=pub.state.name, cycle=pub.cycle, time_s=pub.time_s, homed=pub.homed, faults=pub.faults,
        q=pub.q, qd=pub.qd, e=pub.e, s=pub.s, u=pub.u, loop=pub.loop,
        run=None if pub.run is None else RunInfo(*pub.run), last_result=pub.last_result, driver=driver,
        unhomed_why=tuple(unhomed_reasons(pub.unhomed_why, pub.homed)), commission=pub.commission)


def _guarded(step: Callable[..., object], *args: Any) -> bool:
    """Run one step of the internal-fault path; False if it raised (a bug there must not escape
    the cycle: the outputs are already off and the fault latched by then)."""
    try:
        step(*args)
    except Exception:  # noqa: BLE001 - see the docstring
        return False
    return True

