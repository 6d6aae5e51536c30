"""The serial box firmware (the ELF a lab flashes) in simavr: protocol v1 byte for byte against
the Python codec, the box's rules, and fault reactions measured in AVR time.

Every figure here is read from the simulated AVR's cycle counter (the harness reports when the
inputs changed and when each PWM output last fell), never from the wall clock.  The bounds are
the ones docs/hardware-box.md documents.
"""
from __future__ import annotations

import pytest

from drivers import serial_codec as wire
from drivers.emulators.firmware_box import F_CPU_HZ
from support.firmware import HOME_HIGH_ELF, WRAP_ELF
from support.firmware_link import FirmwareLink

pytestmark = pytest.mark.firmware

#: docs/hardware-box.md "Reaction times".  One main-loop pass (a frame decoded and answered, the
#: encoders at full speed) is bounded by 500 us with margin.  The e-stop input (INT4) and a
#: request wake the sleeping loop at once; the EN/DIAG lines, the current sense and the watchdog
#: deadline are looked at in the pass that the 1 kHz tick wakes at the latest.
PASS_BOUND_US = 500
TICK_US = 1000
#: Over-current: OVERCURRENT_MS (20) consecutive tick samples above the threshold, the first up
#: to a tick after the change, plus the ADC's round of three channels (0.35 ms) and one pass.
OVERCURRENT_BOUND_US = 20_000 + TICK_US + 350 + PASS_BOUND_US
#: The current-sense voltage of 5.3 A (the firmware's threshold) at 0.14 V/A [mV].
CS_THRESHOLD_MV = 742


@pytest.fixture
def link():
    lk = FirmwareLink()
    yield lk
    lk.close()


def us(cycles: int) -> float:
    return cycles / F_CPU_HZ * 1e6


def drive(link: FirmwareLink, duty=(300, -300, 300), watchdog_ms: int = 1000) -> wire.State:
    """Power the axes and command ``duty``; waits until every PWM output is running."""
    link.request(wire.SetWatchdog(watchdog_ms))
    assert isinstance(link.request(wire.Enable(0b111)), wire.State)
    st = link.request(wire.Command(duty))
    link.wait_avr_s(0.005)
    on_at = link.box.avr_cycle
    assert all(off >= on_at - 1600 for off, d in zip(link.box.pwm_off_cycle, duty) if d), "PWM is not running"
    return st


# -- protocol: golden bytes both ways ------------------------------------------------------------

def test_every_reply_is_the_codec_bytes_of_its_message(link):
    """Each reply frame is exactly what the Python codec encodes for the decoded message, and
    carries the request's seq: the firmware's COBS, CRC and layouts are the codec's."""
    requests = [wire.Hello(), wire.Read(), wire.SetWatchdog(200), wire.Enable(0b111),
                wire.Command((100, -100, 0)), wire.Zero(0b101), wire.Clear(), wire.Estop(),
                wire.Enable(0b001), wire.Enable(0)]
    for seq, msg in enumerate(requests, start=7):
        payload = bytes((msg.TYPE, seq)) + msg.body()
        frame = link.exchange(payload)
        reply = wire.decode(wire.decode_frame(frame[:-1]))
        assert reply.encode() == frame, f"reply to {msg} is not canonical: {frame.hex()}"
        assert reply.seq == seq


def test_hello_answers_info_protocol_1_three_axes(link):
    info = link.request(wire.Hello())
    assert info == wire.Info(1, 3, "scorbot-fw 1.0", seq=info.seq)


def test_power_up_state_is_all_off(link):
    st = link.request(wire.Read())
    assert isinstance(st, wire.State)
    assert st.status == 0 and st.duty == (0, 0, 0)
    assert link.sim.applied == (0.0, 0.0, 0.0) and link.box.pwm_off_cycle == (0, 0, 0), "no PWM pulse since reset"
    assert all(abs(c) < 200 for c in st.counts), "counting from 0 (the unpowered arm sags a little)"


@pytest.mark.parametrize("payload, code", [
    (bytes((0x02, 9, 0)), wire.ErrorCode.BAD_LENGTH),                 # READ with a body
    (bytes((0x03, 9, 1, 2)), wire.ErrorCode.BAD_LENGTH),              # COMMAND too short
    (bytes((0x55, 9)), wire.ErrorCode.UNKNOWN_TYPE),
    (wire.Info(1, 3, "x", seq=9).payload(), wire.ErrorCode.UNKNOWN_TYPE),  # host-bound type
    (bytes((0x04, 9, 0x08)), wire.ErrorCode.VALUE_OUT_OF_RANGE),      # ENABLE bit 3
    (bytes((0x05, 9, 0x10)), wire.ErrorCode.VALUE_OUT_OF_RANGE),      # ZERO bit 4
    (bytes((0x08, 9, 9, 0)), wire.ErrorCode.VALUE_OUT_OF_RANGE),      # watchdog 9 ms
    (bytes((0x08, 9, 0xE9, 0x03)), wire.ErrorCode.VALUE_OUT_OF_RANGE),  # watchdog 1001 ms
])
def test_bad_requests_get_the_protocols_error_frame(link, payload, code):
    frame = link.exchange(payload)
    assert frame == wire.Error(code, seq=9).encode()


