"""The loop itself: clocks, the cycle's order, status snapshots, requests, GC handling."""
from __future__ import annotations

import gc
import time

import numpy as np
import pytest
from hypothesis import given, strategies as st

from support.daemon_rig import DaemonRig, calibrate_by_hand, short_move

from controller.arm import ArmConfig
from controller.factory import ControllersConfig
from daemon.clock import RealClock, SimClock
from daemon.loop import ControlLoop, LoopConfig
from daemon.operator import OperatorRequest, StatusSnapshot
from daemon.safety import SafetyConfig, State
from daemon.velocity import VelocityEstimator
from drivers.loopback import LoopbackDriver


def test_sim_clock_advances_exactly_one_period_per_cycle():
    c = SimClock(0.01)
    for _ in range(100000):
        c.wait_next()
    assert c.now() == 1000.0


def test_real_clock_counts_missed_deadlines_and_skips_without_drifting():
    c = RealClock(0.002)
    c.wait_next()
    time.sleep(0.0105)                 # miss about five deadlines
    tick = c.wait_next()
    assert tick.missed >= 3
    due_before = c._due_ns
    c.wait_next()
    assert c._due_ns - due_before == c._period_ns          # back on the grid, one period later


def test_velocity_estimator_differentiates_and_forgets_a_rezeroed_joint():
    v = VelocityEstimator(0.01)
    v.update((0.0, 0.0, 0.0), None, 0.01)
    assert np.allclose(v.update((0.01, 0.02, -0.01), None, 0.01), (1.0, 2.0, -1.0))
    v.reset([1])
    assert np.allclose(v.update((0.02, 5.0, -0.02), None, 0.01), (1.0, 0.0, -1.0))
    assert np.allclose(v.update((0.03, 5.0, -0.03), (9.0, 9.0, 9.0), 0.01), 9.0)


@pytest.fixture
def rig():
    r = DaemonRig()
    yield r
    r.close()


def test_enable_holds_the_measured_pose_and_status_is_published_each_cycle(rig):
    assert rig.state is State.DISABLED
    assert rig.request("start").ok
    s1 = rig.loop.status()
    rig.cycles(1)
    s2 = rig.loop.status()
    assert s2 is not s1 and s2.cycle == s1.cycle + 1
    assert s2.state == "ENABLED" and s2.homed == (True, True, True)
    assert np.allclose(rig.loop.activity.profile.sample(0.0)[0], s1.q)
    d = s2.to_dict()
    assert d["state"] == "ENABLED" and len(d["q"]) == 3 and d["loop"]["missed_deadlines"] == 0
    rig.cycles(200)
    assert np.allclose(rig.sim.q_true, (0.0, 0.4, -0.9), atol=0.15)      # held (PD sag only)


def test_the_status_read_after_a_cycle_holds_that_cycles_recorded_values(rig):
    # The snapshot is built when read, from the values the cycle published: it must equal what
    # the cycle recorded (q, q', e, s, the u written), be the same object until the next cycle,
    # and keep its values when the measurement changes in place afterwards (a re-zeroing does).
    assert rig.request("start").ok
    assert rig.request("run", trajectory=short_move(rig), controller="pd").ok
    snaps = []
    for _ in range(150):
        rig.cycles(1)
        snap = rig.loop.status()
        assert rig.loop.status() is snap and snap.cycle == rig.loop.cycle_count
        assert rig.loop.published_run() == (snap.run is not None)
        snaps.append(snap)
    assert snaps[-1].run is not None and 0.0 < snaps[-1].run.progress < 1.0 and snaps[-1].state == "RUNNING"
    rig.loop.measurement.q[0] = 123.0
    rig.loop.measurement.homed[1] = False
    late = rig.loop.status()
    assert late is snaps[-1] and late.q[0] != 123.0 and late.homed == (True, True, True)
    rig.cycles(1)
    assert rig.loop.status() is not late
    rig.run_until(lambda: rig.loop.status().run is None, 1000)     # the session's last chunk flushed
    assert rig.loop.drain_telemetry(5.0)
    data = rig.loop.last_session.data()
    row = {int(c): i for i, c in enumerate(data["cycle"])}
    for snap in snaps:
        i = row[snap.cycle]
        for name in ("q", "qd", "e", "s", "u"):
            assert getattr(snap, name) == tuple(data[name][i].tolist()), (snap.cycle, name)
            assert all(type(v) is float for v in getattr(snap, name))


