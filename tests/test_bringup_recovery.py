"""Drivers that recover (issue 11), each through the real daemon process: a serial box that
stalls past 256 unanswered requests, one that is unplugged and comes back under the same name,
one that still holds a latch at open, one whose INFO is NUL-padded and holds a TAB; a CAN node
that sets reserved bits, one that goes to stopped silently, and one driven with the plain
CANopen SYNC (no counter byte, protocol v1.1).

The serial box emulator runs in the test process on a pty; the CAN node runs in the daemon's
process (tests/support/can_daemon.py).  Deadlines are generous polls, never asserted durations.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from support.device_daemon import DeviceDaemon, deployment
from support.rig_can import unique_channel

from drivers.emulators.serial_box import start_emulator_thread
from drivers.sim_arm import SimArmOptions
from test_cli import ctl

pytestmark = pytest.mark.slow

#: A pose inside every limit and away from the home switches.
POSE = (0.0, 0.5, -0.9)


def _holds(d: DeviceDaemon, seconds: float = 1.0) -> None:
    """start, then the daemon stays ENABLED without a fault for ``seconds`` of polling."""
    code, _, err = ctl(d, "start")
    assert code == 0, err
    d.wait_until(lambda: d.state() != "DISABLED", "the start to be published")   # the reply comes first
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        st = d.status()
        assert st["state"] == "ENABLED" and not st["faults"], st
        time.sleep(0.05)


def _opened(d: DeviceDaemon) -> None:
    """The driver is open and the loop cycling (the socket answers before: it starts first)."""
    d.wait_until(lambda: d.status()["cycle"] > 0, "the loop's first cycle")
    assert d.state() == "DISABLED", d.status()


def _in_state(d: DeviceDaemon, state: str, what: str) -> dict:
    d.wait_until(lambda: d.state() == state, what)
    return d.status()


def _reset_until_accepted(d: DeviceDaemon) -> tuple[int, str]:
    """reset, retried while the device is still coming back (the refusal names the cause)."""
    deadline = time.monotonic() + 30.0
    while True:
        code, out, err = ctl(d, "reset")
        if code == 0 or time.monotonic() > deadline:
            return code, out + err
        time.sleep(0.2)


# --------------------------------------------------------------------------- serial box

def test_serial_stall_past_256_requests_resyncs_and_reset_start_holds(tmp_path: Path) -> None:
    with start_emulator_thread(_arm(), SimArmOptions(initial_q_rad=POSE)) as box:
        d = DeviceDaemon(tmp_path, deployment(tmp_path / "d.yaml", "scorbot-serial", {"port": box.device_path}))
        try:
            _opened(d)
            before = box.emulator.stats.requests
            box.stall(2.0)
            st = _in_state(d, "FAULT", "the stall's driver_timeout")
            assert st["faults"][0]["kind"] == "driver_timeout"
            assert "driver_miss_span_s" in st["faults"][0]["cause"]        # says which settings exist
            # the box answers its whole backlog when it resumes: more than 256 requests
            d.wait_until(lambda: box.emulator.stats.requests - before > 300, "the backlog to be answered")
            code, text = _reset_until_accepted(d)
            assert code == 0, text
            _holds(d)
            # fresh data, not 256 requests old: the measured angle is the arm's (relative to the
            # power-up zero of the incremental counter; the unpowered shoulder sagged meanwhile)
            assert d.status()["q"][1] == pytest.approx(float(box.sim.q_true[1]) - POSE[1], abs=0.01)
        finally:
            assert d.stop() == 0, d.log()


def test_serial_replug_under_the_same_name_is_reopened_by_reset(tmp_path: Path) -> None:
    link = tmp_path / "scorbot-box"
    box = start_emulator_thread(_arm(), SimArmOptions(initial_q_rad=POSE))
    os.symlink(box.device_path, link)
    d = DeviceDaemon(tmp_path, deployment(tmp_path / "d.yaml", "scorbot-serial", {"port": str(link)}))
    box2 = None
    try:
        _opened(d)
        box.stop()                                             # unplugged
        st = _in_state(d, "FAULT", "the lost port's fault")
        assert st["faults"][0]["kind"] in ("driver_io", "driver_timeout")
        code, _, err = ctl(d, "reset")                         # still gone: refused, naming it
        assert code == 1 and "still gone" in err, err
        box2 = start_emulator_thread(_arm(), SimArmOptions(initial_q_rad=POSE))   # plugged in again
        link.unlink()
        os.symlink(box2.device_path, link)
        code, text = _reset_until_accepted(d)
        assert code == 0, text
        _holds(d)
    finally:
        assert d.stop() == 0, d.log()
        if box2 is not None:
            box2.stop()


def test_serial_box_latched_at_open_is_a_fault_naming_the_latch_and_reset_clears_it(tmp_path: Path) -> None:
    with start_emulator_thread(_arm(), SimArmOptions(initial_q_rad=POSE), refuse_enable_while_latched=True) as box:
        box.sim.set_enabled(True)                # a crashed daemon left the axes on ...
        deadline = time.monotonic() + 10.0
        while "watchdog" not in box.sim.latched:     # ... and the box's watchdog latched
            assert time.monotonic() < deadline
            time.sleep(0.02)
        d = DeviceDaemon(tmp_path, deployment(tmp_path / "d.yaml", "scorbot-serial", {"port": box.device_path}))
        try:
            st = _in_state(d, "FAULT", "the latch's fault")
            assert st["faults"][0]["kind"] == "device_fault" and "watchdog" in st["faults"][0]["cause"]
            code, text = _reset_until_accepted(d)
            assert code == 0, text
            _holds(d)
        finally:
            assert d.stop() == 0, d.log()


def test_serial_info_padded_with_nuls_and_holding_a_tab_opens(tmp_path: Path) -> None:
    with start_emulator_thread(_arm(), SimArmOptions(initial_q_rad=POSE), firmware="scorbot-box\t2.1",
                               firmware_padding=True) as box:
        d = DeviceDaemon(tmp_path, deployment(tmp_path / "d.yaml", "scorbot-serial",
                                              {"port": box.device_path, "require_firmware_prefix": "scorbot-box"}))
        try:
            _opened(d)
            _holds(d, 0.5)
        finally:
            assert d.stop() == 0, d.log()


# --------------------------------------------------------------------------- CAN DAQ

def _can_daemon(tmp_path: Path, request: pytest.FixtureRequest, override: dict | None = None,
                peer: dict | None = None) -> DeviceDaemon:
    channel = unique_channel(request)
    return DeviceDaemon(tmp_path, deployment(tmp_path / "d.yaml", "daq-can", override or {}), can_channel=channel,
                        sim={"initial_q_rad": list(POSE)}, peer=peer)


def test_can_node_setting_reserved_byte_and_undefined_status_bits_is_driven(tmp_path, request) -> None:
    d = _can_daemon(tmp_path, request, peer={"reserved_byte": 0x5A, "undefined_status_bits": 0x30})
    try:
        _opened(d)
        _holds(d)
    finally:
        assert d.stop() == 0, d.log()


def test_can_node_stopped_silently_is_started_by_an_immediate_reset(tmp_path, request) -> None:
    # A heartbeat period of 5 s: the node's periodic heartbeat cannot announce the stop before
    # the reset, so only the driver's rule (not known operational -> NMT start) brings it back.
    d = _can_daemon(tmp_path, request, override={"heartbeat_timeout_s": 10.0, "open_timeout_s": 15.0},
                    peer={"heartbeat_period_s": 5.0, "announce_state_changes": False})
    try:
        _opened(d)
        d.send("silent_stop")
        st = _in_state(d, "FAULT", "the silent stop's driver_timeout")
        assert st["faults"][0]["kind"] == "driver_timeout"
        code, out, err = ctl(d, "reset")
        assert code == 0, err
        _holds(d)
    finally:
        assert d.stop() == 0, d.log()


def test_can_sync_without_counter_byte_protocol_v1_1(tmp_path, request) -> None:
    d = _can_daemon(tmp_path, request, override={"sync_counter": False})
    try:
        _opened(d)
        _holds(d)
    finally:
        assert d.stop() == 0, d.log()


def _arm():
    from controller.arm import ArmConfig

    return ArmConfig()