def test_bad_frames_get_no_reply_and_the_next_frame_is_answered(link):
    good = wire.Read(seq=42).encode()
    bad_crc = bytearray(wire.Read(seq=41).encode())
    bad_crc[-2] ^= 0x01
    link.send_raw(bytes(bad_crc) + bytes(range(1, 200)) + b"\x00" + b"\x00\x00" + good)
    frames = link.read_frames(until_seq=42)
    assert [wire.decode_frame(f[:-1])[1] for f in frames] == [42], "only the good frame is answered"


def test_command_duty_is_clamped_and_zero_on_disabled_axes(link):
    link.request(wire.Enable(0b101))
    st = link.request(wire.Command((1500, 400, -32768)))
    assert st.duty == (1000, 0, -1000)
    assert st.status & wire.STATUS_ENABLED_MASK == 0b101


def test_the_pwm_pins_drive_the_commanded_duty_and_direction(link):
    drive(link, duty=(500, -250, 125))
    link.wait_avr_s(0.01)
    u = link.sim.applied   # what the plant got from the pins, duty_permille_per_u = 1000
    for got, want in zip(u, (0.5, -0.25, 0.125)):
        assert got == pytest.approx(want, abs=1.5 / 800), "duty resolution is 1/800 of the supply"


def test_zero_resets_only_the_masked_counters(link):
    t0 = link.box.avr_time_s
    # a ramp of 6000 edges/s, well inside what the decoder keeps up with
    link.box.override_encoders(lambda t: tuple(int(c * min(1.0, (t - t0) / 0.02)) for c in (120, -80, 40)))
    link.wait_avr_s(0.03)
    assert link.request(wire.Read()).counts == (120, -80, 40)
    assert link.request(wire.Zero(0b010)).counts == (120, 0, 40)


# -- the box's rules and their timing -----------------------------------------------------------

def test_silent_host_trips_the_watchdog_within_its_timeout_a_tick_and_a_pass(link):
    drive(link, watchdog_ms=50)
    last_command = link.box.request_end_cycle
    link.wait_avr_s(0.1)
    off_us = us(max(link.box.pwm_off_cycle) - last_command)
    assert 50_000 <= off_us <= 50_000 + TICK_US + PASS_BOUND_US
    st = link.request(wire.Read())
    assert st.status & wire.STATUS_WATCHDOG_TRIPPED and not st.status & wire.STATUS_ENABLED_MASK
    assert st.duty == (0, 0, 0)
    assert link.request(wire.Enable(0b111)) == wire.Error(4, seq=link._seq)
    link.request(wire.Clear())
    assert link.request(wire.Read()).status == 0, "CLEAR clears the watchdog and enables nothing"


def test_read_does_not_feed_the_watchdog(link):
    drive(link, watchdog_ms=20)
    for _ in range(5):
        link.request(wire.Read())
    link.wait_avr_s(0.03)
    assert link.request(wire.Read()).status & wire.STATUS_WATCHDOG_TRIPPED


def test_estop_pin_zeroes_the_pwm_within_one_pass_and_latches(link):
    drive(link)
    link.sim.faults.press_estop()
    link.wait_avr_s(0.01)
    off_us = us(max(link.box.pwm_off_cycle) - link.box.input_changed_cycle["estop"])
    assert 0 <= off_us <= PASS_BOUND_US
    st = link.request(wire.Read())
    assert st.status == wire.STATUS_ESTOP_INPUT | wire.STATUS_ESTOP_LATCHED and st.duty == (0, 0, 0)
    assert link.request(wire.Enable(0b111)) == wire.Error(4, seq=link._seq)
    assert link.request(wire.Clear()).status & wire.STATUS_ESTOP_LATCHED, "kept while pressed"
    link.sim.faults.release_estop()
    link.wait_avr_s(0.005)
    assert link.request(wire.Read()).status == wire.STATUS_ESTOP_LATCHED, "release does not clear"
    assert link.request(wire.Clear()).status == 0
    assert link.request(wire.Enable(0b111)).status == 0b111


def test_estop_request_zeroes_the_pwm_in_the_same_pass(link):
    drive(link)
    st = link.request(wire.Estop())
    assert st.status == wire.STATUS_ESTOP_LATCHED and st.duty == (0, 0, 0)
    link.wait_avr_s(0.005)
    off_us = us(max(link.box.pwm_off_cycle) - link.box.request_end_cycle)
    assert off_us <= PASS_BOUND_US


def test_amplifier_fault_latches_and_zeroes_the_pwm_within_a_tick_and_a_pass(link):
    drive(link)
    link.sim.faults.amplifier_fault = True
    link.wait_avr_s(0.01)
    off_us = us(max(link.box.pwm_off_cycle) - link.box.input_changed_cycle["amp"])
    assert 0 <= off_us <= TICK_US + PASS_BOUND_US
    assert link.request(wire.Clear()).status == wire.STATUS_AMPLIFIER_FAULT, "kept while present"
    link.sim.faults.amplifier_fault = False
    link.wait_avr_s(0.005)
    assert link.request(wire.Clear()).status == 0


