"""Trajectories: the quintic, joint and Cartesian files, validation, and the named error of every
kind of bad file in tests/data/."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from config.files import read_yaml, shipped
from config.schema import ConfigError, build
from controller import kinematics as kin
from controller import trajectory as tr
from controller.arm import ArmConfig, Geometry, JointLimits

DATA = Path(__file__).resolve().parent / "data"
ARM = build(ArmConfig, read_yaml(shipped("arm/scorbot-er4pc.yaml")), source="arm/scorbot-er4pc.yaml")


def load(name: str) -> tr.Trajectory:
    """A test file through config.loader (which adds the line of the key to an error)."""
    from config.loader import load_trajectory

    return load_trajectory(DATA / name, geometry=ARM.geometry)


def finite_difference(traj: tr.Trajectory, t: float, eps: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of q_d and q'_d at t."""
    (q_m, qd_m, _), (q_p, qd_p, _) = traj.sample(t - eps), traj.sample(t + eps)
    return (q_p - q_m) / (2 * eps), (qd_p - qd_m) / (2 * eps)


# ------------------------------------------------------------------------------ the quintic

@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 1.0))
def test_quintic_derivatives_match_finite_differences(tau):
    eps = 1e-6
    lo, hi = max(0.0, tau - eps), min(1.0, tau + eps)
    s, ds, dds = tr.quintic(tau)
    assert ds == pytest.approx((tr.quintic(hi)[0] - tr.quintic(lo)[0]) / (hi - lo), abs=1e-6)
    assert dds == pytest.approx((tr.quintic(hi)[1] - tr.quintic(lo)[1]) / (hi - lo), abs=1e-4)  # one-sided at the ends
    assert -1e-12 <= s <= 1.0 + 1e-12 and ds >= 0.0


def test_quintic_is_rest_to_rest_with_the_documented_peaks():
    assert tr.quintic(0.0) == (0.0, 0.0, 0.0)
    assert tr.quintic(1.0) == pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    assert tr.quintic(0.5)[1] == pytest.approx(1.875)
    assert tr.quintic(0.5 - math.sqrt(3) / 6)[2] == pytest.approx(5.7735, rel=1e-4)


# ------------------------------------------------------------------------------ planning helpers

@settings(max_examples=100, deadline=None)
@given(st.tuples(*[st.floats(-2.0, 2.0)] * 3), st.tuples(*[st.floats(-2.0, 2.0)] * 3),
       st.floats(0.1, 1.0))
def test_move_duration_respects_the_speed_fraction(q0, q1, fraction):
    limits = JointLimits()
    traj = tr.point_to_point(q0, q1, limits, speed_fraction=fraction)
    t = np.linspace(0.0, traj.duration_s, 401)
    t = np.concatenate([t, traj.segments[0].t1_s * (0.5 + np.array([-1, 0, 1]) * math.sqrt(3) / 6)])
    _, qd, qdd = traj.sample_many(t)
    assert (np.abs(qd) <= fraction * np.array(limits.v_max_rad_s) + 1e-9).all()
    assert (np.abs(qdd) <= fraction * np.array(limits.a_max_rad_s2) + 1e-9).all()
    np.testing.assert_allclose(traj.sample(traj.duration_s)[0], q1)
    assert traj.duration_s == pytest.approx(tr.move_duration_s(q0, q1, limits, fraction) + 0.5)


def test_point_to_point_without_settle_is_one_move():
    traj = tr.point_to_point((0, 0.4, -0.9), (0.01, 0.4, -0.9), JointLimits(), settle_s=0.0, name="go")
    assert [s.kind for s in traj.segments] == ["move"] and traj.segments[0].label == "go"
    assert traj.duration_s == 0.5  # the minimum duration
    np.testing.assert_allclose(traj.end_q, (0.01, 0.4, -0.9))


def test_trajectory_needs_a_segment_and_clamps_time():
    with pytest.raises(ValueError, match="at least one segment"):
        tr.Trajectory("empty", [])
    traj = tr.point_to_point((0, 0.4, -0.9), (0.3, 0.5, -1.0), JointLimits())
    np.testing.assert_allclose(traj.sample(-5.0)[0], traj.start_q)
    np.testing.assert_allclose(traj.sample(1e6)[0], traj.end_q)


