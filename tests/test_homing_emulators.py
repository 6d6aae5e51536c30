"""Homing through both device emulators (issue 5): the daemon's real ControlLoop on the real
clock, driving the scorbot-serial driver over a pty to the serial box emulator and the daq-can
driver over python-can's virtual bus to the DAQ node emulator.

The emulators run their simulated arm on the monotonic clock, so these tests run in real time.
To keep a whole homing to a few seconds the arm config puts every switch edge a little beyond
the simulated arm's power-up pose in its search direction and the ready pose at that pose.  The
tests poll with generous deadlines and never judge durations.
"""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator, Sequence

import numpy as np
import pytest

from support.daemon_rig import with_homing
from support.rig_can import TOLERANT_OPTIONS as CAN_TOLERANT_OPTIONS
from support.rig_can import TOLERANT_SIM, CanRig, unique_channel
from support.rig_serial import SerialRig

from controller.arm import ArmConfig
from controller.factory import ControllersConfig
from daemon.clock import RealClock
from daemon.loop import ControlLoop, LoopConfig
from daemon.operator import OperatorReply, OperatorRequest
from daemon.safety import FAULTS, SafetyConfig, State
from drivers.base import Driver
from drivers.sim_arm import SimArm, SimArmOptions

#: The simulated arm's power-up pose [rad] (well inside every limit).
START_Q = (-0.3, 0.2, -0.6)

#: How far beyond the start pose each switch edge sits in its search direction [rad].
EDGE_AHEAD_RAD = 0.08

#: Generous wall-clock deadlines [s] for polling; never asserted as durations.
HOMING_DEADLINE_S = 60.0
FAULT_DEADLINE_S = 30.0

#: The calibration's bookkeeping [counts]: once the encoder is zeroed, the calibrated angle is the
#: switch edge plus the travel since the zero; quantisation (half a count at the zero and at each
#: read) and the hold's drift between the loop's read and the test's look at the truth.
COUNTS_TOLERANCE = 3

#: How far from the true switch edge the zero may be taken [rad].  The loop sees the edge up to a
#: cycle after the crossing and the zero lands a link round trip later, the arm backing off at
#: 0.02 rad/s: 0-4 counts on an idle machine, up to about 60 counts (0.009 rad) with three
#: CPU-bound processes on two cores.  Half the switch width still tells the near edge from the
#: far one (0.03 rad on) and from a zero taken at the search's closing.
EDGE_TOLERANCE_RAD = 0.015


def _quick_arm(timeout_s: float = 30.0) -> ArmConfig:
    """The shipped arm with its home switches just ahead of :data:`START_Q` and the ready pose at
    :data:`START_Q`, so that a homing is short.  ``timeout_s`` is the per-joint homing limit."""
    arm = ArmConfig()
    d = arm.homing.search_direction
    edges = tuple(START_Q[j] + d[j] * EDGE_AHEAD_RAD for j in range(3))
    return with_homing(arm, switch_edge_rad=edges, ready_pose_rad=START_Q, timeout_s=timeout_s)


class _ZeroProbe:
    """Wraps ``driver.zero_encoders`` to record the simulated arm's true angle of each joint just
    before and just after its zero (the device or the host-side offset takes it in between)."""

    def __init__(self, driver: Driver, sim: SimArm) -> None:
        self.true_at_zero: dict[int, tuple[float, float]] = {}
        zero = driver.zero_encoders

        def probed(joints: Sequence[int]) -> None:
            before = sim.q_true
            zero(joints)
            after = sim.q_true
            for j in joints:
                self.true_at_zero[j] = (float(before[j - 1]), float(after[j - 1]))

        driver.zero_encoders = probed  # type: ignore[method-assign]


class _Bench:
    """A driver-and-emulator rig under a real-time ControlLoop, opened; call :meth:`close`."""

    def __init__(self, rig: SerialRig | CanRig, arm: ArmConfig) -> None:
        self.rig = rig
        # The test is about homing, not timing: a loaded shared machine may miss many deadlines
        # in a row, which must not end the homing in an "overruns" fault.
        loop = LoopConfig(gc_freeze=False, overrun_fault_count=100000)
        self.loop = ControlLoop(arm=arm, driver=rig.driver, controllers=ControllersConfig(), loop=loop,
                                safety=SafetyConfig(), clock=RealClock(loop.period_s), run_root=None)
        try:
            self.loop.open()
        except BaseException:
            rig.close()
            raise

    @property
    def state(self) -> State:
        return self.loop.state

    def request(self, kind: str) -> OperatorReply:
        """Submit ``kind`` and run cycles until it is answered."""
        fut = self.loop.submit(OperatorRequest(kind, source="test"))
        self.run_until(fut.done, 10.0, f"an answer to {kind!r}")
        return fut.result()

    def run_until(self, predicate: Callable[[], bool], deadline_s: float, what: str) -> None:
        """Run loop cycles on the real clock until ``predicate()``; fail naming ``what`` and the
        loop's state if it does not hold within ``deadline_s`` of wall time."""
        end = time.monotonic() + deadline_s
        while not predicate():
            if time.monotonic() > end:
                status = self.loop.status()
                raise AssertionError(f"no {what} within {deadline_s:g} s: state {self.state.name}, "
                                     f"homed {status.homed}, faults {[f.cause for f in status.faults]}")
            self.loop.run_cycle()

    def close(self) -> None:
        try:
            self.loop.close()
        finally:
            self.rig.close()


