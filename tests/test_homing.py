"""Homing on the loopback driver (incremental encoders, power-up pose before every switch)."""
from __future__ import annotations

import numpy as np

from support.daemon_rig import DaemonRig, calibrate_by_hand, short_move, with_homing

from controller.arm import ArmConfig
from daemon.safety import State


def _homed_rig(**kw) -> DaemonRig:
    kw.setdefault("initial_q", (-0.3, 0.2, -0.6))
    return DaemonRig(absolute=False, **kw)


def test_homing_finds_every_switch_edge_and_moves_to_the_ready_pose():
    rig = _homed_rig()
    try:
        assert rig.request("start").ok
        assert not rig.request("run", trajectory=short_move(rig), controller="pd").ok   # not homed
        assert rig.request("home").ok
        assert rig.state is State.HOMING
        rig.run_until(lambda: rig.state is not State.HOMING, 6000)
        assert rig.state is State.ENABLED, rig.loop.status().faults
        status = rig.loop.status()
        assert status.homed == (True, True, True)
        # the calibrated angles agree with the true ones (the switch edge is the reference)
        assert np.allclose(status.q, rig.sim.q_true, atol=2e-3)
        # the PD law of the article (no integral) sags about 0.1 rad under gravity at the elbow
        assert np.allclose(rig.sim.q_true, rig.arm.homing.ready_pose_rad, atol=0.15)
        assert status.last_result.end_reason == "finished"
        # now a run is allowed
        assert rig.request("run", trajectory=short_move(rig), controller="pd").ok
    finally:
        rig.close()


def test_a_missing_switch_times_out_into_a_fault():
    arm = with_homing(ArmConfig(), timeout_s=1.5)
    rig = _homed_rig(arm=arm)
    try:
        rig.sim.faults.force_switch(2, False)
        assert rig.request("start").ok
        assert rig.request("home").ok
        rig.run_until(lambda: rig.state is State.FAULT, 800)
        f = rig.loop.status().faults[0]
        assert f.kind == "homing_failed" and f.category == 1 and f.joint == 2
        assert "1.5 s" in f.cause
        assert rig.sim.applied == (0.0, 0.0, 0.0)
        assert rig.loop.status().homed[1] is False
    finally:
        rig.close()


def test_a_switch_closed_at_the_start_is_left_first():
    # Start the shoulder on its switch: the sequence moves off it against the search direction,
    # then finds the same edge.
    edge = ArmConfig().homing.switch_edge_rad
    rig = _homed_rig(initial_q=(-0.3, edge[1] + 0.01, -0.6))
    try:
        assert rig.request("start").ok
        rig.cycles(1)
        assert rig.driver.read().home_switch[1]
        assert rig.request("home").ok
        rig.run_until(lambda: rig.loop.status().homed[1], 3000)
        assert abs(rig.loop.status().q[1] - rig.sim.q_true[1]) < 2e-3
        rig.request("stop")
        rig.run_until(lambda: rig.state is State.ENABLED, 300)
    finally:
        rig.close()


def test_re_homing_a_joint_whose_zero_drifted_does_not_fault_on_the_old_zero():
    rig = _homed_rig()
    try:
        calibrate_by_hand(rig, (0.0, 0.2, 0.0))       # the shoulder's switch reads 0.2 rad off
        assert rig.request("start").ok and rig.request("home").ok
        assert rig.loop.status().homed == (False, False, False)
        rig.run_until(lambda: rig.state is not State.HOMING, 6000)
        assert rig.state is State.ENABLED, rig.loop.status().faults
        assert np.allclose(rig.loop.status().q, rig.sim.q_true, atol=2e-3)
    finally:
        rig.close()


def test_reset_after_a_home_switch_fault_waits_for_a_consistent_switch():
    rig = _homed_rig()
    try:
        calibrate_by_hand(rig)
        assert rig.request("start").ok
        rig.sim.faults.force_switch(3, True)
        rig.cycles(1)
        assert rig.state is State.FAULT and rig.loop.status().homed[2] is False
        reply = rig.request("reset")
        assert not reply.ok and "joint 3 home switch" in reply.message
        rig.sim.faults.force_switch(3, None)
        assert rig.request("reset").ok
        assert rig.request("start").ok
        assert "not homed" in rig.request("run", trajectory=short_move(rig), controller="pd").message
    finally:
        rig.close()


