"""The daq-can driver against the DAQ node emulator over python-can's virtual bus (one channel per
test), the node's protocol logic on its own (deterministic, no bus), and the console script.

Nothing here asserts a duration: effects are polled for with generous deadlines."""
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from config.schema import ConfigError
from controller.arm import ArmConfig
from drivers import can_codec as cc
from drivers.base import Command, DriverIOError, DriverTimeout
from drivers.daq_can import DaqCanDriver, _FrameRouter
from drivers.emulators import can_daq
from drivers.emulators.can_daq import CanDaqNode, start_emulator_thread
from drivers.sim_arm import SimArm, SimArmOptions
from support.rig_can import TOLERANT_OPTIONS, TOLERANT_SIM, CanRig, unique_channel

ARM = ArmConfig()


@pytest.fixture
def channel(request):
    return unique_channel(request)


@pytest.fixture
def rig(channel):
    r = CanRig(ARM, channel, TOLERANT_OPTIONS, TOLERANT_SIM)
    yield r
    r.close()


def poll(rig, predicate, deadline_s=3.0, command=None):
    """Read (and write ``command`` each cycle, to keep the watchdog fed) until predicate(feedback)."""
    end = time.monotonic() + deadline_s
    while True:
        fb = rig.driver.read()
        if predicate(fb):
            return fb
        if time.monotonic() > end:
            raise AssertionError(f"condition not met within {deadline_s} s; last feedback: {fb}")
        if command is not None:
            rig.driver.write(command)
        time.sleep(0.005)


class Spy:
    """A third bus on the channel that records every frame (the virtual bus copies to all)."""

    def __init__(self, channel):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames = []

    def drain(self):
        while (msg := self.bus.recv(timeout=0.02)) is not None:
            self.frames.append((msg.arbitration_id, bytes(msg.data)))
        return self.frames

    def send(self, message):
        arbitration_id, data = message.encode()
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def close(self):
        self.bus.shutdown()


# -- lifecycle ----------------------------------------------------------------------------------
def test_open_starts_the_node_and_powers_off(channel):
    emulator = start_emulator_thread(ARM, channel=channel)
    spy = Spy(channel)
    driver = DaqCanDriver(ARM, {"interface": "virtual", "channel": channel, **TOLERANT_OPTIONS})
    try:
        driver.open()
        assert emulator.node.state == cc.STATE_OPERATIONAL
        frames = spy.drain()
        assert (0x000, bytes.fromhex("01 01")) in frames  # NMT start node 1
        dac = [d for i, d in frames if i == 0x201]
        assert dac and dac[0][:7] == bytes(7)  # 0 mV, ctrl 0
        assert any(i == 0x701 and d == b"\x05" for i, d in frames)  # operational heartbeat
        fb = driver.read()
        assert fb.enabled == (False, False, False) and fb.faults == frozenset()
        driver.close()
        frames = spy.drain()
        assert (0x000, bytes.fromhex("02 01")) in frames  # NMT stop on close
        assert emulator.node.state == cc.STATE_STOPPED
    finally:
        driver.close()
        spy.close()
        emulator.stop()


def test_close_twice_and_no_leaked_threads(channel):
    before = set(threading.enumerate())
    r = CanRig(ARM, channel, TOLERANT_OPTIONS)
    r.driver.read()
    r.close()
    r.close()
    r.driver.close()
    assert set(threading.enumerate()) <= before
    with pytest.raises(DriverIOError, match="not open"):
        r.driver.read()
    with pytest.raises(DriverIOError, match="not open"):
        r.driver.write(Command())


def test_context_manager_closes(channel):
    emulator = start_emulator_thread(ARM, channel=channel)
    try:
        with DaqCanDriver(ARM, {"interface": "virtual", "channel": channel, **TOLERANT_OPTIONS}) as d:
            assert d.is_open and d.read().faults == frozenset()
        assert not d.is_open and d.bus is None
    finally:
        emulator.stop()


