"""The loopback driver beyond the shared contract: options, clock, velocity, delay, payload."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from config.files import read_yaml, shipped
from config.schema import ConfigError, build
from controller import plant_model
from controller.arm import ArmConfig
from drivers.base import Command, DriverIOError, DriverTimeout
from drivers.loopback import LoopbackDriver, LoopbackOptions
from drivers.registry import DRIVERS, create_driver, driver_class
from support.rig_loopback import ManualClock

ARM = ArmConfig()


def driver(options: dict | None = None, clock: ManualClock | None = None) -> LoopbackDriver:
    d = LoopbackDriver(ARM, options, clock=clock or ManualClock())
    d.open()
    return d


def cycle(d: LoopbackDriver, u, n: int, period_s: float = 0.01):
    """n cycles of read -> write(u, enable) on the driver's manual clock; the feedbacks."""
    out = []
    for _ in range(n):
        d.clock.t_s += period_s
        out.append(d.read())
        d.write(Command(u, enable=True))
    return out


def test_shipped_yaml_builds_through_the_registry():
    d = create_driver("loopback", ARM, read_yaml(shipped("drivers/loopback.yaml")))
    assert isinstance(d, LoopbackDriver) and d.options == LoopbackOptions()


def test_registry_names_an_unknown_driver_and_lists_the_known_ones():
    with pytest.raises(ValueError, match=r"'nope'.*daq-can, loopback, scorbot-serial"):
        create_driver("nope", ARM)
    assert set(DRIVERS) == {"loopback", "scorbot-serial", "daq-can"}
    assert driver_class("loopback") is LoopbackDriver


@pytest.mark.parametrize("options,key", [
    ({"report_velocty": True}, "report_velocty"),
    ({"sim": {"noise": 1.0}}, "sim.noise"),
    ({"actuator_delay_cycles": -1}, "actuator_delay_cycles"),
    ({"report_velocity": 1}, "report_velocity"),
    ({"sim": {"initial_q_rad": [0.0, 0.0]}}, "sim.initial_q_rad"),
])
def test_bad_options_are_value_errors_naming_the_option(options, key):
    with pytest.raises(ConfigError) as info:
        LoopbackDriver(ARM, options)
    assert isinstance(info.value, ValueError) and info.value.key == key


def test_the_plant_follows_the_injected_clock_deterministically():
    a, b = driver(), driver()
    fa = cycle(a, (0.3, 0.4, -0.2), 50)
    fb = cycle(b, (0.3, 0.4, -0.2), 50)
    assert fa == fb
    assert a.sim.time_s == pytest.approx(0.5)


def test_skipped_cycles_integrate_the_whole_gap():
    d = driver()
    cycle(d, (0.3, 0.0, 0.0), 1)
    d.clock.t_s += 0.04  # three cycles late
    d.read()
    assert d.sim.time_s == pytest.approx(0.05)


def test_a_stopped_clock_stops_the_plant():
    d = driver()
    q0 = d.sim.q_true
    for _ in range(5):
        d.read()
    np.testing.assert_array_equal(d.sim.q_true, q0)


def test_reopening_resumes_device_time_where_it_stopped():
    clock = ManualClock()
    d = driver(clock=clock)
    cycle(d, (0.0, 0.0, 0.0), 10)
    d.close()
    clock.t_s += 1000.0
    d.open()
    assert d.read().device_time_s == pytest.approx(0.1)


def test_report_velocity_gives_the_plant_velocity_else_none():
    ideal = driver({"report_velocity": True})
    fb = cycle(ideal, (0.5, 0.0, 0.0), 10)[-1]
    assert fb.qd_rad_s == tuple(ideal.sim.qd_true)
    assert fb.qd_rad_s[0] > 0
    assert cycle(driver(), (0.5, 0.0, 0.0), 2)[-1].qd_rad_s is None