def test_status_read_from_another_thread_is_never_torn(rig):
    # The server reads status() from its own thread while the loop runs cycles: every snapshot
    # it gets is one cycle's values (checked against the telemetry of that cycle).
    import sys
    import threading

    assert rig.request("start").ok
    assert rig.request("run", trajectory=short_move(rig), controller="pd").ok
    stop, seen = threading.Event(), []

    def reader():
        while not stop.is_set():
            seen.append(rig.loop.status())
            time.sleep(0)            # let the loop thread take the GIL between reads

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)      # switch threads often: many reads land mid-cycle
    t = threading.Thread(target=reader)
    t.start()
    try:
        rig.run_until(lambda: not rig.loop.published_run(), 1000)
    finally:
        stop.set()
        t.join(5.0)
        sys.setswitchinterval(interval)
    assert rig.loop.drain_telemetry(5.0)
    data = rig.loop.last_session.data()
    row = {int(c): i for i, c in enumerate(data["cycle"])}
    recorded = [s for s in seen if s.cycle in row]
    assert len({s.cycle for s in recorded}) > 10
    cycles = [s.cycle for s in seen]
    assert cycles == sorted(cycles)
    for snap in recorded:
        i = row[snap.cycle]
        assert snap.q == tuple(data["q"][i].tolist()) and snap.u == tuple(data["u"][i].tolist())


def test_a_run_goes_approach_trajectory_stop_and_holds_at_the_end(rig):
    traj = short_move(rig)
    assert rig.request("start").ok
    reply = rig.request("run", trajectory=traj, controller="pd")
    assert reply.ok and rig.state is State.RUNNING
    assert rig.request("home").code == "refused"          # busy
    rig.run_until(lambda: rig.loop.status().run is None, 1000)
    assert rig.state is State.ENABLED
    assert rig.loop.status().last_result.end_reason == "finished"
    assert np.allclose(rig.sim.q_true, traj.end_q, atol=0.15)


def test_operator_stop_brakes_and_keeps_holding(rig):
    assert rig.request("start").ok
    assert rig.request("run", trajectory=short_move(rig, (0.6, 0.0, 0.0)), controller="pd").ok
    rig.cycles(160)
    reply = rig.request("stop")
    assert reply.ok and rig.state is State.STOPPING
    rig.run_until(lambda: rig.state is State.ENABLED, 200)
    assert rig.loop.status().last_result.end_reason == "operator_stop"
    assert rig.sim.enabled[0]
    assert rig.request("stop").ok and rig.state is State.DISABLED


def test_bad_requests_are_answered_at_once(rig):
    assert rig.loop.submit(OperatorRequest("fly")).result(timeout=0).code == "bad_request"
    assert rig.loop.submit(OperatorRequest("run")).result(timeout=0).code == "bad_request"
    r = rig.loop.submit(OperatorRequest("run", trajectory=short_move(rig), controller="nope")).result(timeout=0)
    assert r.code == "bad_request" and "nope" in r.message


def test_gc_is_frozen_while_powered_and_released_when_disabled():
    rig = DaemonRig(loop=LoopConfig(gc_freeze=True))
    try:
        assert gc.isenabled()
        rig.request("start")
        rig.cycles(2)
        assert not gc.isenabled()
        rig.request("stop")
        rig.cycles(2)
        assert gc.isenabled()
        rig.request("start")
        rig.cycles(2)
    finally:
        rig.close()
    assert gc.isenabled()


def test_the_loop_period_must_match_the_clock():
    arm = ArmConfig()
    clock = SimClock(0.001)
    with pytest.raises(ValueError, match="period"):
        ControlLoop(arm=arm, driver=LoopbackDriver(arm, None, clock.now), controllers=ControllersConfig(),
                    loop=LoopConfig(), safety=SafetyConfig(), clock=clock, run_root=None)


