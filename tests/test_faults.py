"""Every fault kind, injected through the loopback driver's sim.faults, through the real loop.

For each: the state and stop category reached, zero output in the same cycle for category 0
(what the simulated device applies), detection within 2 cycles of the condition, latched until
reset, reset refused while the cause persists, and after reset + start no jump in u.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from support.daemon_rig import DaemonRig, calibrate_by_hand, short_move

from controller import plant_model
from controller.arm import ArmConfig
from daemon.cli_format import format_status
from daemon.measurement import Measurement
from daemon.safety import FAULTS, SafetyConfig, State
from daemon.telemetry import PHASE_STOPPING


@pytest.fixture
def rig():
    r = DaemonRig()
    yield r
    r.close()


def _running(rig: DaemonRig, delta: tuple = (0.2, 0.15, -0.15)) -> None:
    assert rig.request("start").ok
    assert rig.request("run", trajectory=short_move(rig, delta), controller="pd").ok
    rig.run_until(lambda: rig.loop.phase == 2, 1500)   # through the approach and the settled start
    rig.cycles(5)
    assert rig.state is State.RUNNING


def _latched_kinds(rig: DaemonRig) -> set[str]:
    return {f.kind for f in rig.loop.status().faults}


def _recover(rig: DaemonRig) -> None:
    """Reset, start: the hold law takes the *measured* pose (no jump to a stale setpoint) and the
    arm stays there.  (u itself may be large for a cycle or two: an unpowered arm sags, and
    catching it takes drive; that is not a jump in the setpoint.)"""
    rig.sim.faults.reset()
    reply = rig.request("reset")
    assert reply.ok, reply.message
    assert rig.state is State.DISABLED
    assert rig.request("start").ok
    q_enable = rig.sim.q_true.copy()
    rig.cycles(1)
    assert np.abs(rig.loop.status().e).max() < 0.01, rig.loop.status().e  # reference = measured pose
    rig.cycles(50)
    assert np.abs(rig.sim.q_true - q_enable).max() < 0.02, rig.sim.q_true - q_enable
    assert np.abs(rig.applied() - plant_model.gravity(plant_model.nominal_params(), rig.sim.q_true)).max() < 0.05
    assert rig.state is State.ENABLED


def _category0_same_cycle(rig: DaemonRig, kind: str, state: State = State.FAULT) -> None:
    assert rig.state is state, (rig.state, rig.loop.status().faults)
    assert kind in _latched_kinds(rig)
    assert FAULTS[kind].category == 0
    assert rig.applied().tolist() == [0.0, 0.0, 0.0]
    assert rig.sim.enabled == (False, False, False)


def test_dropped_replies_are_a_category0_fault_once_they_span_the_miss_span_and_reset_waits_for_the_link(rig):
    _running(rig)
    rig.sim.faults.drop("all")
    rig.cycles(1)
    assert rig.state is State.RUNNING and not rig.loop.status().faults    # one miss is ridden out
    span_cycles = round(rig.loop.safety.driver_miss_span_s / rig.loop.h)
    rig.run_until(lambda: rig.state is not State.RUNNING, span_cycles + 1)
    _category0_same_cycle(rig, "driver_timeout")    # outputs zero in the cycle the span is exceeded
    cause = rig.loop.status().faults[0].cause
    assert "driver_miss_span_s" in cause and "loop.realtime_priority" in cause   # what to check, what to set
    reply = rig.request("reset")
    assert not reply.ok and "device" in reply.message
    assert rig.state is State.FAULT
    _recover(rig)


def test_encoder_jump_is_detected_in_the_cycle_it_happens(rig):
    _running(rig)
    rig.sim.faults.jump(2, 2000)
    rig.cycles(1)
    _category0_same_cycle(rig, "encoder_jump")
    assert rig.loop.status().faults[0].joint == 2
    rig.cycles(20)
    assert rig.state is State.FAULT           # latched
    _recover(rig)


def test_encoder_freeze_is_detected_within_two_cycles_of_the_freeze_window(rig):
    _running(rig, (0.0, 0.5, 0.0))
    rig.sim.faults.freeze(2)
    n = rig.run_until(lambda: rig.state is State.FAULT, 300)
    _category0_same_cycle(rig, "encoder_freeze")
    window = rig.loop.safety.freeze_window_cycles(rig.loop.h)
    assert n >= window
    rig.loop.drain_telemetry()
    data = rig.loop.last_session.data()
    from controller import plant_model

    # The cycles before the fault: the drive beyond gravity was large for the whole window and
    # the fault came at most 2 cycles after the window filled.
    u, q = data["u"][:-1, 1], data["q"][:-1]
    g = np.array([plant_model.gravity(rig.loop.model, qq)[1] for qq in q])
    large = np.abs(u - g) > rig.loop.safety.encoder_freeze_u
    run = 0
    for flag in large[::-1]:
        if not flag:
            break
        run += 1
    assert window <= run <= window + 2
    assert "chatters" not in rig.loop.status().faults[0].cause    # a steady push: no chatter diagnosis
    _recover(rig)


def _freeze_checker(faults: list) -> Measurement:
    """A Measurement whose freeze check runs alone: a powered machine, faults into ``faults``."""
    m = Measurement(arm=ArmConfig(), safety=SafetyConfig(), model=plant_model.nominal_params(), driver=None,
                    period_s=0.01, velocity_filter_hz=0.0, machine=SimpleNamespace(state=State.RUNNING),
                    fault=lambda kind, cause, now, joint=None: faults.append((kind, cause, joint)),
                    new_frame=lambda: None)
    m.q = np.array([0.0, 0.4, -0.9])
    m._prev_counts = (0, 0, 0)
    return m


@pytest.mark.parametrize("alternating", [False, True])
def test_encoder_freeze_says_when_the_drive_alternated_sign_a_chattering_loop(alternating):
    """A frozen count under a steady push is a frozen encoder or a stalled motor; under a drive
    that changes sign every cycle (the rigid-body arm at K_D 1.2, docs/controllers.md) it is a
    chattering loop, and the cause points at the gains.  The fault is the same in both."""
    faults: list = []
    m = _freeze_checker(faults)
    g = plant_model.gravity(m._model, m.q)
    window = SafetyConfig().freeze_window_cycles(0.01)
    for k in range(window):
        push = 0.8 * (-1) ** k if alternating else 0.8
        m._freeze_check(SimpleNamespace(counts=(k + 1, 0, k + 1)), (g[0], g[1] + push, g[2]), now=0.01 * k)
    assert [(kind, joint) for kind, _, joint in faults] == [("encoder_freeze", 2)]
    cause = faults[0][1]
    assert f"for {window} cycles without a count" in cause
    if alternating:
        assert f"changed sign {window - 1} times" in cause and "K_D" in cause, cause
    else:
        assert "changed sign" not in cause, cause


def test_a_chattering_drive_whose_encoder_counts_is_no_freeze():
    faults: list = []
    m = _freeze_checker(faults)
    g = plant_model.gravity(m._model, m.q)
    for k in range(50):
        m._freeze_check(SimpleNamespace(counts=(0, k % 2, 0)), (g[0], g[1] + 0.8 * (-1) ** k, g[2]), now=0.01 * k)
    assert faults == []


def test_estop_input_latches_estop_and_reset_is_refused_while_pressed(rig):
    _running(rig)
    rig.sim.faults.press_estop()
    rig.cycles(1)
    _category0_same_cycle(rig, "estop_input", State.ESTOP)
    reply = rig.request("reset")
    assert not reply.ok and "EMERGENCY" in reply.message
    rig.sim.faults.release_estop()
    rig.cycles(5)
    assert rig.state is State.ESTOP          # releasing the button does not unlatch
    _recover(rig)


def test_operator_estop_latches_and_tells_the_device(rig):
    _running(rig)
    reply = rig.request("estop")
    assert reply.ok
    _category0_same_cycle(rig, "operator_estop", State.ESTOP)
    assert "estop" in rig.sim.latched
    _recover(rig)
    assert "estop" not in rig.sim.latched


def test_device_latched_fault_is_category0_and_reset_waits_for_the_cause(rig):
    _running(rig)
    rig.sim.faults.amplifier_fault = True
    rig.cycles(1)
    _category0_same_cycle(rig, "device_fault")
    reply = rig.request("reset")
    assert not reply.ok and "amplifier" in reply.message
    _recover(rig)


def test_forced_home_switch_on_a_homed_joint_is_category0(rig):
    _running(rig)
    rig.sim.faults.force_switch(3, True)
    rig.cycles(1)
    _category0_same_cycle(rig, "home_switch")
    reply = rig.request("reset")
    assert not reply.ok and "switch" in reply.message
    _recover(rig)


def test_stalled_joint_stops_the_arm_and_latches(rig):
    _running(rig)
    rig.sim.faults.stall(2)
    n = rig.run_until(lambda: rig.state in (State.FAULT, State.STOPPING), 300)
    kinds = _latched_kinds(rig)
    assert kinds & {"encoder_freeze", "following_error", "device_fault"}, kinds
    rig.run_until(lambda: rig.state is State.FAULT, 300)
    assert rig.applied().tolist() == [0.0, 0.0, 0.0]
    assert n <= rig.loop.safety.freeze_window_cycles(rig.loop.h) + 40
    _recover(rig)


def test_following_error_is_a_category1_controlled_stop_then_power_off():
    from daemon.safety import SafetyConfig

    rig = DaemonRig(safety=SafetyConfig(following_error_floor_rad=(0.01, 0.01, 0.01),
                                        following_error_gain_s=(0.0, 0.0, 0.0)))
    try:
        assert rig.request("start").ok
        assert rig.request("run", trajectory=short_move(rig), controller="pd").ok
        rig.run_until(lambda: rig.state is State.STOPPING, 300)
        f = rig.loop.status().faults[0]
        assert f.kind == "following_error" and f.category == 1 and f.joint in (1, 2, 3)
        assert rig.sim.enabled[0]                 # still powered: braking under the PD law
        rig.run_until(lambda: rig.state is State.FAULT, 300)
        assert rig.applied().tolist() == [0.0, 0.0, 0.0]
        msg = rig.request("start").message
        assert "FAULT" in msg and "following error" in msg and "reset" in msg
        _recover(rig)
    finally:
        rig.close()


class _NaNController:
    """Stands in for a tracking controller that outputs a non-finite u."""

    name = "nan"
    n_networks = 0

    def __init__(self, real) -> None:
        self.real = real

    def reset(self) -> None:
        self.real.reset()

    def weight_trace(self):
        return np.zeros(0)

    def step(self, q, qd, ref, h):
        out = self.real.step(q, qd, ref, h)
        out.u = np.array([np.nan, 0.0, 0.0])
        return out


def test_nonfinite_output_is_category0_and_zero_is_written(rig):
    _running(rig)
    rig.loop.replace_tracker(_NaNController(rig.loop.activity.tracker))
    rig.cycles(1)
    _category0_same_cycle(rig, "nonfinite_output")
    _recover(rig)


class _Diverging(_NaNController):
    """Stands in for a tracking controller whose weights diverged."""

    def step(self, q, qd, ref, h):
        from controller.base import ControllerDiverged

        raise ControllerDiverged("actor weights joint 2", 1e9, 100.0)


def _braking_for_a_divergence(rig: DaemonRig) -> None:
    _running(rig)
    rig.loop.replace_tracker(_Diverging(rig.loop.activity.tracker))
    rig.cycles(1)
    assert rig.state is State.STOPPING
    assert _latched_kinds(rig) == {"controller_diverged"}


def test_controller_divergence_is_a_category1_stop(rig):
    _braking_for_a_divergence(rig)
    assert np.all(np.isfinite(rig.applied()))
    rig.run_until(lambda: rig.state is State.FAULT, 300)
    _recover(rig)


def test_every_fault_kind_has_a_category_and_a_remedy():
    for kind, spec in FAULTS.items():
        assert spec.category in (0, 1), kind
        assert spec.meaning and spec.remedy, kind


def _narrow_base_arm(q_max_base: float):
    import dataclasses

    from controller.arm import ArmConfig

    arm = ArmConfig()
    q_max = (q_max_base, *arm.limits.q_max_rad[1:])
    return dataclasses.replace(arm, limits=dataclasses.replace(arm.limits, q_max_rad=q_max))


def test_a_soft_limit_breach_brakes_under_power_and_powers_off_only_when_the_profile_ends():
    rig = DaemonRig(arm=_narrow_base_arm(0.1))
    try:
        assert rig.request("start").ok
        assert rig.request("run", trajectory=short_move(rig, (0.6, 0.0, 0.0)), controller="pd").ok
        rig.run_until(lambda: rig.state is not State.RUNNING, 400)
        assert rig.state is State.STOPPING, rig.loop.status().faults
        assert [(f.kind, f.joint) for f in rig.loop.status().faults] == [("soft_limit", 1)]
        assert rig.sim.enabled == (True, True, True)
        assert rig.loop.status().qd[0] > 0.0                  # still moving outward, braking
        rig.run_until(lambda: rig.state is not State.STOPPING, 300)
        assert rig.state is State.FAULT
        assert rig.loop.status().qd[0] == pytest.approx(0.0, abs=0.05)   # braked to rest, then off
        assert [f.kind for f in rig.loop.status().faults] == ["soft_limit"]
    finally:
        rig.close()


def test_an_arm_resting_beyond_a_soft_limit_does_not_fault_from_velocity_noise():
    rig = DaemonRig(arm=_narrow_base_arm(0.1), initial_q=(0.15, 0.4, -0.9), report_velocity=False,
                    noise_counts=0.3, seed=1)
    try:
        assert rig.request("start").ok
        rig.cycles(200)
        assert rig.state is State.ENABLED, rig.loop.status().faults
    finally:
        rig.close()


def _missing_deadlines(rig: DaemonRig) -> list[bool]:
    """Make the rig's clock report a missed deadline on every tick while the flag is set."""
    from daemon.clock import Tick

    flag = [False]
    wait = rig.clock.wait_next

    def wait_next() -> Tick:
        tick = wait()
        return Tick(tick.lateness_s, 1) if flag[0] else tick

    rig.loop.clock.wait_next = wait_next   # type: ignore[method-assign]
    return flag