def test_no_node_is_a_timeout_naming_the_heartbeat(channel):
    driver = DaqCanDriver(ARM, {"interface": "virtual", "channel": channel, "open_timeout_s": 0.15})
    before = set(threading.enumerate())
    with pytest.raises(TimeoutError, match="no HEARTBEAT .*0x701"):
        driver.open()
    assert not driver.is_open and set(threading.enumerate()) <= before


def test_node_that_never_becomes_operational(channel):
    spy = Spy(channel)
    driver = DaqCanDriver(ARM, {"interface": "virtual", "channel": channel, "open_timeout_s": 0.3})
    timer = threading.Timer(0.05, spy.send, (cc.Heartbeat(1, cc.STATE_PRE_OPERATIONAL),))
    timer.start()
    try:
        with pytest.raises(TimeoutError, match="did not become operational.*pre-operational"):
            driver.open()
        assert (0x000, b"\x01\x01") in spy.drain()
    finally:
        timer.join()
        spy.close()


def test_heartbeat_of_another_node_is_not_enough(channel):
    emulator = start_emulator_thread(ARM, channel=channel, node_id=2)
    driver = DaqCanDriver(ARM, {"interface": "virtual", "channel": channel, "open_timeout_s": 0.25})
    try:
        with pytest.raises(TimeoutError, match="node 1"):
            driver.open()
    finally:
        emulator.stop()


# -- options --------------------------------------------------------------------------------------
@pytest.mark.parametrize("options, key", [
    ({"bitrat": 500000}, "bitrat"),
    ({"node_id": 0}, "node_id"),
    ({"node_id": 128}, "node_id"),
    ({"mv_limit": 20000}, "mv_limit"),
    ({"heartbeat_timeout_s": 0.05}, "heartbeat_timeout_s"),
    ({"max_consecutive_misses": 0}, "max_consecutive_misses"),
    ({"channel": 3}, "channel"),
])
def test_bad_options_are_value_errors_naming_the_option(options, key):
    with pytest.raises(ConfigError, match=key):
        DaqCanDriver(ARM, options)


def test_unknown_interface_is_a_value_error_at_open():
    with pytest.raises(ValueError, match="interface = 'vcan'"):
        DaqCanDriver(ARM, {"interface": "vcan"}).open()


def test_unavailable_interface_is_an_os_error():
    # this machine has no AF_CAN; where it has, can-no-such-netdev still does not exist
    with pytest.raises(OSError, match="can-no-such"):
        DaqCanDriver(ARM, {"interface": "socketcan", "channel": "can-no-such"}).open()


# -- the cycle ------------------------------------------------------------------------------------
def test_read_units_and_signs(channel):
    pose = (0.5, 0.3, -0.7)
    r = CanRig(ARM, channel, TOLERANT_OPTIONS, SimArmOptions(absolute_encoders=True, initial_q_rad=pose))
    try:
        for j in (1, 2, 3):
            r.sim.faults.stall(j)
        time.sleep(0.02)  # let the emulator thread take the stall into its next step
        fb = r.driver.read()
        q_true = r.sim.q_true
        enc = ARM.encoders
        for j in range(3):
            assert fb.q_rad[j] == pytest.approx(q_true[j], abs=1.0 / enc.counts_per_rad[j])
            assert fb.counts[j] == round(q_true[j] * enc.counts_per_rad[j] * enc.direction[j])
            assert fb.q_rad[j] == fb.counts[j] * enc.direction[j] / enc.counts_per_rad[j]
        assert fb.counts[0] < 0 and fb.counts[1] < 0 and fb.counts[2] < 0  # directions -1, -1, +1
        assert fb.qd_rad_s is None and fb.referenced is False
    finally:
        r.close()