def test_run_on_a_real_clock_returns_after_shutdown_from_another_thread():
    import threading

    arm = ArmConfig()
    clock = RealClock(0.005)
    loop = ControlLoop(arm=arm, driver=LoopbackDriver(arm, None, clock.now), controllers=ControllersConfig(),
                       loop=LoopConfig(period_s=0.005, gc_freeze=False), safety=SafetyConfig(), clock=clock,
                       run_root=None)
    loop.open()
    t = threading.Thread(target=loop.run)
    t.start()
    fut = loop.submit(OperatorRequest("start"))
    assert fut.result(timeout=5).ok
    n = loop.cycle_count
    time.sleep(0.05)
    assert loop.cycle_count > n
    loop.request_shutdown()
    t.join(timeout=5)
    assert not t.is_alive() and loop.finished and loop.state is State.DISABLED
    loop.close()


def test_a_cancelled_request_is_skipped_and_its_run_directory_removed(tmp_path):
    rig = DaemonRig(run_root=tmp_path)
    try:
        start = rig.loop.submit(OperatorRequest("start", source="test"))
        assert start.cancel()                       # what the server does when its reply timed out
        rig.cycles(2)
        assert rig.state is State.DISABLED and rig.sim.enabled == (False, False, False)
        assert rig.request("start").ok
        run = rig.loop.submit(OperatorRequest("run", trajectory=short_move(rig), controller="pd", source="test"))
        [run_dir] = list(tmp_path.iterdir())        # made in submit, in the caller's thread
        assert run.cancel()
        rig.cycles(2)
        rig.loop.drain_telemetry()
        assert rig.state is State.ENABLED and rig.loop.status().run is None
        assert not run_dir.exists()
    finally:
        rig.close()


def test_requests_never_taken_are_refused_at_close_and_leave_no_run_directory(tmp_path):
    rig = DaemonRig(run_root=tmp_path)
    fut = rig.loop.submit(OperatorRequest("home", source="test"))
    assert len(list(tmp_path.iterdir())) == 1
    rig.close()
    assert fut.result(timeout=0).code == "refused"
    assert list(tmp_path.iterdir()) == []


def test_a_second_reset_in_the_same_cycle_is_refused_not_lost(rig):
    assert rig.request("estop").ok
    first = rig.loop.submit(OperatorRequest("reset", source="test"))
    second = rig.loop.submit(OperatorRequest("reset", source="test"))
    rig.cycles(3)
    assert first.done() and second.done()
    assert first.result().ok and rig.state is State.DISABLED
    assert second.result().code == "refused" and "already in progress" in second.result().message


def _delayed_rig() -> DaemonRig:
    return DaemonRig(loop=LoopConfig(gc_freeze=False, controller_delay_cycles=1), report_velocity=False)


def test_start_gives_the_hold_law_no_commands_from_before_the_power_on():
    rig = _delayed_rig()
    try:
        assert rig.request("start").ok
        rig.cycles(50)
        assert rig.request("estop").ok
        assert rig.request("reset").ok
        assert rig.request("start").ok             # the start cycle stepped the hold law once
        history = list(rig.loop.activity.holder._history)
        assert all(np.all(u == 0.0) for u in history[:-1]) and np.any(history[-1] != 0.0)
    finally:
        rig.close()


def test_tracking_begins_with_the_hold_laws_commands_in_flight():
    rig = _delayed_rig()
    try:
        assert rig.request("start").ok
        assert rig.request("run", trajectory=short_move(rig), controller="pd").ok
        tracker = rig.loop.activity.tracker
        rig.run_until(lambda: rig.loop.phase == 2, 300)
        # The hold law's last command is in the tracker's history, not a zero.
        held = rig.loop.activity.holder._history[-1]
        assert np.any(held != 0.0) and np.array_equal(tracker._history[0], held)
    finally:
        rig.close()