def test_overruns_brake_in_the_cycle_they_are_detected_and_stay_one_category1_stop():
    from daemon.loop import LoopConfig

    rig = DaemonRig(loop=LoopConfig(gc_freeze=False, overrun_fault_count=5))
    try:
        missing = _missing_deadlines(rig)
        _running(rig)
        missing[0] = True
        first_bad = rig.loop.cycle_count + 1
        rig.run_until(lambda: rig.state is not State.RUNNING, 10)
        [f] = rig.loop.status().faults
        assert f.kind == "overruns" and f.cycle == first_bad + 4       # the 5th late cycle
        assert rig.state is State.STOPPING
        # the braking profile began in the detection cycle, before that cycle's law ran
        assert rig.loop.phase == PHASE_STOPPING and rig.loop.activity.t_profile == f.time_s == rig.clock.now()
        assert rig.loop.timing.consecutive_bad == 1           # cleared at the fault; this cycle was late
        assert rig.sim.enabled == (True, True, True)
        rig.cycles(20)                                         # still late: the same stop, not power-off
        assert rig.state is State.STOPPING and len(rig.loop.status().faults) == 1
        rig.run_until(lambda: rig.state is State.FAULT, 300)
        missing[0] = False
        assert rig.request("reset").ok and rig.request("start").ok
        rig.cycles(10)
        assert rig.state is State.ENABLED and rig.loop.status().faults == ()
    finally:
        rig.close()