def test_load_interval_rejects_a_reversed_interval():
    with pytest.raises(ValueError, match="before it starts"):
        tr.LoadInterval(3.0, 2.0)


# ------------------------------------------------------------------------------ Cartesian files

def test_cartesian_line_moves_c_on_the_straight_line():
    traj = load("cartesian-line.yaml")
    tr.validate(traj, ARM)
    assert traj.duration_s == 20.0
    pts = {"S": np.array([0.45, -0.10, 0.30]), "G": np.array([0.30, 0.30, 0.25])}
    for seg in traj.segments:
        if seg.kind != "line":
            continue
        c0, c1 = np.array(seg.c0), np.array(seg.c1)
        assert {tuple(c0), tuple(c1)} == {tuple(pts["S"]), tuple(pts["G"])}
        direction = (c1 - c0) / np.linalg.norm(c1 - c0)
        for t in np.linspace(seg.t0_s, seg.t1_s, 41):
            c = kin.forward(ARM.geometry, traj.sample(t)[0])
            off_line = (c - c0) - ((c - c0) @ direction) * direction
            assert np.linalg.norm(off_line) < 1e-9
            assert -1e-9 <= (c - c0) @ direction <= np.linalg.norm(c1 - c0) + 1e-9


@pytest.mark.parametrize("name", ["cartesian-line.yaml", "cartesian-joint.yaml"])
def test_cartesian_derivatives_match_finite_differences(name):
    traj = load(name)
    for seg in traj.segments:
        if seg.kind == "hold":
            continue
        for frac in (0.1, 0.3, 0.5, 0.77, 0.95):
            t = seg.t0_s + frac * (seg.t1_s - seg.t0_s)
            _, qd, qdd = traj.sample(t)
            fd_qd, fd_qdd = finite_difference(traj, t)
            np.testing.assert_allclose(qd, fd_qd, atol=1e-7)
            np.testing.assert_allclose(qdd, fd_qdd, atol=1e-5)


def test_cartesian_joint_path_reaches_the_points_and_c_leaves_the_line():
    traj = load("cartesian-joint.yaml")
    tr.validate(traj, ARM)
    np.testing.assert_allclose(kin.forward(ARM.geometry, traj.sample(4.0)[0]), [0.30, 0.30, 0.25], atol=1e-12)
    np.testing.assert_allclose(kin.forward(ARM.geometry, traj.sample(8.0)[0]), [0.45, -0.10, 0.30], atol=1e-12)
    mid = kin.forward(ARM.geometry, traj.sample(2.0)[0])
    assert np.linalg.norm(mid - np.array([0.375, 0.10, 0.275])) > 1e-3  # joint interpolation curves


def test_line_and_joint_paths_share_their_end_points():
    line, joint = load("cartesian-line.yaml"), load("cartesian-joint.yaml")
    np.testing.assert_allclose(line.start_q, joint.start_q)
    np.testing.assert_allclose(line.sample(5.0)[0], joint.sample(4.0)[0], atol=1e-12)


def test_load_schedule_of_a_file():
    traj = load("cartesian-line.yaml")
    assert [traj.load_active(t) for t in (10.4, 10.5, 15.4, 15.5)] == [False, True, True, False]


# ------------------------------------------------------------------------------ bad files

@pytest.mark.parametrize("name,key,text", [
    ("bad-unknown-key.yaml", "repeats", "unknown key; allowed keys: cycle, description"),
    ("bad-unknown-point.yaml", "cycle[1].move_to", "one of the points: G, S"),
    ("bad-hold-with-duration.yaml", "cycle[0]", "a hold takes hold_s, not duration_s"),
    ("bad-unreachable.yaml", "points.Far", "0.9840 m from the shoulder pivot; reachable is 0.1450 to 0.5870 m"),
    ("bad-load-past-end.yaml", "load[0].to_s", "<= the trajectory's duration 7.500 s"),
    ("bad-invalid-yaml.yaml", "", "invalid YAML at line 8, column 5"),
    ("bad-not-a-mapping.yaml", "", "the file must hold a mapping of keys at the top"),
    ("bad-empty-cycle.yaml", "cycle", "at least one step"),
    ("bad-line-in-joint-space.yaml", "path", "'line' needs space: cartesian"),
])
def test_bad_file_gives_a_config_error_naming_file_and_key(name, key, text):
    with pytest.raises(ConfigError) as info:
        load(name)
    err = info.value
    assert err.source == str(DATA / name) and str(err).startswith(f"{DATA / name}:{err.line}: " if err.line
                                                                    else f"{DATA / name}: ")
    assert err.key == key
    assert err.line is not None or name == "bad-not-a-mapping.yaml"   # the line wherever the key is in the file
    assert text in str(err)