def test_positive_u_moves_the_base_positive_and_output_is_reported(rig):
    q0 = rig.sim.q_true[0]
    cmd = Command((0.4, 0.0, 0.0), enable=True)
    rig.driver.write(cmd)
    fb = poll(rig, lambda f: rig.sim.q_true[0] > q0 + 0.02, command=cmd)
    assert fb.enabled == (True, True, True)
    assert fb.output == pytest.approx((0.4, 0.0, 0.0))
    assert rig.sim.applied == pytest.approx((0.4, 0.0, 0.0))
    fb = poll(rig, lambda f: f.q_rad[0] > 0.01, command=cmd)
    rig.driver.write(Command())
    fb = poll(rig, lambda f: not any(f.enabled))
    assert rig.sim.applied == (0.0, 0.0, 0.0) and fb.output == (0.0, 0.0, 0.0)


def test_dac_scaling_limit_and_u_clamp(channel):
    r = CanRig(ARM, channel, {**TOLERANT_OPTIONS, "mv_per_u": 5000.0, "mv_limit": 2000}, TOLERANT_SIM)
    try:
        r.driver.write(Command((0.3, -0.2, 0.1), enable=True))
        # the emulator reads mV with its own 10000 mV per u: 1500 mV -> 0.15
        poll(r, lambda f: r.sim.applied == pytest.approx((0.15, -0.1, 0.05)),
             command=Command((0.3, -0.2, 0.1), enable=True))
        cmd = Command((1.0, -7.0, math.nan), enable=True)  # limited to 2000 mV; NaN -> 0
        poll(r, lambda f: r.sim.applied == pytest.approx((0.2, -0.2, 0.0)), command=cmd)
    finally:
        r.close()


def test_dac_frames_carry_ctrl_bits_and_an_incrementing_seq(rig):
    spy = Spy(rig.emulator.channel)
    try:
        rig.driver.write(Command((0.25, -0.5, 1.0), enable=True))
        rig.driver.write(Command((0.25, 0.0, 0.0), enable=True, estop=True))
        rig.driver.clear_faults()
        rig.driver.write(Command((0.25, 0.0, 0.0), enable=False))
        dac = [cc.decode(i, d) for i, d in spy.drain() if i == 0x201]
        assert [(f.dac_mv, f.ctrl) for f in dac] == [
            ((2500, -5000, 10000), cc.CTRL_ENABLE), ((0, 0, 0), cc.CTRL_ESTOP),
            ((0, 0, 0), cc.CTRL_CLEAR), ((0, 0, 0), 0)]
        assert [(b.seq - a.seq) & 0xFF for a, b in zip(dac, dac[1:])] == [1, 1, 1]
    finally:
        spy.close()


def test_sync_cycle_counter_increments_and_wraps(rig):
    spy = Spy(rig.emulator.channel)
    try:
        for _ in range(260):
            rig.driver.read()
        cycles = [d[0] for i, d in spy.drain() if i == cc.SYNC_ID]
        assert len(cycles) == 260
        assert all((b - a) & 0xFF == 1 for a, b in zip(cycles, cycles[1:]))
        assert 0 in cycles[1:]  # wrapped through 255 -> 0
    finally:
        spy.close()


def test_zero_encoders_is_host_side(rig):
    for j in (1, 2, 3):
        rig.sim.faults.stall(j)
    time.sleep(0.02)
    rig.sim.faults.jump(1, 500)
    rig.sim.faults.jump(3, -700)
    before = rig.driver.read().counts
    rig.driver.zero_encoders([1, 2])
    fb = rig.driver.read()
    assert fb.counts[:2] == (0, 0) and fb.counts[2] == before[2]
    rig.sim.faults.jump(1, 40)
    assert rig.driver.read().counts[0] == 40
    with pytest.raises(ValueError, match="joint"):
        rig.driver.zero_encoders([4])