def _incremental_calibrated_rig(**kw) -> DaemonRig:
    """Incremental encoders (counters at 0 at power-up), calibrated as homing would leave them."""
    rig = DaemonRig(absolute=False, **kw)
    calibrate_by_hand(rig)
    return rig


def _outage(rig: DaemonRig, cycles: int) -> None:
    rig.sim.faults.drop("all")
    rig.cycles(cycles)
    rig.sim.faults.stop_dropping()
    rig.cycles(1)


def test_a_long_read_outage_loses_the_incremental_zero_and_run_needs_homing_again():
    rig = _incremental_calibrated_rig()
    try:
        assert rig.request("start").ok
        rig.cycles(5)
        _outage(rig, 200)                                      # 2 s without feedback
        assert rig.state is State.FAULT and "driver_timeout" in _latched_kinds(rig)
        assert rig.loop.status().homed == (False, False, False)
        why = rig.loop.status().unhomed_why
        assert why and "no feedback for 2" in why[0]                  # the status says why, too
        assert "no feedback for 2" in format_status(rig.loop.status().to_dict())
        assert rig.request("reset").ok and rig.request("start").ok
        reply = rig.request("run", trajectory=short_move(rig), controller="pd")
        assert reply.code == "refused" and "not homed" in reply.message
        assert "no feedback for 2" in reply.message
    finally:
        rig.close()