def test_the_stop_signal_handler_only_sets_flags_and_the_stop_is_announced_once_outside_it():
    import os
    import signal as signal_module
    from types import SimpleNamespace

    from structlog.testing import capture_logs

    from daemon.service import Service

    asked: list[str] = []
    sent: list[str] = []
    svc = Service(SimpleNamespace())
    svc.notifier = SimpleNamespace(stopping=lambda status: sent.append(status))
    before = signal_module.getsignal(signal_module.SIGTERM), signal_module.getsignal(signal_module.SIGINT)
    try:
        svc._install_signals(SimpleNamespace(request_shutdown=lambda: asked.append("shutdown")))
        with capture_logs() as logs:
            os.kill(os.getpid(), signal_module.SIGTERM)
            os.kill(os.getpid(), signal_module.SIGTERM)
        assert asked == ["shutdown"] and logs == [] and sent == []
        with capture_logs() as logs:
            svc._announce_stop()
            svc._announce_stop()
        assert sent == ["controlled stop"]
        assert [(e["event"], e["signal"], e["signals"]) for e in logs] == [("shutdown_requested", "SIGTERM", 2)]
    finally:
        signal_module.signal(signal_module.SIGTERM, before[0])
        signal_module.signal(signal_module.SIGINT, before[1])


def test_the_busy_time_covers_the_work_after_the_write():
    """``loop.busy_*`` runs from a cycle's wake-up to the next wait, so it includes what runs
    after the write (here a 2 ms ``until`` standing in for the loop process's IPC), which the
    execution time (wake-up to write) does not: that sum is what decides a missed deadline."""
    rig = DaemonRig(loop=LoopConfig(gc_freeze=False, stats_window_cycles=64))
    calls = 0

    def after_cycle() -> bool:
        nonlocal calls
        calls += 1
        t_end = time.perf_counter() + 0.002
        while time.perf_counter() < t_end:
            pass
        return calls >= 130

    try:
        rig.loop.run(until=after_cycle)
        stats = rig.loop.status().loop
        # By construction every busy time is its cycle's execution + 2 ms or more.
        assert stats.busy_p50_s >= 0.002 and stats.busy_p50_s > stats.exec_p50_s
        assert stats.busy_max_s >= stats.busy_p99_s >= stats.busy_p50_s
    finally:
        rig.close()


def _published_cycles(rig: DaemonRig, n: int) -> list[int]:
    """The status's cycle after each of ``n`` cycles."""
    seen = []
    for _ in range(n):
        rig.loop.run_cycle()
        seen.append(rig.loop.status().cycle)
    return seen


def test_at_a_1_ms_period_the_status_is_published_every_10_ms_and_any_change_at_once():
    """``loop.status_interval_s`` (10 ms by default, the article's period): at 1 kHz a quiet
    status is published every tenth cycle, and a state change (start, then estop) is in the
    status of the very cycle that made it, whatever the interval."""
    rig = DaemonRig(loop=LoopConfig(gc_freeze=False, period_s=0.001))
    try:
        quiet = _published_cycles(rig, 40)
        assert len(set(quiet)) == 4 and all(rig.loop.cycle_count - 40 < c for c in quiet)
        assert all(b - a in (0, 10) for a, b in zip(quiet, quiet[1:]))
        for kind, state in (("start", "ENABLED"), ("estop", "ESTOP")):
            fut = rig.loop.submit(OperatorRequest(kind, source="test"))
            while not fut.done():
                rig.loop.run_cycle()
            snap = rig.loop.status()
            assert fut.result().ok and snap.state == state and snap.cycle == rig.loop.cycle_count
    finally:
        rig.close()


def _operator_view(snap: StatusSnapshot) -> tuple:
    """What an operator or a waiting command acts on: the state, the faults, homing, the run and
    its end.  (Not the result's indices: the telemetry writer thread adds them when it is done.)"""
    return (snap.state, tuple((f.kind, f.cycle) for f in snap.faults), tuple(snap.homed),
            snap.run.trajectory if snap.run else None,
            snap.last_result.end_reason if snap.last_result else None, snap.commission)


