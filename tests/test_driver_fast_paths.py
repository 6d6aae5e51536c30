"""The per-cycle fast paths of the driver layer give exactly what the plain formulas gave.

SimArm.sample() against the separate sensor/property calls (count noise included),
Driver.clamp_u and counts_to_rad against the comprehension forms they replaced, the precomputed
home-switch spans against the per-call computation, and the free-motion shortcut of
SimArm._integrate against the general path (an end stop in the span).
"""
from __future__ import annotations

import math
import types

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller import plant_model
from controller.arm import ArmConfig
from drivers.loopback import LoopbackDriver
from drivers.sim_arm import SimArm, SimArmOptions

ARM = ArmConfig()


def _separate_calls(sim: SimArm) -> tuple:
    return (sim.counts(), sim.switches(), sim.estop_input, sim.enabled, sim.latched, sim.time_s, sim.applied,
            tuple(sim.qd_true.tolist()))


def _moving(noise: float, seed: int = 3) -> SimArm:
    sim = SimArm(ARM, SimArmOptions(noise_counts=noise, seed=seed))
    assert sim.set_enabled(True)
    sim.command((0.3, 0.4, -0.2))
    sim.advance_to(0.03)
    return sim


def test_sample_is_the_separate_calls_with_the_same_noise_draws():
    a, b = _moving(2.5), _moving(2.5)
    for k in range(1, 6):
        for s in (a, b):
            s.command((0.3, 0.4, -0.2))
            s.advance_to(0.03 + 0.01 * k)
        assert a.sample() == _separate_calls(b)


def test_sample_sees_injected_faults_like_the_separate_calls():
    a, b = _moving(0.0), _moving(0.0)
    for s in (a, b):
        s.faults.freeze(2)
        s.faults.jump(1, 7)
        s.faults.force_switch(3, True)
        s.faults.amplifier_fault = True
    assert a.sample() == _separate_calls(b)
    assert "amplifier" in a.sample()[4] and a.sample()[3] == (False, False, False)


def _switches_formula(sim: SimArm) -> tuple:
    h, o = sim.arm.homing, sim.options
    out = []
    for j in range(3):
        forced = sim.faults.switch_forced[j]
        if forced is not None:
            out.append(bool(forced))
            continue
        edge = h.switch_edge_rad[j] + o.switch_offset_rad[j]
        other = edge + h.search_direction[j] * h.switch_width_rad[j]
        out.append(min(edge, other) <= sim._q[j] <= max(edge, other))
    return tuple(out)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-3.2, 3.2), min_size=3, max_size=3),
       st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3))
def test_switch_spans_give_the_per_call_formula(q, offset):
    sim = SimArm(ARM, SimArmOptions(switch_offset_rad=tuple(offset)))
    sim._q = list(q)
    assert sim.switches() == _switches_formula(sim)
    # exactly on an edge
    j = 1
    sim._q[j] = ARM.homing.switch_edge_rad[j] + offset[j]
    assert sim.switches() == _switches_formula(sim)


_SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, -0.5, 1.5, -1.5, math.inf, -math.inf, math.nan, 1e-300, -1e-300]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(_SPECIAL)),
                min_size=3, max_size=3),
       st.lists(st.sampled_from([1.0, 0.5, 0.25, 1e-9]), min_size=3, max_size=3))
def test_clamp_u_is_max_min_bit_for_bit(u, lim):
    limited = type("LimitedLoopback", (LoopbackDriver,), {"u_limit": property(lambda self: tuple(lim))})
    got = limited(ARM).clamp_u(u)
    want = tuple(max(-lim[j], min(lim[j], float(u[j]))) if math.isfinite(float(u[j])) else 0.0 for j in range(3))
    assert got == want
    assert [math.copysign(1.0, g) for g in got] == [math.copysign(1.0, w) for w in want]   # signed zeros


@given(st.lists(st.integers(-10**7, 10**7), min_size=3, max_size=3))
def test_counts_to_rad_is_the_comprehension(counts):
    enc = ARM.encoders
    want = tuple(counts[j] * enc.direction[j] / enc.counts_per_rad[j] for j in range(3))
    assert LoopbackDriver(ARM).counts_to_rad(counts) == want


def _reference_integrate(self: SimArm, span_s: float) -> None:
    """SimArm._integrate as session 1 wrote it, before the compiled RK4 run: one RK4 step at a time
    (plant_model.rk4_floats), each checked against the end stops and the locked rotors."""
    n = max(1, math.ceil(span_s / self.options.step_s - 1e-9))
    dt = span_s / n
    lo1, lo2, lo3 = self._lo
    hi1, hi2, hi3 = self._hi
    x = (*self._q, *self._qd)
    u = tuple(self._applied)
    for _ in range(n):
        x0 = x
        x = plant_model.rk4_floats(self._params, x0, u, dt)
        stalled = self.faults.stalled
        if (lo1 < x[0] < hi1 and lo2 < x[1] < hi2 and lo3 < x[2] < hi3
                and not (stalled[0] or stalled[1] or stalled[2])):
            if self._stall_time_s[0] or self._stall_time_s[1] or self._stall_time_s[2]:
                self._stall_time_s = [0.0, 0.0, 0.0]
            continue
        x = self._constrain(x0, x, dt)
        u = tuple(self._applied)
    self._q, self._qd = list(x[:3]), list(x[3:])


def _state(sim: SimArm) -> tuple:
    return (sim._q, sim._qd, sim._t, sorted(sim.latched), sim._stall_time_s, sim.applied, sim.enabled)


@pytest.mark.parametrize("start, u, stall", [
    ((-0.3, 0.2, -0.6), (0.3, 0.4, -0.2), None),                          # free motion
    ((ARM.limits.hard_min_rad[0] + 0.003, 0.2, -0.6), (-0.9, 0.1, 0.0), None),   # into an end stop, over-current
    ((-0.3, ARM.limits.hard_max_rad[1] - 0.003, -0.6), (0.0, 0.9, 0.0), None),
    ((-0.3, 0.2, -0.6), (0.9, 0.4, -0.2), 1),                             # a locked rotor, over-current
])
def test_integrate_is_the_one_step_at_a_time_loop_bit_for_bit(start, u, stall):
    new = SimArm(ARM, SimArmOptions(initial_q_rad=start))
    ref = SimArm(ARM, SimArmOptions(initial_q_rad=start))
    ref._integrate = types.MethodType(_reference_integrate, ref)  # type: ignore[method-assign]
    for s in (new, ref):
        assert s.set_enabled(True)
        if stall:
            s.faults.stall(stall)
    for k in range(1, 80):
        for s in (new, ref):
            s.command(u)
            s.advance_to(0.0137 * k)          # spans of 14 steps, some cut by the trip
        assert _state(new) == _state(ref)