def test_a_single_missed_reply_is_no_fault_and_the_cycle_reuses_the_last_sample(rig):
    _running(rig)
    q_before = rig.loop.measurement.q.copy()
    rig.sim.faults.drop(1)
    rig.cycles(1)
    assert rig.state is State.RUNNING and not rig.loop.status().faults
    assert rig.loop.measurement.missed_reads == 1
    assert np.array_equal(rig.loop.measurement.q, q_before)
    rig.cycles(5)
    assert rig.state is State.RUNNING and not rig.loop.status().faults


def test_a_short_read_outage_keeps_the_zero():
    from daemon.safety import SafetyConfig

    rig = _incremental_calibrated_rig(safety=SafetyConfig(driver_miss_span_s=0.015))
    try:
        assert rig.request("start").ok
        _outage(rig, 2)
        assert rig.state is State.FAULT and rig.loop.status().homed == (True, True, True)
    finally:
        rig.close()


def test_a_device_that_restarted_with_its_counters_at_zero_is_not_trusted():
    rig = _incremental_calibrated_rig()
    try:
        assert rig.request("start").ok
        rig.cycles(5)
        sim = rig.sim
        with sim._lock:                        # a reboot: the device clock and counters start again
            sim._t -= 1.0
            sim._offset = list(sim._raw_counts())
        rig.driver._t_open += 1.0
        rig.cycles(2)
        assert rig.loop.status().homed == (False, False, False)
        assert "restarted" in rig.request("run", trajectory=short_move(rig), controller="pd").message
    finally:
        rig.close()


