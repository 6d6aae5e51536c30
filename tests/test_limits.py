"""The limit chain and the braking profile."""
from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.arm import JointLimits
from daemon.limits import LimitChain
from daemon.motion import BrakingProfile
from daemon.safety import SafetyConfig

LIM = JointLimits()
CHAIN = LimitChain(LIM, SafetyConfig(), (0.8, 0.8, 0.8))
finite = st.floats(-5.0, 5.0)
anyfloat = st.one_of(finite, st.sampled_from([math.nan, math.inf, -math.inf]))


@given(st.tuples(anyfloat, anyfloat, anyfloat), st.tuples(finite, finite, finite), st.tuples(finite, finite, finite),
       st.tuples(st.booleans(), st.booleans(), st.booleans()))
@settings(max_examples=400, deadline=None)
def test_the_chain_output_is_finite_saturated_and_never_pushes_out_or_faster(u, q, qd, homed):
    r = CHAIN.apply(u, q, qd, homed)
    for j in range(3):
        assert math.isfinite(r.u[j]) and abs(r.u[j]) <= 0.8
        if not math.isfinite(u[j]):
            assert r.u[j] == 0.0 and r.nonfinite is not None
        if homed[j] and q[j] > LIM.q_max_rad[j]:
            assert r.u[j] <= 0.0
        if homed[j] and q[j] < LIM.q_min_rad[j]:
            assert r.u[j] >= 0.0
        if abs(qd[j]) > 1.2 * LIM.v_max_rad_s[j]:
            assert r.u[j] * qd[j] <= 0.0


def test_a_soft_limit_breach_is_reported_only_moving_outward_and_only_when_homed():
    q = (0.0, LIM.q_max_rad[1] + 0.05, 0.0)
    assert CHAIN.apply((0, 0.3, 0), q, (0, 0.1, 0), (True, True, True)).soft_limit_breach == 2
    assert CHAIN.apply((0, 0.3, 0), q, (0, -0.1, 0), (True, True, True)).soft_limit_breach is None
    assert CHAIN.apply((0, 0.3, 0), q, (0, 0.1, 0), (True, False, True)).soft_limit_breach is None


def test_inside_the_limits_the_chain_only_saturates():
    r = CHAIN.apply((0.5, -2.0, 0.1), (0.0, 0.4, -0.9), (0.1, 0.1, 0.1), (True, True, True))
    assert r.u == (0.5, -0.8, 0.1) and r.saturated == (False, True, False)


@given(st.tuples(finite, finite, finite), st.floats(0.1, 1.0))
@settings(max_examples=200, deadline=None)
def test_braking_stays_within_the_limits_and_ends_at_rest(v0, frac):
    p = BrakingProfile((0.0, 0.4, -0.9), v0, LIM, frac)
    for t in np.linspace(0.0, p.duration_s + 0.1, 50):
        q, qd, qdd = p.sample(float(t))
        assert np.all(np.abs(qd) <= np.array(LIM.v_max_rad_s) + 1e-12)
        assert np.all(np.abs(qdd) <= frac * np.array(LIM.a_max_rad_s2) + 1e-12)
    q_end, qd_end, _ = p.sample(p.duration_s + 1.0)
    assert np.allclose(qd_end, 0.0)
    # constant deceleration: the distance is v^2 / (2 a) per joint
    v = np.clip(v0, -1.0, 1.0)
    assert np.allclose(np.abs(q_end - (0.0, 0.4, -0.9)), v * v / (2 * frac * 3.0), atol=1e-9)


def test_velocity_noise_below_the_deadband_is_not_outward_motion():
    beyond = (0.0, LIM.q_max_rad[1] + 0.05, 0.0)
    deadband = SafetyConfig().soft_limit_deadband_rad_s
    homed = (True, True, True)
    assert CHAIN.apply((0, 0, 0), beyond, (0, 0.9 * deadband, 0), homed).soft_limit_breach is None
    assert CHAIN.apply((0, 0, 0), beyond, (0, 1.1 * deadband, 0), homed).soft_limit_breach == 2
    below = (0.0, LIM.q_min_rad[1] - 0.05, 0.0)
    assert CHAIN.apply((0, 0, 0), below, (0, -0.9 * deadband, 0), homed).soft_limit_breach is None
    assert CHAIN.apply((0, 0, 0), below, (0, -1.1 * deadband, 0), homed).soft_limit_breach == 2


