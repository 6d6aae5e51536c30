"""Driver-level recovery and tolerant reading (issue 11), fast and in-process: the serial
driver's resynchronisation after a stall, its INFO leniency and its latched-at-open path; the
CAN codec's v1.1 SYNC and lenient ENC3_IO (golden bytes), the CAN driver's timeout text with the
rejected frames, its NMT start for a node not known operational, SYNC without counter; and the
deadlines derived from the loop period.  The daemon-level tests are tests/test_bringup_recovery.py.
"""
from __future__ import annotations

import time

import can
import pytest

from support.rig_can import TOLERANT_OPTIONS as CAN_TOLERANT, TOLERANT_SIM, CanRig, unique_channel
from support.rig_serial import SerialRig

from controller.arm import ArmConfig
from drivers import can_codec as cc
from drivers.base import REPLY_DEADLINE_FRACTION, Command, DriverTimeout
from drivers.daq_can import DaqCanDriver
from drivers.emulators.can_daq import NodePeer
from drivers.serial_box import ScorbotSerialDriver

ARM = ArmConfig()


# --------------------------------------------------------------------------- serial box

def test_after_a_stall_the_serial_driver_resyncs_and_never_keeps_a_seq_offset():
    rig = SerialRig(ARM, {"reply_timeout_s": 0.005})
    try:
        d, box = rig.driver, rig.emulator
        box.stall(0.6)
        failed = 0
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            try:
                d.read()
                d.write(Command())
            except DriverTimeout:
                failed += 1
        assert failed > 0
        time.sleep(0.3)                           # the box is back and answers its backlog
        for _ in range(20):
            fb = d.read()
            # the reply belongs to this request: the box's clock at least where it was when we asked
            assert fb.device_time_s >= box.emulator._device_time() - 0.2
        assert d.stats.extra["resyncs"] >= 1
        assert d.last_state is not None and d.last_state.seq == d._seq      # in step again
    finally:
        rig.close()


def test_a_box_answering_enable_0_with_error_4_at_open_opens_with_the_latch_visible():
    rig = SerialRig(ARM, open_driver=False, refuse_enable_while_latched=True)
    try:
        rig.sim.set_enabled(True)
        end = time.monotonic() + 5.0
        while "watchdog" not in rig.sim.latched:
            assert time.monotonic() < end
            time.sleep(0.01)
        rig.driver.open()
        assert "watchdog" in rig.driver.read().faults
        rig.driver.clear_faults()
        assert rig.driver.read().faults == frozenset()
    finally:
        rig.close()


def test_a_padded_info_with_a_tab_opens_and_meets_the_firmware_prefix():
    rig = SerialRig(ARM, {"require_firmware_prefix": "box 2"}, firmware="box\t2.0", firmware_padding=True)
    try:
        assert rig.driver.info is not None and rig.driver.info.firmware == "box 2.0"
    finally:
        rig.close()


def test_the_serial_deadline_is_a_fraction_of_the_period_unless_set():
    d = ScorbotSerialDriver(ARM, {"port": "loop://"})
    assert d.reply_timeout_s == pytest.approx(REPLY_DEADLINE_FRACTION * 0.01)
    d.set_cycle_period(0.02)
    assert d.reply_timeout_s == pytest.approx(REPLY_DEADLINE_FRACTION * 0.02)
    assert "derived from the period" in d.timeout_settings()
    fixed = ScorbotSerialDriver(ARM, {"port": "loop://", "reply_timeout_s": 0.007})
    fixed.set_cycle_period(0.02)
    assert fixed.reply_timeout_s == 0.007 and "0.007" in fixed.timeout_settings()
    with pytest.raises(ValueError, match="period"):
        d.set_cycle_period(0.0)


# --------------------------------------------------------------------------- CAN codec