def test_after_an_outage_the_jump_check_allows_only_a_few_periods_of_motion(rig):
    _running(rig)
    rig.sim.faults.drop("all")
    rig.cycles(200)
    rig.sim.faults.jump(1, 4000)               # about 0.5 rad of counts lost while nobody looked
    rig.sim.faults.stop_dropping()
    rig.cycles(1)
    assert "encoder_jump" in _latched_kinds(rig)


def test_reset_keeps_the_jump_check(rig):
    assert rig.request("estop").ok
    assert rig.request("reset").ok
    rig.sim.faults.jump(2, 2000)
    rig.cycles(1)
    assert _latched_kinds(rig) == {"encoder_jump"}


@pytest.mark.parametrize("error, kind", [(OSError("link gone"), "driver_io"), (TimeoutError("no reply"), "driver_timeout")])
def test_a_failed_zeroing_during_homing_is_a_category0_fault_not_an_escaping_exception(error, kind):
    rig = DaemonRig(absolute=False, initial_q=(-0.3, 0.2, -0.6))
    try:
        def zero_encoders(joints):
            raise error

        rig.driver.zero_encoders = zero_encoders
        assert rig.request("start").ok and rig.request("home").ok
        rig.run_until(lambda: rig.state is not State.HOMING, 3000)
        _category0_same_cycle(rig, kind)
        assert "in the law" in rig.loop.status().faults[0].cause
        assert rig.loop.status().homed == (False, False, False)
    finally:
        rig.close()