@pytest.mark.parametrize("name,segment,joint,quantity,limit,t_range", [
    ("bad-joint-limit.yaml", "cycle 1 step 2 move S->G", 1, "q [rad]", "[-2.6, 2.6] rad", (1.0, 9.0)),
    ("bad-too-fast.yaml", "cycle 1 step 2 move A->B", 1, "|q'| [rad/s]", "1 rad/s", (0.5, 3.0)),
    ("bad-singular.yaml", "cycle 1 step 1 move S->T", 0, "singularity margin", ">= 0.05", (0.0, 4.0)),
])
def test_bad_file_fails_validation_naming_segment_joint_time_limit(name, segment, joint, quantity, limit, t_range):
    traj = load(name)  # the file itself is well formed
    with pytest.raises(tr.TrajectoryLimitError) as info:
        tr.validate(traj, ARM)
    err = info.value
    assert (err.segment, err.joint, err.quantity) == (segment, joint, quantity)
    assert limit in err.limit and t_range[0] <= err.time_s <= t_range[1]
    assert f"segment '{segment}'" in str(err) and f"t = {err.time_s:.3f} s" in str(err) and limit in str(err)
    assert isinstance(err, ValueError)


def test_joint_limit_error_is_found_where_the_limit_is_crossed():
    err = pytest.raises(tr.TrajectoryLimitError, tr.validate, load("bad-joint-limit.yaml"), ARM).value
    q_prev = load("bad-joint-limit.yaml").sample(err.time_s - 0.01)[0]
    assert err.value > 2.6 and q_prev[0] <= 2.6


def test_validation_checks_the_velocity_peak_between_grid_points():
    """A move whose speed peak (at mid-move) only just breaks the limit, sampled on a coarse grid
    that never lands on mid-move: the peak is still found."""
    limits = ARM.limits
    dq = 1.0 * 2.5 / 1.875 * 1.001  # peak 1.001 rad/s over 2.5 s
    seg = tr.Segment("just too fast", "move", 0.0, 2.5, (0.0, 0.4, -0.9), (dq, 0.4, -0.9))
    traj = tr.Trajectory("t", [seg], geometry=ARM.geometry)
    assert limits.v_max_rad_s[0] == 1.0
    err = pytest.raises(tr.TrajectoryLimitError, tr.validate, traj, ARM, 0.3).value
    assert err.quantity == "|q'| [rad/s]" and err.time_s == pytest.approx(1.25)


def test_unreachable_line_sample_is_a_limit_error_not_a_crash():
    """A straight line between two reachable points (0.18 m from A) whose middle lies in the dead
    zone near A (0.10 m < l3 - l2 = 0.145 m).  Checked against an arm with every other limit wide
    open, so that the IK failure itself is what validation meets."""
    g = ARM.geometry
    c0, c1 = (g.d1_m + 0.10, 0.0, g.l1_m + 0.15), (g.d1_m + 0.10, 0.0, g.l1_m - 0.15)
    seg = tr.Segment("through the dead zone", "line", 0.0, 4.0, tuple(kin.inverse(g, c0)), tuple(kin.inverse(g, c1)),
                     c0, c1)
    traj = tr.Trajectory("t", [seg], geometry=g)
    with pytest.raises(kin.UnreachableError):
        traj.sample(2.0)
    wide = (4.0, 4.0, 4.0)
    open_arm = ArmConfig(geometry=g, limits=JointLimits(
        q_min_rad=tuple(-v for v in wide), q_max_rad=wide, hard_min_rad=tuple(-v for v in wide), hard_max_rad=wide,
        v_max_rad_s=(1e9,) * 3, a_max_rad_s2=(1e12,) * 3, singular_margin_rad=0.0))
    err = pytest.raises(tr.TrajectoryLimitError, tr.validate, traj, open_arm).value
    assert (err.segment, err.joint, err.quantity) == ("through the dead zone", 0, "reachability")
    assert 0.0 < err.time_s < 2.0 and "reachable is 0.1450 to 0.5870 m" in err.limit
    # The shipped arm rejects the line earlier: the folded elbow is far beyond the joint limits.
    assert pytest.raises(tr.TrajectoryLimitError, tr.validate, traj, ARM).value.quantity == "q [rad]"


