"""The driver contract, one suite over every driver (python-can's test_interface.py pattern).

Each driver is reached through its rig (tests/support/rigs.py): the driver, open, over a
SimArm.  Effects are polled for up to a generous deadline of device time (real time on emulator
rigs), never timed.
"""
from __future__ import annotations

import os
import threading
import time

import pytest

from controller.arm import ArmConfig
from drivers.base import DEVICE_FAULTS, Command, Feedback
from drivers.registry import create_driver
from support.rigs import Rig, available_rigs, driver_name, poll, rig_factory, rig_params

ARM = ArmConfig()
RIG_NAMES = available_rigs()
PERIOD_S = 0.01


@pytest.fixture(params=rig_params())
def rig(request: pytest.FixtureRequest, tmp_path):
    factory = rig_factory(request.param)
    r = factory(ARM, tmp_path, request)
    try:
        yield r
    finally:
        r.close()


def run_cycles(rig: Rig, u, until, *, deadline_s: float = 2.0) -> Feedback:
    """Cycle read -> write(u, enable) -> advance until ``until(feedback)`` holds."""
    waited = 0.0
    fb = rig.driver.read()
    while not until(fb):
        if waited >= deadline_s:
            raise AssertionError(f"condition not met within {deadline_s} s; last feedback: {fb}")
        rig.driver.write(Command(u, enable=True))
        rig.advance(PERIOD_S)
        waited += PERIOD_S
        fb = rig.driver.read()
    return fb


def enable_with(rig: Rig, u) -> Feedback:
    return run_cycles(rig, u, lambda fb: all(fb.enabled) and any(fb.output))


def read_until_success(rig: Rig, deadline_s: float = 2.0) -> Feedback:
    waited = 0.0
    while True:
        try:
            return rig.driver.read()
        except TimeoutError:
            if waited >= deadline_s:
                raise
            rig.advance(PERIOD_S)
            waited += PERIOD_S


def test_open_close_twice(rig):
    d = rig.driver
    assert d.is_open
    d.close()
    d.close()
    assert not d.is_open
    d.open()
    assert d.is_open
    assert isinstance(d.read(), Feedback)
    d.close()
    d.close()
    assert not d.is_open


def test_read_gives_si_units_with_the_encoder_direction(rig):
    fb = rig.driver.read()
    enc = ARM.encoders
    for j in range(3):
        assert fb.q_rad[j] == pytest.approx(fb.counts[j] * enc.direction[j] / enc.counts_per_rad[j], abs=1e-12)
        assert isinstance(fb.counts[j], int)
    assert fb.faults <= DEVICE_FAULTS
    assert fb.enabled == (False, False, False), "open() powers everything off"
    assert fb.output == (0.0, 0.0, 0.0)
    assert len(fb.home_switch) == 3 and isinstance(fb.estop_input, bool)


@pytest.mark.parametrize("joint", [1, 2, 3])
@pytest.mark.parametrize("sign", [1, -1])
def test_positive_u_moves_the_joint_in_positive_q(rig, joint, sign):
    j = joint - 1
    u = [0.0, 0.0, 0.0]
    u[j] = 0.6 * sign
    fb0 = rig.driver.read()
    q0 = rig.sim.q_true[j]
    fb = run_cycles(rig, tuple(u), lambda fb: abs(fb.q_rad[j] - fb0.q_rad[j]) > 0.05)
    moved_true = rig.sim.q_true[j] - q0
    moved_read = fb.q_rad[j] - fb0.q_rad[j]
    rig.driver.write(Command())
    assert sign * moved_true > 0 and sign * moved_read > 0
    assert moved_read == pytest.approx(moved_true, abs=0.03)


def test_disable_gives_zero_output(rig):
    enable_with(rig, (0.3, 0.0, 0.0))
    rig.driver.write(Command((0.3, 0.0, 0.0), enable=False))
    fb = poll(rig, lambda fb: not any(fb.enabled) and fb.output == (0.0, 0.0, 0.0))
    assert fb.faults == frozenset()
    assert rig.sim.applied == (0.0, 0.0, 0.0)


def test_non_finite_u_is_never_applied(rig):
    fb = run_cycles(rig, (float("nan"), 0.2, 0.0), lambda fb: all(fb.enabled) and fb.output[1] != 0.0)
    assert fb.output[0] == 0.0
    rig.driver.write(Command())


def test_estop_latches_and_enable_is_refused_until_cleared(rig):
    d = rig.driver
    enable_with(rig, (0.3, 0.0, 0.0))
    d.write(Command((0.3, 0.0, 0.0), enable=True, estop=True))
    fb = poll(rig, lambda fb: "estop" in fb.faults)
    assert not any(fb.enabled) and fb.output == (0.0, 0.0, 0.0) and rig.sim.applied == (0.0, 0.0, 0.0)
    for _ in range(5):  # enable is refused while latched
        d.write(Command((0.3, 0.0, 0.0), enable=True))
        rig.advance(PERIOD_S)
        fb = d.read()
        assert not any(fb.enabled) and fb.output == (0.0, 0.0, 0.0)
    rig.sim.faults.press_estop()
    poll(rig, lambda fb: fb.estop_input)
    d.clear_faults()
    for _ in range(5):  # clear is refused while the button is pressed
        rig.advance(PERIOD_S)
        fb = d.read()
        assert "estop" in fb.faults and fb.estop_input
    rig.sim.faults.release_estop()
    fb = poll(rig, lambda fb: not fb.estop_input)
    assert "estop" in fb.faults, "releasing the button does not clear the latch"
    d.clear_faults()
    fb = poll(rig, lambda fb: not fb.faults)
    assert not any(fb.enabled), "clear enables nothing"
    enable_with(rig, (0.3, 0.0, 0.0))


def test_device_watchdog_zeroes_outputs_when_the_host_goes_silent(rig):
    enable_with(rig, (0.3, 0.0, 0.0))
    fb = poll(rig, lambda fb: "watchdog" in fb.faults)  # reads only: no command feeds it
    assert not any(fb.enabled) and fb.output == (0.0, 0.0, 0.0)
    assert rig.sim.applied == (0.0, 0.0, 0.0)
    rig.driver.clear_faults()
    poll(rig, lambda fb: not fb.faults)


def test_a_dropped_reply_is_a_timeout_error(rig):
    rig.sim.faults.drop("all")
    with pytest.raises(TimeoutError):
        for _ in range(50):
            rig.driver.read()
            rig.advance(PERIOD_S)
    rig.sim.faults.stop_dropping()
    assert isinstance(read_until_success(rig), Feedback)


def test_unknown_option_is_a_value_error_naming_it():
    for name in {driver_name(rig) for rig in RIG_NAMES}:
        with pytest.raises(ValueError, match="no_such_option"):
            create_driver(name, ARM, {"no_such_option": 1})


@pytest.mark.parametrize("name", rig_params())
def test_no_threads_or_fds_left_after_close(name, tmp_path, request):
    def fds() -> int:
        return len(os.listdir("/proc/self/fd"))

    threads_before, fds_before = threading.active_count(), fds()
    rig = rig_factory(name)(ARM, tmp_path, request)
    enable_with(rig, (0.2, 0.0, 0.0))
    rig.driver.write(Command())
    rig.close()
    rig.close()
    deadline = time.monotonic() + 5.0  # threads may need a moment to finish after join
    while (threading.active_count(), fds()) != (threads_before, fds_before) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert threading.active_count() == threads_before
    assert fds() == fds_before