def test_an_unexpected_controller_exception_is_a_category0_internal_fault(rig):
    class Broken(_NaNController):
        def step(self, q, qd, ref, h):
            raise IndexError("a bug")

    _running(rig)
    rig.loop.replace_tracker(Broken(rig.loop.activity.tracker))
    rig.cycles(1)
    _category0_same_cycle(rig, "internal")
    assert "IndexError: a bug" in rig.loop.status().faults[0].cause
    _recover(rig)


def test_an_exception_anywhere_in_the_cycle_powers_off_and_answers_the_cycles_requests(rig):
    _running(rig)

    def broken(fb):
        raise KeyError("bug")

    rig.loop.replace_position_checks(broken)
    fut = rig.loop.submit(__import__("daemon.operator").operator.OperatorRequest("stop", source="test"))
    rig.cycles(1)                                    # must not raise
    _category0_same_cycle(rig, "internal")
    assert fut.result(timeout=0).code == "internal"
    assert rig.loop.status().state == "FAULT"
    rig.cycles(3)                                    # the loop goes on cycling, outputs off
    assert rig.sim.enabled == (False, False, False)


def _braking_for_following_error_of_joint_2() -> DaemonRig:
    """Joint 2 lags past a tight following-error limit on a fast move: a category-1 stop, braking
    slowly (a long profile), the stop's fault following_error on joint 2."""
    from daemon.safety import SafetyConfig

    rig = DaemonRig(safety=SafetyConfig(following_error_floor_rad=(0.3, 0.02, 0.3), following_error_gain_s=(0.0, 0.0, 0.0),
                                        encoder_freeze_s=5.0, stop_deceleration_fraction=0.05))
    assert rig.request("start").ok
    assert rig.request("run", trajectory=short_move(rig, delta=(0.0, 0.6, 0.0)), controller="pd").ok
    rig.run_until(lambda: rig.state is State.STOPPING, 800)
    assert [(f.kind, f.joint) for f in rig.loop.status().faults] == [("following_error", 2)]
    return rig


def _cycles_powered_without_a_law(rig: DaemonRig, limit: int) -> tuple[int, int]:
    """Run while STOPPING (at most ``limit`` cycles): (cycles run, cycles the device was enabled
    with u = 0, which no law gives an arm under gravity)."""
    n = dead = 0
    while rig.state is State.STOPPING and n < limit:
        rig.cycles(1)
        n += 1
        if rig.state is State.STOPPING and rig.sim.enabled[0] and not np.any(rig.applied()):
            dead += 1
    return n, dead


def test_a_braking_law_that_keeps_failing_the_same_way_powers_off_instead_of_driving_zero():
    rig = _braking_for_following_error_of_joint_2()
    try:
        rig.sim.faults.stall(2)            # jammed: joint 2 cannot follow the braking profile either
        n, dead = _cycles_powered_without_a_law(rig, 400)
        assert dead == 0
        assert rig.state is State.FAULT and n <= 20, n
        assert rig.applied().tolist() == [0.0, 0.0, 0.0] and rig.sim.enabled == (False, False, False)
        first, second = rig.loop.status().faults
        assert (second.kind, second.joint, second.category) == ("following_error", 2, 1)
        assert second.cause.startswith("controlled stop failed: joint 2") and second.cycle > first.cycle
    finally:
        rig.close()


def test_a_hold_law_that_raises_while_braking_for_a_divergence_powers_off(rig):
    from controller.base import ControllerError

    _braking_for_a_divergence(rig)

    def failing_hold(q, qd, ref, h):
        raise ControllerError("hold law: singular model")

    rig.loop.activity.holder.step = failing_hold
    rig.cycles(1)
    assert rig.state is State.FAULT
    assert rig.applied().tolist() == [0.0, 0.0, 0.0] and rig.sim.enabled == (False, False, False)
    assert rig.loop.status().faults[-1].cause == "controlled stop failed: hold law: singular model"