def test_validation_refuses_a_trajectory_built_for_another_geometry():
    data = read_yaml(DATA / "cartesian-line.yaml")
    other = tr.from_mapping(data, geometry=Geometry(l3_m=0.40))
    with pytest.raises(ValueError, match="build it with the arm's geometry"):
        tr.validate(other, ARM)
    tr.validate(tr.from_mapping(data), ARM)  # the default geometry is the shipped arm's


# ------------------------------------------------------------------------------ size caps and the vectorised check

def paper_with(**changes) -> dict:
    return {**read_yaml(shipped("trajectories/paper.yaml")), "load": [], **changes}


@pytest.mark.parametrize("changes,fragment", [
    ({"repeat": 1000, "cycle": [{"hold_s": 3600.0}]}, "repeat 1000 x 3600 s per cycle"),
    ({"repeat": 81, "cycle": [{"hold_s": 40.0}, {"move_to": "G", "duration_s": 5.0}, {"move_to": "S", "duration_s": 5.0}]},
     "repeat 81 x 50 s per cycle (its hold_s and duration_s) is 4050 s"),
    ({"repeat": 1000, "cycle": [{"hold_s": 0.01}] * 11}, "repeat 1000 x 11 steps per cycle is 11000"),
])
def test_too_much_motion_is_refused_before_anything_is_built(changes, fragment):
    with pytest.raises(ConfigError) as info:
        tr.from_mapping(paper_with(**changes), source="long.yaml")
    err = info.value
    assert (err.source, err.key, err.value) == ("long.yaml", "repeat", changes["repeat"])
    assert fragment in str(err) and "lower repeat" in str(err)
    assert tr.from_mapping(paper_with(repeat=240)).duration_s == tr.MAX_DURATION_S  # exactly an hour is legal


def reference_verdict(traj: tr.Trajectory, arm: ArmConfig, dt_s: float = 0.01):
    """The validation as it was, one Segment.sample per grid time, for comparison."""
    lim = arm.limits
    for seg in traj.segments:
        n = max(1, int(math.ceil((seg.t1_s - seg.t0_s) / dt_s)))
        times = np.linspace(seg.t0_s, seg.t1_s, n + 1)
        if seg.kind == "move":
            times = np.sort(np.concatenate([times, seg.t0_s + (seg.t1_s - seg.t0_s) * tr._QUINTIC_PEAKS_TAU]))
        for t in times:
            try:
                q, qd, qdd = seg.sample(float(t), traj.geometry)
            except (kin.UnreachableError, np.linalg.LinAlgError):
                return (seg.label, 0, "reachability", float(t))
            for j in range(3):
                for quantity, broken in (("q [rad]", not lim.q_min_rad[j] <= q[j] <= lim.q_max_rad[j]),
                                         ("|q'| [rad/s]", abs(qd[j]) > lim.v_max_rad_s[j]),
                                         ("|q''| [rad/s^2]", abs(qdd[j]) > lim.a_max_rad_s2[j])):
                    if broken:
                        return (seg.label, j + 1, quantity, float(t))
            if kin.singularity_margin(traj.geometry, q) < lim.singular_margin_rad:
                return (seg.label, 0, "singularity margin", float(t))
    return None


def verdict(traj: tr.Trajectory, arm: ArmConfig, dt_s: float = 0.01):
    try:
        tr.validate(traj, arm, dt_s)
    except tr.TrajectoryLimitError as err:
        return (err.segment, err.joint, err.quantity, err.time_s)
    return None