def test_home_switch_and_estop_input_bits(rig):
    rig.sim.faults.force_switch(2, True)
    fb = poll(rig, lambda f: f.home_switch[1])
    assert fb.home_switch == (False, True, False) and not fb.estop_input
    rig.sim.faults.force_switch(2, False)
    rig.sim.faults.press_estop()
    fb = poll(rig, lambda f: f.estop_input)
    assert "estop" in fb.faults and fb.home_switch == (False, False, False)


# -- device rules -----------------------------------------------------------------------------------
def test_estop_latches_until_clear_and_clear_never_enables(rig):
    cmd = Command((0.2, 0.0, 0.0), enable=True)
    rig.driver.write(cmd)
    poll(rig, lambda f: all(f.enabled), command=cmd)
    rig.driver.write(Command(estop=True))
    fb = poll(rig, lambda f: "estop" in f.faults)
    assert fb.enabled == (False, False, False) and rig.sim.applied == (0.0, 0.0, 0.0)
    rig.driver.write(cmd)  # enable is refused while latched
    fb = rig.driver.read()
    assert not any(fb.enabled) and "estop" in fb.faults
    rig.driver.clear_faults()
    fb = poll(rig, lambda f: not f.faults)
    assert not any(fb.enabled) and rig.sim.applied == (0.0, 0.0, 0.0)
    rig.driver.write(cmd)
    poll(rig, lambda f: all(f.enabled), command=cmd)


def test_clear_is_refused_while_the_estop_button_is_pressed(rig):
    rig.sim.faults.press_estop()
    poll(rig, lambda f: "estop" in f.faults and f.estop_input)
    rig.driver.clear_faults()
    fb = rig.driver.read()
    assert "estop" in fb.faults
    rig.sim.faults.release_estop()
    rig.driver.clear_faults()
    poll(rig, lambda f: not f.faults and not f.estop_input)


def test_device_watchdog_when_the_host_goes_silent(channel):
    r = CanRig(ARM, channel, TOLERANT_OPTIONS)  # the protocol's 50 ms watchdog
    try:
        r.driver.write(Command((0.3, 0.0, 0.0), enable=True))  # then reads only: SYNC does not feed it
        fb = poll(r, lambda f: "watchdog" in f.faults)
        assert not any(fb.enabled) and r.sim.applied == (0.0, 0.0, 0.0)
        r.driver.clear_faults()
        poll(r, lambda f: not f.faults)
    finally:
        r.close()


def test_encoder_error_bit(rig):
    rig.sim.faults.encoder_error = True
    poll(rig, lambda f: "encoder" in f.faults)


# -- link faults ------------------------------------------------------------------------------------
def test_heartbeat_loss_is_a_heartbeat_fault(rig):
    rig.sim.faults.heartbeat_stopped = True
    fb = poll(rig, lambda f: "heartbeat" in f.faults)
    assert fb.counts is not None  # replies still come: the node is alive but its heartbeat is not
    rig.sim.faults.heartbeat_stopped = False
    poll(rig, lambda f: "heartbeat" not in f.faults)


def test_node_leaving_operational_stops_answering(rig):
    spy = Spy(rig.emulator.channel)
    try:
        spy.send(cc.Nmt(cc.NMT_STOP, 0))
        end = time.monotonic() + 3.0
        with pytest.raises(DriverTimeout):
            while time.monotonic() < end:
                rig.driver.read()
        assert rig.emulator.node.state == cc.STATE_STOPPED
    finally:
        spy.close()


def test_dropped_replies_are_retried_then_a_timeout(rig):
    rig.driver.read()
    rig.sim.faults.drop(2)
    fb = rig.driver.read()  # two SYNCs unanswered, the third answered
    assert rig.driver.stats.retries == 2 and rig.driver.stats.timeouts == 2 and fb.faults == frozenset()
    rig.sim.faults.drop("all")
    with pytest.raises(DriverTimeout, match="3 SYNCs"):
        rig.driver.read()
    assert rig.driver.stats.timeouts == 5
    rig.sim.faults.stop_dropping()
    rig.driver.read()


