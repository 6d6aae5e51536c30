"""The scorbot-serial driver against the serial box emulator over a real pty, and the emulator's
own answers.  The shared contract suite (test_driver_contract.py) runs this driver too, through
support.rig_serial; here are the serial-specific parts: version check, duty scaling, ERROR
replies, stale and missing replies, garbage on the wire, a dying link, the console script.

Effects are polled for (support.rigs.poll) and never timed.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.arm import ArmConfig
from config.files import read_yaml, shipped
from drivers import serial_codec as wire
from drivers.base import Command, DriverIOError, DriverTimeout
from drivers.emulators.serial_box import BoxEmulatorOptions, SerialBoxEmulator
from drivers.serial_box import BoxError, ProtocolMismatch, ScorbotSerialDriver, build_options
from drivers.sim_arm import SimArm
from support.rig_serial import SerialRig
from support.rigs import poll

ARM = ArmConfig()
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def rig():
    r = SerialRig(ARM)
    try:
        yield r
    finally:
        r.close()


def cycle(rig: SerialRig, u, until, deadline_s: float = 2.0):
    """read -> write(u, enable) until ``until(feedback)``; a generous deadline, never a timing check."""
    waited, fb = 0.0, rig.driver.read()
    while not until(fb):
        assert waited < deadline_s, f"not reached within {deadline_s} s: {fb}"
        rig.driver.write(Command(u, enable=True))
        rig.advance(0.01)
        waited += 0.01
        fb = rig.driver.read()
    return fb


# -- options ------------------------------------------------------------------------------------

def test_unknown_option_is_a_value_error_naming_it():
    with pytest.raises(ValueError, match="reply_timeout"):
        ScorbotSerialDriver(ARM, {"port": "loop://", "reply_timeout": 0.01})


@pytest.mark.parametrize("options,named", [
    ({}, "port"),
    ({"port": "  "}, "port"),
    ({"port": "loop://", "watchdog_ms": 5}, "watchdog_ms"),
    ({"port": "loop://", "duty_limit_permille": 1001}, "duty_limit_permille"),
    ({"port": "loop://", "max_consecutive_misses": 0}, "max_consecutive_misses"),
    ({"port": "loop://", "baudrate": True}, "baudrate"),
])
def test_bad_options_are_value_errors_naming_the_option(options, named):
    with pytest.raises(ValueError, match=named):
        build_options(options)


def test_shipped_options_build_and_limit_u():
    opts = build_options(read_yaml(shipped("drivers/scorbot-serial.yaml")))
    assert opts.port == "/dev/scorbot-box" and opts.watchdog_ms == 50
    d = ScorbotSerialDriver(ARM, opts)
    assert d.duty_permille((1.0, -1.0, 0.5)) == (417, -417, 208)  # 10 V of 24 V per u
    assert d.u_limit == ARM.limits.u_max  # 500 / 417 > 1: the arm's u_max stays the limit
    tight = ScorbotSerialDriver(ARM, {"port": "loop://", "duty_limit_permille": 300})
    assert tight.u_limit == (0.3, 0.3, 0.3)


@given(st.tuples(*[st.floats(-1.0, 1.0)] * 3), st.floats(1.0, 1000.0), st.integers(0, 1000))
def test_duty_never_exceeds_the_limit_and_keeps_the_sign(u, per_u, limit):
    d = ScorbotSerialDriver(ARM, {"port": "loop://", "duty_permille_per_u": per_u, "duty_limit_permille": limit})
    for v, duty in zip(u, d.duty_permille(u)):
        assert abs(duty) <= limit
        assert duty == 0 or (duty > 0) == (v > 0)
        assert abs(duty - v * per_u) <= 0.5 or abs(duty) == limit


# -- open: HELLO / INFO ---------------------------------------------------------------------------

def test_open_checks_the_box_and_sets_its_watchdog(rig):
    info = rig.driver.info
    assert (info.protocol, info.axes, info.firmware) == (1, 3, "scorbot-emu 1.0")
    assert rig.sim.watchdog_timeout_s == pytest.approx(0.2)  # SET_WATCHDOG 200 ms arrived
    fb = rig.driver.read()
    assert fb.enabled == (False, False, False) and fb.faults == frozenset()


@pytest.mark.parametrize("emulator,expected", [
    ({"protocol": 2}, "protocol 2 with 3 axes"),
    ({"axes": 6}, "protocol 1 with 6 axes"),
])
def test_a_wrong_protocol_or_axis_count_is_refused(emulator, expected):
    r = SerialRig(ARM, open_driver=False, **emulator)
    try:
        with pytest.raises(ProtocolMismatch, match=expected) as e:
            r.driver.open()
        assert isinstance(e.value, OSError) and r.emulator.device_path in str(e.value)
        assert not r.driver.is_open
        with pytest.raises(DriverIOError, match="not open"):
            r.driver.read()
    finally:
        r.close()


def test_require_firmware_prefix():
    r = SerialRig(ARM, {"require_firmware_prefix": "scorbot-box"}, open_driver=False)
    try:
        with pytest.raises(ProtocolMismatch, match="'scorbot-emu 1.0' does not start with 'scorbot-box'"):
            r.driver.open()
    finally:
        r.close()
    r = SerialRig(ARM, {"require_firmware_prefix": "scorbot-emu"})
    r.close()


def test_open_a_missing_port_names_it(tmp_path):
    port = str(tmp_path / "ttyACM9")
    d = ScorbotSerialDriver(ARM, {"port": port})
    with pytest.raises(DriverIOError, match="ttyACM9"):
        d.open()
    assert not d.is_open
    d.close()
    with pytest.raises(ValueError, match="port"):
        ScorbotSerialDriver(ARM, {"port": "nosuchscheme://x"}).open()


def test_a_second_driver_on_the_same_port_is_refused(rig):
    other = ScorbotSerialDriver(ARM, {"port": rig.emulator.device_path})
    with pytest.raises(DriverIOError, match="exclusively lock"):
        other.open()
    assert not other.is_open and isinstance(rig.driver.read().counts, tuple)


def test_open_a_silent_device_is_a_timeout():
    master, slave = os.openpty()  # a tty nobody answers on
    try:
        d = ScorbotSerialDriver(ARM, {"port": os.ttyname(slave), "open_timeout_s": 0.02})
        with pytest.raises(DriverTimeout, match="no reply to HELLO"):
            d.open()
        assert not d.is_open
    finally:
        os.close(master)
        os.close(slave)


def test_open_an_echoing_link_names_what_came_back():
    d = ScorbotSerialDriver(ARM, {"port": "loop://"})  # a loopback plug: the request comes back
    with pytest.raises(DriverIOError, match="HELLO was answered with HELLO, expected INFO"):
        d.open()
    assert not d.is_open


# -- the cycle ---------------------------------------------------------------------------------------

def test_duty_limit_and_scale_reach_the_arm():
    r = SerialRig(ARM, {"duty_permille_per_u": 500.0, "duty_limit_permille": 400},
                  duty_permille_per_u=500.0)
    try:
        fb = cycle(r, (1.0, -0.5, 0.0), lambda fb: all(fb.enabled) and any(fb.output))
        assert r.driver.last_state.duty == (400, -250, 0)
        assert fb.output == (0.8, -0.5, 0.0)
        assert r.sim.applied == pytest.approx((0.8, -0.5, 0.0))
        r.driver.write(Command())
    finally:
        r.close()


def test_read_maps_switches_and_device_time(rig):
    rig.sim.faults.force_switch(2, True)
    fb1 = rig.driver.read()
    assert fb1.home_switch == (False, True, False)
    rig.advance(0.02)
    fb2 = rig.driver.read()
    assert fb2.device_time_s > fb1.device_time_s
    assert rig.driver.last_state.switches == 0b010


def test_zero_encoders(rig):
    cycle(rig, (0.4, 0.0, 0.0), lambda fb: abs(fb.counts[0]) > 200)
    rig.driver.write(Command())
    rig.driver.zero_encoders([1])
    fb = rig.driver.read()
    assert abs(fb.counts[0]) < 50  # only what the arm coasted since the ZERO
    with pytest.raises(ValueError, match="joint"):
        rig.driver.zero_encoders([4])


def test_enable_refused_by_the_box_is_not_an_error(rig):
    rig.sim.faults.press_estop()
    poll(rig, lambda fb: fb.estop_input and "estop" in fb.faults)
    rig.driver.write(Command((0.5, 0.0, 0.0), enable=True))  # the box answers ERROR 4
    fb = rig.driver.read()
    assert fb.enabled == (False, False, False) and fb.output == (0.0, 0.0, 0.0)
    assert rig.emulator.emulator.stats.errors_sent == 1


def test_device_watchdog_trips_while_the_host_is_silent():
    r = SerialRig(ARM, {"watchdog_ms": 50})
    try:
        cycle(r, (0.3, 0.0, 0.0), lambda fb: all(fb.enabled))
        for _ in range(200):  # no request at all: the emulator advances the arm on its own
            if "watchdog" in r.sim.latched:
                break
            r.advance(0.01)
        assert "watchdog" in r.sim.latched and r.sim.applied == (0.0, 0.0, 0.0)
        fb = r.driver.read()
        assert "watchdog" in fb.faults and not any(fb.enabled)
        assert r.driver.last_state.status & wire.STATUS_WATCHDOG_TRIPPED
    finally:
        r.close()


# -- missing, stale and wrong replies ----------------------------------------------------------------

def test_dropped_replies_raise_timeout_after_n_misses(rig):
    d = rig.driver
    rig.sim.faults.drop("all")
    with pytest.raises(DriverTimeout, match="READ.*3 times in a row"):
        d.read()
    assert (d.stats.timeouts, d.stats.retries) == (3, 2)
    rig.sim.faults.drop(2)  # two misses, then an answer: no error
    d.read()
    assert (d.stats.timeouts, d.stats.retries) == (5, 4)
    assert rig.sim.faults.drop_replies == 0



def test_an_unanswered_enable_that_the_box_applied_is_undone_by_the_next_safe_write(rig):
    """ENABLE reached the box but every reply was lost: the write raises, and the daemon's safe
    write that follows must power the axes off (it sent only COMMAND 0, the axes stayed on)."""
    d = rig.driver
    rig.sim.faults.drop(3)
    with pytest.raises(DriverTimeout, match="ENABLE"):
        d.write(Command((0.0, 0.0, 0.0), True, False))
    assert rig.sim.enabled == (True, True, True)
    d.write(Command((0.0, 0.0, 0.0), False, False))
    assert rig.sim.enabled == (False, False, False)
    d.write(Command((0.1, 0.0, 0.0), True, False))     # and a later enable is sent again
    assert rig.sim.enabled == (True, True, True)
    d.write(Command((0.0, 0.0, 0.0), False, False))

def test_a_stale_reply_is_discarded(rig):
    d = rig.driver
    d.read()
    wrong_seq = (d.last_state.seq + 128) & 0xFF
    rig.emulator.inject(wire.State(time_us=1, counts=(99, 99, 99), seq=wrong_seq).encode())
    fb = d.read()
    assert fb.counts != (99, 99, 99)
    assert d.stats.extra["stale_replies"] == 1 and d.stats.timeouts == 0


def test_an_error_reply_raises_box_error_with_its_meaning(rig):
    d = rig.driver
    d.read()
    rig.emulator.inject(wire.Error(3, seq=(d.last_state.seq + 1) & 0xFF).encode())
    with pytest.raises(BoxError, match="READ with ERROR 3 \\(value out of range\\)") as e:
        d.read()
    assert isinstance(e.value, OSError) and e.value.code == 3
    fb = d.read()  # the late real STATE of the refused READ is discarded as stale
    assert d.last_state.seq == (e.value.request.seq + 1) & 0xFF and fb.faults == frozenset()
    assert d.stats.extra["stale_replies"] == 1


def test_a_reply_of_the_wrong_type_is_an_io_error(rig):
    d = rig.driver
    d.read()
    rig.emulator.inject(wire.Info(seq=(d.last_state.seq + 1) & 0xFF).encode())
    with pytest.raises(DriverIOError, match="READ was answered with INFO, expected STATE"):
        d.read()


# -- garbage on the wire ----------------------------------------------------------------------------

def test_garbage_towards_the_host_is_survived_and_counted(rig):
    d = rig.driver
    rig.emulator.inject(b"\x11\x22\x33\x00" + b"\x02\xff\x00")  # a bad COBS frame, a bad length
    d.read()
    assert d.stats.dropped_frames == 2 and d.stats.timeouts == 0
    rig.emulator.inject(b"\x55" * 200)  # over-long and no delimiter: it swallows the next reply
    d.read()
    assert d.stats.extra["overlong"] == 1 and d.stats.retries == 1


def test_garbage_towards_the_box_is_survived_and_counted(rig):
    fd = os.open(rig.emulator.device_path, os.O_WRONLY | os.O_NOCTTY)
    try:
        os.write(fd, b"\x05\x11\x22\x00" + wire.encode_frame(b"\x42\x07"))  # bad COBS, unknown type
    finally:
        os.close(fd)
    rig.driver.read()  # the ERROR 2 for seq 7 arrives first and is discarded as stale
    box = rig.emulator.emulator
    assert box.parser.stats.bad_cobs == 1 and box.parser.stats.unknown_type == 1
    assert rig.driver.stats.extra["stale_replies"] == 1


# -- a dying link --------------------------------------------------------------------------------------

def test_a_dead_link_is_an_io_error_and_close_stays_clean():
    r = SerialRig(ARM)
    r.emulator.stop()  # the pty master goes away: like pulling the USB cable
    with pytest.raises(OSError, match=r.emulator.device_path):
        for _ in range(3):
            r.driver.read()
    # The port is closed at the failure (its device node is gone); a reset cannot reopen it
    # while the box is away, and says so.
    with pytest.raises(DriverIOError, match="still gone"):
        r.driver.clear_faults()
    with pytest.raises(DriverIOError, match="reset opens it again"):
        r.driver.read()
    r.driver.close()
    r.driver.close()
    assert not r.driver.is_open
    r.close()


def test_not_open_is_an_io_error():
    d = ScorbotSerialDriver(ARM, {"port": "loop://"})
    for call in (d.read, lambda: d.write(Command()), d.clear_faults, lambda: d.zero_encoders([1])):
        with pytest.raises(DriverIOError, match="not open"):
            call()


# -- the emulator's own answers -----------------------------------------------------------------------

@pytest.fixture
def box():
    r, w = os.pipe()
    emu = SerialBoxEmulator(SimArm(ARM), w, BoxEmulatorOptions(firmware="emu-test"), clock=lambda: 5.0)
    try:
        yield emu
    finally:
        os.close(r)
        os.close(w)


def answers(box: SerialBoxEmulator, frames: bytes) -> list[wire.Message]:
    box.handle_bytes(frames)
    out = wire.FrameParser().feed(bytes(box._out))
    box._out.clear()
    return out


def test_emulator_answers_bad_requests_with_the_protocol_error_codes(box):
    got = answers(box, wire.encode_frame(b"\x42\x01") + wire.encode_frame(b"\x03\x02\x00")
                  + wire.encode_frame(b"\x04\x03\x08") + wire.encode_frame(b"\x08\x04\x05\x00")
                  + wire.Enable(0b011, seq=5).encode() + wire.State(seq=6).encode())
    assert got == [wire.Error(2, seq=1), wire.Error(1, seq=2), wire.Error(3, seq=3),
                   wire.Error(3, seq=4), wire.Error(3, seq=5), wire.Error(2, seq=6)]


def test_emulator_reports_identity_state_and_latches(box):
    info, = answers(box, wire.Hello(seq=9).encode())
    assert info == wire.Info(1, 3, "emu-test", seq=9)
    box.sim.faults.press_estop()
    state, refused = answers(box, wire.Read(seq=1).encode() + wire.Enable(7, seq=2).encode())
    assert state.status == wire.STATUS_ESTOP_INPUT | wire.STATUS_ESTOP_LATCHED
    assert refused == wire.Error(4, seq=2)
    box.sim.faults.release_estop()
    cleared, enabled, = answers(box, wire.Clear(seq=3).encode() + wire.Enable(7, seq=4).encode())
    assert cleared.status == 0 and enabled.status == wire.STATUS_ENABLED_MASK
    run, = answers(box, wire.Command((2000, -300, 0), seq=5).encode())
    assert run.duty == (1000, -300, 0)  # clamped to full scale
    assert box.sim.applied == pytest.approx((1.0, -0.3, 0.0))
    stopped, = answers(box, wire.Estop(seq=6).encode())
    assert stopped.status == wire.STATUS_ESTOP_LATCHED and stopped.duty == (0, 0, 0)


def test_emulator_box_clock_wraps_at_2_to_the_32():
    r, w = os.pipe()
    now = [0.0]
    try:
        emu = SerialBoxEmulator(SimArm(ARM), w, clock=lambda: now[0])
        now[0] = 4294.967296 + 0.25  # 2^32 us later, plus 0.25 s
        assert emu.state().time_us == 250_000
    finally:
        os.close(r)
        os.close(w)


# -- import isolation and the console script ----------------------------------------------------------

def test_constructing_the_driver_imports_no_pyserial():
    probe = ("import json, sys; from controller.arm import ArmConfig; "
             "from drivers.serial_box import ScorbotSerialDriver; import drivers.emulators.serial_box; "
             "ScorbotSerialDriver(ArmConfig(), {'port': 'loop://'}); "
             "print(json.dumps([m for m in sys.modules if m.split('.')[0] == 'serial']))")
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout) == []


def test_console_script_prints_the_pty_and_serves_until_sigterm():
    proc = subprocess.Popen([sys.executable, "-m", "drivers.emulators.serial_box", "--sim", "seed=3"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/pts/"), proc.stderr.read() if proc.poll() is not None else path
        d = ScorbotSerialDriver(ARM, {"port": path, "reply_timeout_s": 0.1})
        with d:
            assert d.info.protocol == 1 and d.read().faults == frozenset()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()


@pytest.mark.parametrize("args,message", [
    (["--sim", "noise_counts"], "expected KEY=VALUE"),
    (["--sim", "no_such=1"], "no_such"),
    (["--box", "firmware=" + "x" * 17], "firmware"),
    (["--arm", "/nonexistent/arm.yaml"], "cannot read the file"),
])
def test_console_script_rejects_bad_arguments(args, message, capsys):
    from drivers.emulators.serial_box import main

    try:
        status = main(args)
    except SystemExit as exc:  # argparse's own errors
        status = exc.code
    assert status == 2
    assert message in capsys.readouterr().err