@pytest.mark.parametrize("name", ["paper", "paper x12", "cartesian-line.yaml", "cartesian-joint.yaml",
                                  "bad-joint-limit.yaml", "bad-too-fast.yaml", "bad-singular.yaml"])
def test_vectorised_validation_gives_the_verdicts_of_the_sample_by_sample_one(name):
    if name.startswith("paper"):
        traj = tr.from_mapping(paper_with(repeat=12 if "x12" in name else 3), geometry=ARM.geometry)
    else:
        traj = load(name)
    expected = reference_verdict(traj, ARM)
    assert (expected is None) == (not name.startswith("bad"))
    assert verdict(traj, ARM) == expected


joint_pose = st.tuples(st.floats(-2.8, 2.8), st.floats(-0.6, 2.4), st.floats(-2.6, 0.3))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(joint_pose, st.floats(0.3, 15.0)), min_size=1, max_size=4), st.booleans())
def test_vectorised_validation_agrees_on_random_moves_and_lines(steps, cartesian):
    """Random joint moves, or straight lines between the C points of the same poses: whatever
    the reference says (pass, a limit, a singular or unreachable sample), validate says too."""
    g = ARM.geometry
    segs, t, here = [], 0.0, (0.0, 0.4, -0.9)
    for k, (pose, dur) in enumerate(steps):
        if cartesian:
            c0, c1 = tuple(kin.forward(g, here)), tuple(kin.forward(g, pose))
            try:
                q0, q1 = tuple(kin.inverse(g, c0)), tuple(kin.inverse(g, c1))
            except kin.UnreachableError:
                return                                  # an end point on the base axis: not a line file
            segs.append(tr.Segment(f"s{k}", "line", t, t + dur, q0, q1, c0, c1))
        else:
            segs.append(tr.Segment(f"s{k}", "move", t, t + dur, here, pose))
        t, here = t + dur, pose
    traj = tr.Trajectory("random", segs, geometry=g)
    expected = reference_verdict(traj, ARM, 0.05)
    got = verdict(traj, ARM, 0.05)
    assert (got is None) == (expected is None)
    if expected is not None:
        assert got[:3] == expected[:3] and got[3] == pytest.approx(expected[3], abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.7, 0.7), st.floats(-0.7, 0.7), st.floats(-0.4, 0.9)), min_size=1, max_size=8))