def test_stale_cycle_echo_is_discarded(rig):
    rig.emulator.node.faults.stale_reply_first = True
    dropped = rig.driver.stats.dropped_frames
    for _ in range(5):
        fb = rig.driver.read()
        assert fb.counts[:2] != rig.emulator.node.faults.stale_counts
    assert rig.driver.stats.dropped_frames >= dropped + 10  # a stale pair per cycle
    assert rig.driver.stats.timeouts == 0


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_listener_fault_becomes_a_driver_io_error_not_silence(rig):
    def broken_listener(msg):
        raise RuntimeError("listener bug")

    rig.driver.notifier.add_listener(broken_listener)
    with pytest.raises(DriverIOError, match="RuntimeError: listener bug"):
        rig.driver.read()
    with pytest.raises(DriverIOError, match="listener bug"):   # a motion command is not sent
        rig.driver.write(Command((0.2, 0.0, 0.0), enable=True))
    for safe in (Command(), Command(estop=True)):              # a safe one is sent, then raises
        with pytest.raises(DriverIOError, match="listener bug"):
            rig.driver.write(safe)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_safe_write_zeroes_the_node_even_after_the_receive_thread_died(channel):
    # A node watchdog far longer than the poll below: only the safe frame can zero the outputs.
    rig = CanRig(ARM, channel, TOLERANT_OPTIONS, SimArmOptions(watchdog_timeout_s=10.0))
    try:
        drive = Command((0.2, 0.0, 0.0), enable=True)
        rig.driver.write(drive)
        poll(rig, lambda fb: rig.sim.applied[0] > 0.0, deadline_s=5.0, command=drive)

        def broken_listener(msg):
            raise RuntimeError("listener bug")

        rig.driver.notifier.add_listener(broken_listener)
        with pytest.raises(DriverIOError, match="listener bug"):
            while True:                        # until the broken listener has met a frame
                rig.driver.read()
                rig.driver.write(drive)
        assert rig.sim.applied[0] > 0.0        # the node still drives: the watchdog has not fired
        with pytest.raises(DriverIOError, match="listener bug"):
            rig.driver.write(Command())
        end = time.monotonic() + 5.0
        while rig.sim.applied != (0.0, 0.0, 0.0):
            assert time.monotonic() < end, f"the node still applies {rig.sim.applied} after the safe write"
            time.sleep(0.01)
    finally:
        rig.close()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_bus_receive_failure_becomes_a_driver_io_error(rig, monkeypatch):
    def bus_off(timeout):
        raise can.CanOperationError("bus off")

    monkeypatch.setattr(rig.driver.bus, "_recv_internal", bus_off)
    end = time.monotonic() + 3.0
    with pytest.raises(DriverIOError, match="bus off"):
        while time.monotonic() < end:
            rig.driver.read()


def test_the_frame_router_never_raises():
    router = _FrameRouter(1)
    router(object())  # not a message at all: kept as the error, not raised
    assert isinstance(router.error, AttributeError)
    router = _FrameRouter(1)
    router(can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False))  # bad length: counted
    router(can.Message(arbitration_id=0x182, data=bytes(8), is_extended_id=False))  # another node: ignored
    router(can.Message(arbitration_id=0x181, data=bytes(8)))  # a 29-bit id is not ours: ignored
    assert router.bad_frames == 1 and router.replies.empty() and router.error is None
    router(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))
    assert router.replies.get_nowait() == cc.Enc12(1, 0, 0)