def test_reset_after_a_hard_limit_fault_waits_until_the_joint_is_back_in_its_span():
    rig = _homed_rig()
    try:
        calibrate_by_hand(rig, (3.5, 0.0, 0.0))      # reads 3.5 rad beyond where the base is
        rig.cycles(1)
        assert rig.state is State.FAULT and rig.loop.status().faults[0].kind == "hard_limit"
        assert rig.loop.status().homed[0] is False
        reply = rig.request("reset")
        assert not reply.ok and "beyond its span" in reply.message
        with rig.sim._lock:                            # moved inside its span by hand (power is off)
            rig.sim._q[0] -= 2.0
        assert rig.request("reset").ok
    finally:
        rig.close()


def _switches(arm: ArmConfig, q_true: np.ndarray) -> tuple[bool, bool, bool]:
    hom = arm.homing
    return tuple(0.0 <= (q_true[j] - hom.switch_edge_rad[j]) * hom.search_direction[j] <= hom.switch_width_rad[j]
                 for j in range(3))  # type: ignore[return-value]


def _run_sequence(arm: ArmConfig, q_true: np.ndarray, overshoot_rad: float = 0.0) -> dict[int, float]:
    """HomingSequence with perfect tracking and a velocity reading of exactly 0 every cycle (the
    worst case of differenced counts at ~1 count per cycle); ``overshoot_rad`` throws the arm on
    past the switch once the search has seen it close.  Returns joint -> true angle where it was zeroed."""
    from daemon.homing import HomingSequence
    from daemon.safety import SafetyConfig

    offset = -q_true.copy()                      # incremental encoders read 0 at power-up
    seq = HomingSequence(arm, SafetyConfig(), q_true + offset, 0.0)
    zeroed: dict[int, float] = {}
    thrown: set[int] = set()
    t = 0.0
    for _ in range(100_000):
        step = seq.step(t, q_true + offset, (0.0, 0.0, 0.0), _switches(arm, q_true))
        assert step.failure is None, step.failure
        if step.zero_joint is not None:
            j = step.zero_joint - 1
            zeroed[j] = float(q_true[j])
            offset[j] = step.offset_rad - q_true[j]
        if step.done:
            return zeroed
        q_true = step.reference.q - offset
        j = seq.joint
        if overshoot_rad and j is not None and j - 1 not in thrown and seq._phase == "search_brake":
            thrown.add(j - 1)  # the search saw the switch close; the arm coasts on past it
            q_true[j - 1] += arm.homing.search_direction[j - 1] * overshoot_rad
            offset[j - 1] -= arm.homing.search_direction[j - 1] * overshoot_rad  # the reference stays put
        t += 0.01
    raise AssertionError("homing did not finish")


def test_the_backoff_edge_is_found_when_the_velocity_reads_zero():
    # Regression: the edge needed a measured velocity in the back-off direction, and at
    # 0.02 rad/s (about one count per cycle) a late cycle on the real clock reads 0: the edge was
    # missed and homing failed 'did not open within 0.2 rad of back-off' (make demo, loaded PC).
    arm = ArmConfig()
    zeroed = _run_sequence(arm, np.array([-0.3, 0.2, -0.6]))
    assert set(zeroed) == {0, 1, 2}
    for j, q in zeroed.items():
        assert abs(q - arm.homing.switch_edge_rad[j]) < 0.003, (j, q)


def test_an_arm_thrown_through_the_switch_is_zeroed_at_the_near_edge_not_the_far_one():
    arm = ArmConfig()
    zeroed = _run_sequence(arm, np.array([-0.3, 0.2, -0.6]), overshoot_rad=0.05)
    for j, q in zeroed.items():
        assert abs(q - arm.homing.switch_edge_rad[j]) < 0.003, (j, q)