def _serial_rig(arm: ArmConfig, request: pytest.FixtureRequest) -> SerialRig:
    return SerialRig(arm, sim_options=SimArmOptions(initial_q_rad=START_Q))


def _can_rig(arm: ArmConfig, request: pytest.FixtureRequest) -> CanRig:
    sim = dataclasses.replace(TOLERANT_SIM, initial_q_rad=START_Q)
    return CanRig(arm, unique_channel(request), CAN_TOLERANT_OPTIONS, sim)


@pytest.fixture(params=[_serial_rig, _can_rig], ids=["scorbot-serial", "daq-can"])
def make_bench(request: pytest.FixtureRequest) -> Iterator[Callable[[ArmConfig], _Bench]]:
    """A factory of benches over the parametrized emulator; every bench made is closed after the test."""
    benches: list[_Bench] = []

    def make(arm: ArmConfig) -> _Bench:
        bench = _Bench(request.param(arm, request), arm)
        benches.append(bench)
        return bench

    yield make
    for bench in benches:
        bench.close()


def test_homing_through_the_emulator_calibrates_every_joint_and_ends_at_the_ready_pose(make_bench):
    arm = _quick_arm()
    bench = make_bench(arm)
    sim = bench.rig.sim
    probe = _ZeroProbe(bench.rig.driver, sim)
    assert bench.request("start").ok
    assert bench.request("home").ok
    assert bench.state is State.HOMING
    bench.run_until(lambda: bench.state is not State.HOMING, HOMING_DEADLINE_S, "end of homing")
    status = bench.loop.status()
    assert bench.state is State.ENABLED, status.faults
    assert status.homed == (True, True, True)
    assert status.last_result is not None and status.last_result.end_reason == "finished"
    # Wait for the arm to rest so that the loop's last read and the truth are the same pose.
    bench.run_until(lambda: bool(np.all(np.abs(sim.qd_true) < 0.005)), 10.0, "arm at rest")
    bench.loop.run_cycle()
    q_cal, q_true = np.array(bench.loop.status().q), sim.q_true
    counts_per_rad = np.array(arm.encoders.counts_per_rad)
    assert sorted(probe.true_at_zero) == [1, 2, 3]
    for j in range(3):
        before, after = probe.true_at_zero[j + 1]
        edge = arm.homing.switch_edge_rad[j]
        where = f"joint {j + 1}: zeroed at {after:.5f} rad (edge {edge:.5f}), calibrated {q_cal[j]:.5f}, true {q_true[j]:.5f}"
        # the zero was taken at the edge the arm backed off from ...
        assert abs(after - edge) <= EDGE_TOLERANCE_RAD, where
        # ... and the calibrated angle is the edge plus the true travel since (a few counts).
        expected = edge + (q_true[j] - after)
        assert abs(q_cal[j] - expected) <= COUNTS_TOLERANCE / counts_per_rad[j] + abs(after - before), where
    # the hold law (PD without integral) sags somewhat under gravity at the elbow
    assert np.allclose(q_true, arm.homing.ready_pose_rad, atol=0.15), q_true
    assert bench.state is State.ENABLED


def test_a_missing_switch_ends_homing_in_a_homing_fault_with_zero_outputs(make_bench):
    arm = _quick_arm(timeout_s=1.0)
    # The first joint homed (the shoulder): with its switch held open the search runs into the timeout.
    joint = arm.homing.order[0]
    bench = make_bench(arm)
    sim = bench.rig.sim
    sim.faults.force_switch(joint, False)
    assert bench.request("start").ok
    assert bench.request("home").ok
    bench.run_until(lambda: bench.state is State.FAULT, FAULT_DEADLINE_S, "homing fault")
    status = bench.loop.status()
    fault = status.faults[0]
    assert fault.kind == "homing_failed" and fault.joint == joint, fault
    assert fault.category == FAULTS["homing_failed"].category == 1
    assert "1 s" in fault.cause, fault.cause
    assert status.homed == (False, False, False)
    # the device applies zero (polled: the emulator applies the last command it received)
    bench.run_until(lambda: sim.applied == (0.0, 0.0, 0.0), 10.0, "zero outputs on the device")
    assert sim.enabled == (False, False, False)