def test_actuator_delay_applies_each_command_writes_later():
    d = driver({"actuator_delay_cycles": 2})
    d.write(Command((0.1, 0.0, 0.0), enable=True))
    assert d.sim.applied == (0.0, 0.0, 0.0)
    d.write(Command((0.2, 0.0, 0.0), enable=True))
    assert d.sim.applied == (0.0, 0.0, 0.0)
    d.write(Command((0.3, 0.0, 0.0), enable=True))
    assert d.sim.applied == (0.1, 0.0, 0.0)
    d.write(Command((0.4, 0.0, 0.0), enable=True))
    assert d.sim.applied == (0.2, 0.0, 0.0)
    d.write(Command((0.4, 0.0, 0.0), enable=False))
    assert d.sim.applied == (0.0, 0.0, 0.0)
    d.write(Command((0.5, 0.0, 0.0), enable=True))
    assert d.sim.applied == (0.0, 0.0, 0.0), "a disable flushes the queued commands"


def test_estop_is_never_delayed():
    d = driver({"actuator_delay_cycles": 3})
    for _ in range(4):
        d.write(Command((0.5, 0.5, 0.5), enable=True))
    assert d.sim.applied == (0.5, 0.5, 0.5)
    d.write(Command((0.5, 0.5, 0.5), enable=True, estop=True))
    assert d.sim.applied == (0.0, 0.0, 0.0) and d.sim.latched == {"estop"}


def test_referenced_mirrors_absolute_encoders_and_angles_are_in_the_paper_frame():
    q0 = [0.1, 0.4, -0.9]
    d = driver({"sim": {"absolute_encoders": True, "initial_q_rad": q0}})
    fb = d.read()
    assert fb.referenced
    np.testing.assert_allclose(fb.q_rad, q0, atol=1.0 / 6000)
    assert not driver().read().referenced


def test_zero_encoders_makes_those_joints_read_zero():
    d = driver({"sim": {"absolute_encoders": True}})
    d.zero_encoders([1, 3])
    fb = d.read()
    assert fb.counts[0] == 0 and fb.counts[2] == 0 and fb.counts[1] != 0
    with pytest.raises(ValueError):
        d.zero_encoders([0])


def test_payload_switches_the_plant_to_the_load_parameters():
    d = driver()
    d.set_payload(True)
    assert d.sim.params == plant_model.load_params(ARM.plant_variant)
    d.set_payload(False)
    assert d.sim.params == plant_model.nominal_params(ARM.plant_variant)


def test_plant_variant_comes_from_the_arm_config():
    arm = build(ArmConfig, {"plant_variant": "H1"})
    assert LoopbackDriver(arm).sim.params.variant == "H1"


def test_dropped_reply_counts_a_timeout_and_recovers():
    d = driver()
    d.sim.faults.drop(2)
    for _ in range(2):
        with pytest.raises(DriverTimeout):
            d.read()
    d.read()
    assert d.stats.timeouts == 2 and d.stats.cycles == 1


def test_a_closed_driver_refuses_io():
    d = LoopbackDriver(ARM)
    for call in (d.read, lambda: d.write(Command()), d.clear_faults, lambda: d.zero_encoders([1])):
        with pytest.raises(DriverIOError, match="not open"):
            call()


def test_close_powers_off():
    d = driver()
    cycle(d, (0.4, 0.0, 0.0), 3)
    assert d.sim.applied == (0.4, 0.0, 0.0)
    d.close()
    assert d.sim.applied == (0.0, 0.0, 0.0) and d.sim.enabled == (False, False, False)


def test_runs_on_the_real_clock():
    with LoopbackDriver(ARM) as d:
        t0 = d.read().device_time_s
        d.write(Command((0.2, 0.0, 0.0), enable=True))
        assert d.read().device_time_s >= t0


_u = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=40, deadline=None)
@given(steps=st.lists(st.tuples(st.tuples(_u, _u, _u), st.booleans(), st.sampled_from([0.0, 0.01, 0.07])),
                      min_size=1, max_size=25))
def test_applied_output_never_exceeds_the_limit_and_is_zero_when_disabled(steps):
    d = driver()
    for u, enable, dt in steps:
        d.clock.t_s += dt
        fb = d.read()
        assert all(abs(v) <= lim for v, lim in zip(fb.output, d.u_limit))
        assert any(fb.enabled) or fb.output == (0.0, 0.0, 0.0)
        d.write(Command(u, enable=enable))
        applied = d.sim.applied
        assert all(np.isfinite(applied)) and all(abs(v) <= lim for v, lim in zip(applied, d.u_limit))
        if not enable:
            assert applied == (0.0, 0.0, 0.0)