def test_sync_without_counter_is_v1_1_golden():
    assert cc.Sync(None).encode() == (0x080, b"")
    assert cc.decode(0x080, b"") == cc.Sync(None)
    assert cc.decode(0x080, bytes.fromhex("2a")) == cc.Sync(42)      # v1 unchanged
    with pytest.raises(cc.FrameLengthError):
        cc.decode(0x080, bytes.fromhex("2a00"))


def test_enc3_io_reserved_byte_and_undefined_bits_are_ignored_by_the_lenient_reading_golden():
    frame = bytes.fromhex("60 79 fe ff 09 35 2a 5a")    # status 0x35: bits 4, 5 set; reserved 0x5a
    with pytest.raises(cc.FieldRangeError):
        cc.decode(0x281, frame)                         # the strict codec still refuses it
    msg, ignored = cc.decode_lenient(0x281, frame)
    assert msg == cc.Enc3Io(1, -100000, 0x09, 0x05, 42)
    assert ignored == "status bits 0x30, reserved byte 0x5A"
    assert cc.decode_lenient(0x281, bytes.fromhex("60 79 fe ff 09 05 2a 00")) == (msg, "")
    with pytest.raises(cc.FrameLengthError):            # a wrong length is still an error
        cc.decode_lenient(0x281, frame[:7])


# --------------------------------------------------------------------------- CAN driver

def test_a_timeout_names_the_frames_rejected_meanwhile(request):
    rig = CanRig(ARM, unique_channel(request), CAN_TOLERANT, TOLERANT_SIM)
    spy = can.Bus(interface="virtual", channel=rig.emulator.channel)
    try:
        rig.sim.faults.drop("all")
        for _ in range(3):     # a node speaking another dialect: ENC3_IO of 7 bytes
            spy.send(can.Message(arbitration_id=0x281, data=bytes(7), is_extended_id=False))
        time.sleep(0.1)
        with pytest.raises(DriverTimeout, match=r"3 frame\(s\) from the bus were rejected since the last answer.*ENC3IO"):
            rig.driver.read()
    finally:
        spy.shutdown()
        rig.close()


def test_a_node_stopped_silently_gets_nmt_start_from_clear_faults(request):
    channel = unique_channel(request)
    from drivers.emulators.can_daq import start_emulator_thread

    peer = NodePeer(announce_state_changes=False, heartbeat_period_s=5.0)
    emulator = start_emulator_thread(ARM, "virtual", channel, 1, TOLERANT_SIM, peer=peer)
    driver = DaqCanDriver(ARM, {"interface": "virtual", "channel": channel, "open_timeout_s": 12.0,
                                "heartbeat_timeout_s": 10.0, **CAN_TOLERANT})
    try:
        driver.open()
        driver.read()
        emulator.stop_silently()
        with pytest.raises(DriverTimeout):
            for _ in range(50):
                driver.read()
        driver.clear_faults()            # the last heartbeat still says operational: start anyway
        end = time.monotonic() + 5.0
        while emulator.node.state != cc.STATE_OPERATIONAL:
            assert time.monotonic() < end
            time.sleep(0.01)
        assert driver.read().faults == frozenset()
    finally:
        driver.close()
        emulator.stop()


def test_reserved_bits_are_counted_and_sync_without_counter_is_answered(request):
    channel = unique_channel(request)
    from drivers.emulators.can_daq import start_emulator_thread

    emulator = start_emulator_thread(ARM, "virtual", channel, 1, TOLERANT_SIM,
                                     peer=NodePeer(reserved_byte=0x11, undefined_status_bits=0x80))
    driver = DaqCanDriver(ARM, {"interface": "virtual", "channel": channel, "sync_counter": False, **CAN_TOLERANT})
    try:
        driver.open()
        for _ in range(5):
            fb = driver.read()
        assert fb.faults == frozenset() and driver.stats.timeouts == 0
        assert driver.stats.extra["ignored_bits"] >= 5
    finally:
        driver.close()
        emulator.stop()