def test_at_1_khz_every_change_an_operator_acts_on_is_published_in_the_cycle_it_happens():
    """Two rigs in lockstep on the same deterministic scenario, one publishing every tenth quiet
    cycle (the default interval at 1 kHz), one every cycle: after every cycle their statuses
    agree on the state, the faults (a second one latched while already in FAULT too), the homed
    flags (set by a calibration, lost by a fault), the run and how it ended; and the result's
    indices are published in the first cycle after the writer has them.  (Each of these fails
    when its term is taken out of ``_publish_when_due``'s key.)"""
    rigs = [DaemonRig(absolute=False, loop=LoopConfig(gc_freeze=False, period_s=0.001, status_interval_s=s))
            for s in (0.01, 0.0)]
    throttled, every = rigs
    assert throttled.loop._publish_every == 10 and every.loop._publish_every == 1
    compared = 0

    def lockstep(n: int = 1, action=None) -> list:
        nonlocal compared
        results = [action(r) if action else None for r in rigs]
        for _ in range(n):
            for r in rigs:
                r.loop.run_cycle()
            assert _operator_view(throttled.loop.status()) == _operator_view(every.loop.status()), \
                f"cycle {throttled.loop.cycle_count}"
            compared += 1
        return results

    try:
        lockstep(5)
        lockstep(3, calibrate_by_hand)             # what a homing leaves, in one step
        assert throttled.loop.status().homed == (True, True, True)
        starts = lockstep(3, lambda r: r.loop.submit(OperatorRequest("start", source="test")))
        assert all(f.done() and f.result().ok for f in starts)
        lockstep(7)
        runs = lockstep(1, lambda r: r.loop.submit(OperatorRequest("run", trajectory=short_move(r),
                                                                   controller="pd", source="test")))
        for _ in range(8000):
            lockstep()
            if throttled.loop.status().last_result is not None:
                break
        assert all(f.result().ok for f in runs)
        assert throttled.loop.status().last_result.end_reason == "finished"
        lockstep(7)
        # The result's indices come from the telemetry writer's thread, at a moment of its own;
        # once they are there, the next cycle publishes them, quiet as it is.
        assert all(r.loop._writer.drain(30.0) for r in rigs)
        lockstep()
        assert [bool(r.loop.status().last_result.indices) for r in rigs] == [True, True]
        lockstep(3, lambda r: r.sim.faults.force_switch(3, True))   # a home switch where it cannot be
        lockstep(20)
        assert throttled.state is State.FAULT and not all(throttled.loop.status().homed)
        lockstep(3, lambda r: r.loop.latch_fault("server_lost", "test: a second fault while in FAULT"))
        lockstep(7)
        assert len(throttled.loop.status().faults) >= 2
        lockstep(3, lambda r: r.sim.faults.force_switch(3, None))
        resets = lockstep(5, lambda r: r.loop.submit(OperatorRequest("reset", source="test")))
        assert all(f.done() for f in resets)
        lockstep(15)
        assert compared > 2000
    finally:
        for r in rigs:
            r.close()


@pytest.mark.parametrize("period_s, interval_s", [(0.01, 0.01), (0.001, 0.0), (0.002, 0.002), (0.02, 0.01)])
def test_the_status_is_published_every_cycle_at_periods_no_shorter_than_the_interval(period_s, interval_s):
    rig = DaemonRig(loop=LoopConfig(gc_freeze=False, period_s=period_s, status_interval_s=interval_s))
    try:
        seen = _published_cycles(rig, 10)
        assert seen == list(range(seen[0], seen[0] + 10)) and seen[-1] == rig.loop.cycle_count
    finally:
        rig.close()


@given(period_s=st.floats(0.0002, 0.1), interval_s=st.floats(0.0, 1.0))
def test_a_quiet_status_is_published_at_the_first_cycle_the_interval_allows(period_s, interval_s):
    """``status_every_cycles`` cycles span the interval and one fewer would not (up to the float
    error of the ratio), so a quiet status is never older than the interval plus a period; the
    server paces status polling to the same span (daemon/service.py)."""
    n = LoopConfig(period_s=period_s, status_interval_s=interval_s).status_every_cycles
    assert n >= 1
    assert n * period_s >= interval_s * (1 - 1e-9)
    assert n == 1 or (n - 1) * period_s < interval_s