def test_the_vectorised_kinematics_validation_uses_match_the_scalar_ones(points):
    g = ARM.geometry
    q, ok = kin.inverse_many(g, np.array(points))
    for p, qi, oki in zip(points, q, ok):
        try:
            expected = kin.inverse(g, p)
        except kin.UnreachableError:
            assert not oki and np.isnan(qi).all()
            continue
        assert oki
        np.testing.assert_allclose(qi, expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(kin.jacobian_many(g, qi[None])[0], kin.jacobian(g, expected), rtol=0, atol=1e-12)


# ------------------------------------------------------------------------------ the fast sampling path

def _reference_segment_sample(seg: tr.Segment, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment.sample of a hold or joint move written plainly, on numpy arrays throughout."""
    if seg.kind == "hold":
        return np.array(seg.q0), np.zeros(3), np.zeros(3)
    dur = seg.t1_s - seg.t0_s
    tau = min(1.0, max(0.0, (t - seg.t0_s) / dur))
    s, ds, dds = tr.quintic(tau)
    dq = np.subtract(seg.q1, seg.q0)
    return np.array(seg.q0) + s * dq, (ds / dur) * dq, (dds / (dur * dur)) * dq


def _reference_trajectory_sample(traj: tr.Trajectory, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trajectory.sample by a bisection every time, without any cache."""
    import bisect

    t = min(max(t, 0.0), traj.segments[-1].t1_s)
    starts = [s.t0_s for s in traj.segments]
    i = min(max(bisect.bisect_right(starts, t) - 1, 0), len(starts) - 1)
    return _reference_segment_sample(traj.segments[i], t)


def _same_bits(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> bool:
    """Equal as float64 bit patterns (so -0.0 differs from 0.0, and a NaN equals the same NaN)."""
    return all(x.dtype == y.dtype == np.float64 and x.shape == y.shape and x.tobytes() == y.tobytes()
               for x, y in zip(a, b))


joint = st.floats(-3.0, 3.0, allow_nan=False, allow_subnormal=True)
point = st.tuples(joint, joint, joint)


@settings(max_examples=300, deadline=None)
@given(q0=point, q1=point, t0=st.floats(0.0, 100.0), dur=st.floats(1e-3, 50.0),
       ts=st.lists(st.floats(-10.0, 200.0) | st.just(math.nan), min_size=1, max_size=20),
       kind=st.sampled_from(["move", "move", "hold"]))
def test_segment_sample_equals_the_plain_numpy_formula_bit_for_bit(q0, q1, t0, dur, ts, kind):
    """The float path of Segment.sample is the numpy formula's arithmetic in the same order."""
    seg = tr.Segment("s", kind, t0, t0 + dur, q0, q1 if kind == "move" else q0)
    for t in ts + [t0, t0 + dur, seg.t1_s, math.nextafter(seg.t1_s, -math.inf), math.nextafter(t0, math.inf)]:
        assert _same_bits(seg.sample(t), _reference_segment_sample(seg, t)), t


def test_segment_sample_of_integer_end_points_keeps_the_numpy_path():
    seg = tr.Segment("ints", "move", 0.0, 2.0, (0, 1, 2), (3, -1, 2))   # type: ignore[arg-type]
    for t in (0.0, 0.3, 1.0, 2.0):
        assert _same_bits(seg.sample(t), _reference_segment_sample(seg, t))


@settings(max_examples=60, deadline=None)
@given(steps=st.lists(st.tuples(st.sampled_from(["move", "hold"]), st.floats(1e-3, 3.0), point),
                      min_size=1, max_size=12),
       jumps=st.lists(st.floats(-2.0, 40.0) | st.just(math.nan) | st.just(math.inf), max_size=30),
       dt=st.floats(1e-4, 0.2))
def test_trajectory_sample_equals_a_fresh_bisection_forwards_backwards_and_pickled(steps, jumps, dt):
    """segment_at's cache of the last segment and the cached duration and load pairs change no
    answer: forward sampling (the loop's), random jumps, and the pickled (packed) trajectory."""
    import pickle

    segs, t, here = [], 0.0, (0.0, 0.4, -0.9)
    for kind, dur, target in steps:
        segs.append(tr.Segment("x", kind, t, t + dur, here, target if kind == "move" else here))
        here = target if kind == "move" else here
        t += dur
    load = (tr.LoadInterval(0.25 * t, 0.5 * t), tr.LoadInterval(0.75 * t, t))
    traj = tr.Trajectory("t", segs, load)
    packed = pickle.loads(pickle.dumps(traj))
    forward = [k * dt - 0.5 for k in range(int((t + 1.0) / dt) + 2)][:3000]
    for when in forward + jumps + [s.t0_s for s in segs] + [s.t1_s for s in segs]:
        want = _reference_trajectory_sample(traj, when)
        for one in (traj, packed):
            assert _same_bits(one.sample(when), want), when
            assert one.load_active(when) is any(iv.from_s <= when < iv.to_s for iv in load)
            assert one.duration_s == segs[-1].t1_s


def test_segment_at_of_unsorted_starts_is_the_bisection_s_answer():
    """Starts out of order (no file builds them) get no cache: the bisection decides, as it did."""
    import bisect

    a, b = (0.0, 0.4, -0.9), (0.1, 0.45, -0.95)
    segs = [tr.Segment(f"{i}", "move", t0, t0 + 1.0, a, b) for i, t0 in enumerate((0.0, 3.0, 1.0, 2.0))]
    traj = tr.Trajectory("unsorted", segs)
    starts = [s.t0_s for s in segs]
    for t in (0.5, 1.5, 2.5, 3.5, 1.2, 0.1, 3.9):
        assert traj.segment_at(t) is segs[min(max(bisect.bisect_right(starts, t) - 1, 0), 3)]