def _reference_chain(u, q, qd, homed, lim=LIM, sf=SafetyConfig(), u_limit=CHAIN.u_limit):
    """The chain as first written (per-joint thresholds computed in place, numpy inputs indexed)."""
    from daemon.limits import LimitResult
    out, pos_l, vel_l, sat = [0.0] * 3, [False] * 3, [False] * 3, [False] * 3
    breach = nonfinite = None
    for j in range(3):
        v = float(u[j])
        if not math.isfinite(v):
            nonfinite = nonfinite or j + 1
            continue
        if homed[j]:
            if q[j] > lim.q_max_rad[j]:
                if v > 0.0:
                    v, pos_l[j] = 0.0, True
                if q[j] > lim.q_max_rad[j] + sf.soft_limit_margin_rad and qd[j] > sf.soft_limit_deadband_rad_s \
                        and breach is None:
                    breach = j + 1
            elif q[j] < lim.q_min_rad[j]:
                if v < 0.0:
                    v, pos_l[j] = 0.0, True
                if q[j] < lim.q_min_rad[j] - sf.soft_limit_margin_rad and qd[j] < -sf.soft_limit_deadband_rad_s \
                        and breach is None:
                    breach = j + 1
        if abs(qd[j]) > sf.velocity_limit_factor * lim.v_max_rad_s[j] and v * qd[j] > 0.0:
            v, vel_l[j] = 0.0, True
        cap = u_limit[j]
        if v > cap or v < -cap:
            v, sat[j] = max(-cap, min(cap, v)), True
        out[j] = v
    return LimitResult(tuple(out), breach, nonfinite, tuple(pos_l), tuple(vel_l), tuple(sat))


@given(st.tuples(anyfloat, anyfloat, anyfloat), st.tuples(finite, finite, finite), st.tuples(finite, finite, finite),
       st.tuples(st.booleans(), st.booleans(), st.booleans()), st.booleans())
@settings(max_examples=400, deadline=None)
def test_the_chain_gives_exactly_what_the_per_joint_reference_gives(u, q, qd, homed, arrays):
    if arrays:
        u, q, qd = np.array(u), np.array(q), np.array(qd)
    r, ref = CHAIN.apply(u, q, qd, homed), _reference_chain(u, q, qd, homed)
    assert r == ref and repr(r) == repr(ref)
    assert all(type(v) is float for v in r.u)


def test_one_encoder_count_over_a_short_sample_is_not_outward_motion():
    """The spurious soft_limit fault of an arm resting on the shoulder stop ("joint 2 at -0.6109
    rad moving outward"): one count of joint 2 (1/6503.6 rad) flickering over a 5 ms sample
    interval reads 0.031 rad/s, above the deadband.  The count's own velocity widens the deadband."""
    at_stop = (0.0, LIM.hard_min_rad[1], 0.0)
    one_count_5ms = (1.0 / 6503.6) / 0.005
    homed = (True, True, True)
    assert CHAIN.apply((0, 0, 0), at_stop, (0, -one_count_5ms, 0), homed).soft_limit_breach == 2   # deadband alone
    resolution = (0.0, one_count_5ms, 0.0)
    assert CHAIN.apply((0, 0, 0), at_stop, (0, -one_count_5ms, 0), homed, resolution).soft_limit_breach is None
    # Real outward motion still faults: the deadband plus one count per sample, exceeded.
    fast = -(SafetyConfig().soft_limit_deadband_rad_s + one_count_5ms) * 1.1
    assert CHAIN.apply((0, 0, 0), at_stop, (0, fast, 0), homed, resolution).soft_limit_breach == 2


def test_an_arm_resting_on_its_stop_does_not_fault_when_a_count_flickers():
    """In the loop: the arm rests on the shoulder stop, powered and holding, at a 5 ms period;
    the encoder reads one count more, then back (either way round).  No soft_limit fault."""
    from support.daemon_rig import DaemonRig
    from daemon.loop import LoopConfig
    from daemon.safety import State

    for sign in (1, -1):
        rig = DaemonRig(absolute=True, initial_q=(0.0, LIM.hard_min_rad[1], -0.9), report_velocity=False,
                        loop=LoopConfig(gc_freeze=False, period_s=0.005))
        try:
            rig.cycles(100)
            assert rig.request("start").ok
            rig.cycles(50)
            rig.sim.faults.jump(2, sign)
            rig.cycles(1)
            rig.sim.faults.jump(2, -sign)
            rig.cycles(5)
            assert rig.state is State.ENABLED and rig.loop.status().faults == (), rig.loop.status().faults
        finally:
            rig.close()