def test_a_powered_cycle_without_a_law_output_writes_the_safe_command_and_latches(rig):
    from daemon.activity import StateChanged

    _running(rig)

    def law_never_settles(state, now):
        raise StateChanged()

    rig.loop.activity.law = law_never_settles
    rig.cycles(1)
    _category0_same_cycle(rig, "internal")
    assert "no law output in state RUNNING" in rig.loop.status().faults[0].cause


@pytest.mark.parametrize("kind, persists", [("soft_limit", True), ("overruns", True), ("following_error", False),
                                            ("controller_diverged", False), ("homing_failed", False)])
def test_only_soft_limit_and_overruns_may_repeat_while_braking_for_them(kind, persists):
    from daemon.operator import FaultRecord
    from daemon.safety import STOP_FAILED, SafetyMachine

    m = SafetyMachine(state=State.RUNNING)
    m.latch(FaultRecord(0.0, 1, kind, 1, "first", 2))
    assert m.state is State.STOPPING
    tr = m.latch(FaultRecord(0.01, 2, kind, 1, "again", 2))
    if persists:
        assert not tr.accepted and m.state is State.STOPPING and [f.cause for f in m.faults] == ["first"]
    else:
        assert tr.accepted and m.state is State.FAULT
        assert [f.cause for f in m.faults] == ["first", STOP_FAILED + "again"]
        assert not m.latch(FaultRecord(0.02, 3, kind, 1, "latched", 2)).accepted and len(m.faults) == 2
    assert m.is_repeat(kind, 2)


def _cycle_body_fails_every_cycle(rig: DaemonRig) -> None:
    """A bug that fires every cycle after the law (the record no longer builds)."""
    def broken_record(**fields):
        raise KeyError("bug")

    rig.loop.sessions.record = broken_record


def test_a_shutdown_finishes_and_flushes_within_a_few_cycles_when_every_cycle_fails(rig):
    _running(rig)
    _cycle_body_fails_every_cycle(rig)
    rig.cycles(2)
    _category0_same_cycle(rig, "internal")
    rig.loop.request_shutdown()
    rig.run_until(lambda: rig.loop.finished, 10)
    assert rig.sim.enabled == (False, False, False) and rig.applied().tolist() == [0.0, 0.0, 0.0]
    assert rig.loop.drain_telemetry(5.0)
    assert rig.loop.last_session.result["end_reason"] == "fault: internal"


@pytest.mark.parametrize("broken", ["_publish", "_fault", "_end_session"])
def test_a_bug_in_the_fault_path_itself_does_not_escape_the_cycle(rig, broken, monkeypatch):
    _running(rig)

    def bug(*args, **kw):
        raise KeyError(f"bug in {broken}")

    def broken_checks(fb):
        raise KeyError("bug in the cycle")

    monkeypatch.setattr(rig.loop, broken, bug)      # undone before the rig closes
    rig.loop.replace_position_checks(broken_checks)
    rig.cycles(3)                                  # must not raise
    assert rig.state is State.FAULT
    assert rig.applied().tolist() == [0.0, 0.0, 0.0] and rig.sim.enabled == (False, False, False)
    [fault] = rig.loop._machine.faults             # the status may not be published: the machine's own
    assert fault.kind == "internal" and "bug in the cycle" in fault.cause


def test_the_internal_fault_cycle_is_recorded_in_its_session_and_nothing_after_its_end(rig):
    assert rig.request("start").ok
    assert rig.request("run", trajectory=short_move(rig), controller="pd").ok
    rig.cycles(20)
    real_command = rig.loop._command

    def fails_once(u):
        rig.loop._command = real_command
        raise KeyError("one-off bug")

    rig.loop._command = fails_once
    rig.cycles(1)
    fault_cycle = rig.loop.cycle_count
    rig.cycles(3)
    assert rig.loop.drain_telemetry(5.0)
    session = rig.loop.last_session
    cycles = session.data()["cycle"].tolist()
    assert session.result["end_cycle"] == fault_cycle == cycles[-1]
    assert cycles == list(range(cycles[0], fault_cycle + 1))
    assert session.data()["state"][-1] == int(State.FAULT)
    assert session.data()["u"][-1].tolist() == [0.0, 0.0, 0.0]