def test_overcurrent_latches_after_its_filter_time_and_zeroes_the_pwm(link):
    drive(link)
    link.box.set_current_sense_mv((0, 2 * CS_THRESHOLD_MV, 0))
    link.wait_avr_s(0.05)
    off_us = us(max(link.box.pwm_off_cycle) - link.box.input_changed_cycle["cs"])
    assert 19_000 <= off_us <= OVERCURRENT_BOUND_US   # 20 samples: the first up to 1 ms after the change
    assert link.request(wire.Read()).status == wire.STATUS_OVERCURRENT
    link.box.set_current_sense_mv((0, 0, 0))
    link.wait_avr_s(0.005)
    assert link.request(wire.Clear()).status == 0


def test_a_current_spike_shorter_than_the_filter_does_not_trip(link):
    drive(link)
    link.box.set_current_sense_mv((2 * CS_THRESHOLD_MV,) * 3)
    link.wait_avr_s(0.010)
    link.box.set_current_sense_mv((0, 0, 0))
    link.wait_avr_s(0.030)
    link.request(wire.Command((300, -300, 300)))
    assert link.request(wire.Read()).status == 0b111


def test_home_switches_are_debounced(link):
    t_open = link.request(wire.Read()).time_us      # the box's clock while the switch is still open
    link.sim.faults.force_switch(2, True)
    st = None
    for _ in range(200):
        st = link.request(wire.Read())
        if st.switches == 0b010:
            break
    assert st is not None and st.switches == 0b010, "the closed switch never showed"
    # Both ends on the box's own clock (Timer1, 1 us): the switch closed after t_open, so the
    # debounce lasted at least st.time_us - t_open.  The host's view of AVR time lags by as many
    # 1 ms steps as the host was descheduled, which on a loaded machine once made a 4 ms debounce
    # look 2 ms long.
    assert (st.time_us - t_open) % 2**32 >= 3_000, "a 4 ms debounce cannot pass a change in less than 3 ms"


def test_home_switch_polarity_is_a_build_option():
    link = FirmwareLink(elf=str(HOME_HIGH_ELF), home_active_low=0)   # switches wired to read HIGH closed
    try:
        assert link.request(wire.Read()).switches == 0
        link.sim.faults.force_switch(3, True)
        link.wait_avr_s(0.01)
        assert link.request(wire.Read()).switches == 0b100
    finally:
        link.close()


def test_the_clock_counts_microseconds_and_wraps_at_2_to_the_32():
    link = FirmwareLink(elf=str(WRAP_ELF))   # the same firmware, its clock started 2 s before the wrap
    try:
        samples = []   # (AVR cycle before the request, box time in the reply, AVR cycle after)
        while len(samples) < 2 or samples[-1][1] > samples[0][1]:
            before = link.box.avr_cycle
            t = link.request(wire.Read()).time_us
            link.box.wait_cycles(1)
            samples.append((before, t, link.box.avr_cycle))
            link.wait_avr_s(0.2)
            assert len(samples) < 40, "no wrap within 8 s of AVR time"
        assert samples[0][1] > 2**32 - 2_000_000 and samples[-1][1] < 1_000_000
        step_us = 1000   # the harness reports AVR time once per step
        for (b0, t0, a0), (b1, t1, a1) in zip(samples, samples[1:]):
            # the box clock advances like AVR time, mod 2^32
            assert us(b1 - a0) - step_us <= (t1 - t0) % 2**32 <= us(a1 - b0) + step_us
    finally:
        link.close()


# -- encoders ---------------------------------------------------------------------------------------

#: The fastest edge rate of one axis: no-load 5900 rpm at 12.5 V scaled to the 24 V supply,
#: 80 counts per motor revolution at x4 (scorbot-hardware.md 1-2) [edges/s].
FASTEST_EDGES_PER_S = 5900 * 24 / 12.5 / 60 * 80


def test_edges_at_1_5_times_the_fastest_rate_lose_no_count(link):
    """All three axes at 1.5x the fastest rate at once (two of them in opposite directions and
    at slightly different rates, so the edges drift through every phase), while the host polls
    READ so the UART interrupts compete with the encoder interrupt."""
    rates = (1.5 * FASTEST_EDGES_PER_S, -1.5 * FASTEST_EDGES_PER_S, 1.45 * FASTEST_EDGES_PER_S)
    t0 = link.box.avr_time_s + 0.002
    duration = 0.25
    final = tuple(int(r * duration) for r in rates)

    def counts_at(t: float) -> tuple[int, int, int]:
        f = min(max(t - t0, 0.0), duration)
        return tuple(int(r * f) for r in rates)

    link.box.override_encoders(counts_at)
    while link.box.avr_time_s < t0 + duration + 0.005:
        link.request(wire.Read())
    link.wait_avr_s(0.005)
    assert link.request(wire.Read()).counts == final
    assert min(abs(c) for c in final) > 5_000