# -- a node that reboots -----------------------------------------------------------------------------
def _until_timeout(rig, deadline_s=3.0):
    """Read until the node stops answering (it left state 5); returns the TimeoutError."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        try:
            rig.driver.read()
        except DriverTimeout as exc:
            return exc
        time.sleep(0.005)
    raise AssertionError(f"the node still answers SYNC {deadline_s} s after its reboot")


def _nmt_frames(spy):
    """The NMT frames seen since the last call."""
    seen = [data for i, data in spy.drain() if i == 0x000]
    spy.frames.clear()
    return seen


def test_clear_faults_restarts_a_rebooted_node_with_its_outputs_off(rig):
    spy = Spy(rig.emulator.channel)
    try:
        rig.sim.faults.jump(1, 5000)                       # the base's counter far from 0
        poll(rig, lambda fb: fb.counts[0] >= 5000)
        rig.emulator.reboot()
        _until_timeout(rig)                                # pre-operational: no PDOs
        assert rig.emulator.node.state == cc.STATE_PRE_OPERATIONAL
        assert rig.sim.enabled == (False, False, False)
        _nmt_frames(spy)
        rig.driver.clear_faults()
        fb = poll(rig, lambda fb: True)                    # answers again, right away
        assert "heartbeat" not in fb.faults and fb.faults == frozenset()
        assert fb.enabled == (False, False, False) and rig.sim.enabled == (False, False, False)
        assert abs(fb.counts[0]) < 50                      # the counter restarted at 0 (the base rests)
        assert rig.emulator.node.state == cc.STATE_OPERATIONAL
        assert _nmt_frames(spy) == [bytes([cc.NMT_START, 1])]
        rig.driver.clear_faults()                          # operational: a plain clear, no NMT
        rig.driver.read()
        assert _nmt_frames(spy) == []
    finally:
        spy.close()


def test_clear_faults_starts_a_node_without_a_heartbeat_but_the_heartbeat_fault_stays(rig):
    """Not known operational (no answer to SYNC): it gets the NMT start (issue 11); a node whose
    heartbeat is gone still reports the "heartbeat" fault, so a reset stays refused."""
    rig.emulator.reboot()
    _until_timeout(rig)
    rig.sim.faults.heartbeat_stopped = True
    time.sleep(TOLERANT_OPTIONS.get("heartbeat_timeout_s", 0.35) + 0.1)
    rig.driver.clear_faults()
    end = time.monotonic() + 3.0
    while rig.emulator.node.state != cc.STATE_OPERATIONAL:
        assert time.monotonic() < end
        time.sleep(0.01)
    assert "heartbeat" in rig.driver.read().faults


def test_a_non_operational_heartbeat_from_before_our_start_is_out_of_date(rig):
    """A real node need not announce state 5 at once: until its next heartbeat, its answer to
    SYNC shows it is operational.  A non-operational heartbeat after the start is a fault."""
    router = rig.driver._router
    rig.sim.faults.heartbeat_stopped = True                # no periodic heartbeat overwrites ours
    router.heartbeat = (cc.STATE_PRE_OPERATIONAL, time.monotonic())
    assert "heartbeat" in rig.driver.read().faults
    rig.driver.clear_faults()                              # alive, not operational: NMT start
    assert "heartbeat" not in rig.driver.read().faults
    router.heartbeat = (cc.STATE_BOOT_UP, time.monotonic())   # it rebooted after our start
    assert "heartbeat" in rig.driver.read().faults


def test_the_daemon_resets_after_a_node_reboot_and_the_joints_need_homing(channel):
    from daemon.clock import RealClock
    from daemon.loop import ControlLoop, LoopConfig
    from daemon.operator import OperatorRequest
    from daemon.safety import SafetyConfig, State
    from controller.factory import ControllersConfig
    from controller.trajectory import point_to_point

    rig = CanRig(ARM, channel, TOLERANT_OPTIONS, TOLERANT_SIM)
    config = LoopConfig(gc_freeze=False, overrun_fault_count=100000)
    loop = ControlLoop(arm=ARM, driver=rig.driver, controllers=ControllersConfig(), loop=config,
                       safety=SafetyConfig(), clock=RealClock(config.period_s), run_root=None)

    def run_until(predicate, what, deadline_s=5.0):
        end = time.monotonic() + deadline_s
        while not predicate():
            assert time.monotonic() < end, f"no {what}: state {loop.state.name}, {loop.status().faults}"
            loop.run_cycle()

    def request(kind, **kw):
        fut = loop.submit(OperatorRequest(kind, source="test", **kw))
        run_until(fut.done, f"answer to {kind}")
        return fut.result()

    try:
        loop.open()
        assert request("start").ok
        run_until(lambda: loop.cycle_count > 20, "cycles")
        rig.emulator.reboot()
        run_until(lambda: loop.state is State.FAULT, "fault after the reboot")
        assert rig.sim.enabled == (False, False, False)
        reply = request("reset")
        assert reply.ok and loop.state is State.DISABLED, reply.message
        assert rig.sim.enabled == (False, False, False)    # a reset never starts motion
        assert loop.status().homed == (False, False, False)
        assert request("start").ok
        q = loop.status().q
        move = point_to_point(q, (q[0] + 0.1, q[1], q[2]), ARM.limits, name="after-reboot")
        refused = request("run", trajectory=move, controller="pd")
        assert not refused.ok and "not homed" in refused.message, refused.message
    finally:
        loop.close()
        rig.close()


# -- the node's logic without a bus ------------------------------------------------------------------
def make_node(**sim_options):
    return CanDaqNode(SimArm(ARM, SimArmOptions(**sim_options)), node_id=3)


def frames(messages):
    return [m.encode() for m in messages]


def test_node_boot_heartbeats_then_pre_operational():
    node = make_node()
    assert frames(node.tick(0.0)) == [(0x703, b"\x00")]
    assert node.tick(0.05) == []
    assert frames(node.tick(0.1)) == [(0x703, b"\x7f")]
    assert node.receive(*cc.Sync(1).encode(), 0.11) == []  # no PDOs before NMT start


def test_node_nmt_addressing_and_reset():
    node = make_node()
    node.tick(0.0)
    assert node.receive(*cc.Nmt(cc.NMT_START, 4).encode(), 0.01) == []
    assert frames(node.receive(*cc.Nmt(cc.NMT_START, 0).encode(), 0.02)) == [(0x703, b"\x05")]
    replies = frames(node.receive(*cc.Sync(9).encode(), 0.03))
    assert [i for i, _ in replies] == [0x183, 0x283] and replies[1][1][6] == 9
    assert frames(node.receive(*cc.Nmt(cc.NMT_RESET, 3).encode(), 0.04)) == [(0x703, b"\x00")]
    assert node.state == cc.STATE_PRE_OPERATIONAL


def test_node_clamps_dac_and_a_clear_frame_never_enables():
    node = make_node()
    node.tick(0.0)
    node.receive(*cc.Nmt(cc.NMT_START, 3).encode(), 0.01)
    node.receive(*cc.Dac(3, (32767, -32768, 2500), cc.CTRL_ENABLE, 1).encode(), 0.02)
    assert node.sim.applied == pytest.approx((1.0, -1.0, 0.25))
    node.receive(*cc.Dac(3, (5000, 0, 0), cc.CTRL_ENABLE | cc.CTRL_CLEAR, 2).encode(), 0.03)
    assert node.sim.enabled == (False, False, False) and node.sim.applied == (0.0, 0.0, 0.0)
    node.receive(*cc.Dac(4, (5000, 0, 0), cc.CTRL_ENABLE, 3).encode(), 0.04)  # another node's DAC
    assert node.sim.enabled == (False, False, False)
    node.receive(0x203, b"\x01", 0.05)  # a DAC frame of the wrong length
    assert node.bad_frames == 1


def test_node_watchdog_and_leaving_operational_power_off():
    node = make_node()
    node.tick(0.0)
    node.receive(*cc.Nmt(cc.NMT_START, 3).encode(), 0.01)
    node.receive(*cc.Dac(3, (3000, 0, 0), cc.CTRL_ENABLE, 1).encode(), 0.02)
    assert node.sim.enabled[0]
    node.tick(0.02 + cc.WATCHDOG_TIMEOUT_S + 0.001)
    status = cc.decode(*frames(node.receive(*cc.Sync(2).encode(), 0.08))[1]).status
    assert status == cc.STATUS_WATCHDOG
    node.receive(*cc.Dac(3, (0, 0, 0), cc.CTRL_CLEAR, 2).encode(), 0.09)
    node.receive(*cc.Dac(3, (3000, 0, 0), cc.CTRL_ENABLE, 3).encode(), 0.10)
    assert node.sim.enabled[0]
    node.receive(*cc.Nmt(cc.NMT_STOP, 3).encode(), 0.11)
    assert node.sim.enabled == (False, False, False) and node.state == cc.STATE_STOPPED



def test_node_reboot_restarts_counters_and_needs_nmt_start_again():
    node = make_node()
    node.tick(0.0)
    node.receive(*cc.Nmt(cc.NMT_START, 3).encode(), 0.01)
    node.sim.faults.jump(1, 5000)
    assert node.sim.counts()[0] == 5000
    assert frames(node.reboot(0.02)) == [(0x703, b"\x00")]
    assert node.state == cc.STATE_PRE_OPERATIONAL and node.sim.enabled == (False, False, False)
    assert node.receive(*cc.Sync(1).encode(), 0.03) == []      # no PDOs before NMT start
    assert frames(node.receive(*cc.Nmt(cc.NMT_START, 3).encode(), 0.04)) == [(0x703, b"\x05")]
    enc12 = cc.decode(*node.receive(*cc.Sync(2).encode(), 0.05)[0].encode())
    assert abs(enc12.enc1) <= 1 and abs(enc12.enc2) < 50      # the counters restarted at 0
    assert node.sim.enabled == (False, False, False)           # operational, outputs still off


def test_node_rejects_bad_construction():
    with pytest.raises(ValueError, match="node_id"):
        CanDaqNode(SimArm(ARM), node_id=0)
    with pytest.raises(ValueError, match="mv_per_u"):
        CanDaqNode(SimArm(ARM), mv_per_u=0.0)


# -- console script -------------------------------------------------------------------------------------
def test_console_script_help(capsys):
    with pytest.raises(SystemExit) as exc:
        can_daq.main(["--help"])
    assert exc.value.code == 0 and "--node-id" in capsys.readouterr().out


@pytest.mark.parametrize("argv, words", [
    (["--node-id", "300"], "outside 1..127"),
    (["--node-id", "x"], "not a whole number"),
    (["--interface", "vcan"], "not a python-can interface"),
    (["--mv-per-u", "-5"], "positive"),
])
def test_console_script_bad_arguments(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        can_daq.main(argv)
    assert exc.value.code == 2 and words in capsys.readouterr().err


def test_console_script_bad_arm_file(tmp_path, capsys):
    assert can_daq.main(["--interface", "virtual", "--arm", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err


def test_importing_the_can_modules_does_not_import_python_can():
    code = ("import sys, drivers.can_codec, drivers.daq_can, drivers.emulators.can_daq; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'can'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_registry_builds_the_driver():
    from drivers.registry import create_driver

    driver = create_driver("daq-can", ARM, {"node_id": 5})
    assert isinstance(driver, DaqCanDriver) and driver.options.node_id == 5 and not driver.is_open


def _console_script():
    path = Path(sys.executable).parent / "scorbot-daq-emulator"
    if not path.exists():
        pytest.skip("the console script is not installed in this environment")
    return str(path)


def test_installed_console_script_help_and_clean_stop_on_sigterm(channel):
    script = _console_script()
    done = subprocess.run([script, "--help"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "--interface" in done.stdout
    proc = subprocess.Popen([script, "--interface", "virtual", "--channel", channel],
                            stderr=subprocess.PIPE, text=True)
    try:
        assert "node 1 on virtual:" in proc.stderr.readline()  # running
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
