"""The article's trajectory as shipped in config/trajectories/paper.yaml (paper-model.md 5.1)."""
from __future__ import annotations

import numpy as np
import pytest

from config.files import read_yaml, shipped
from config.schema import build
from controller import kinematics as kin
from controller import trajectory as tr
from controller.arm import ArmConfig

ARM = build(ArmConfig, read_yaml(shipped("arm/scorbot-er4pc.yaml")), source="arm/scorbot-er4pc.yaml")
PAPER = tr.from_mapping(read_yaml(shipped("trajectories/paper.yaml")), source="trajectories/paper.yaml",
                        geometry=ARM.geometry)
Q_S = np.array([0.0, 0.4, -0.9])
Q_G = np.array([1.2, 0.8, -1.5])
EPS = 1e-7


def boundaries() -> list[float]:
    return sorted({s.t0_s for s in PAPER.segments} | {s.t1_s for s in PAPER.segments})


def test_passes_validation_against_the_shipped_arm():
    tr.validate(PAPER, ARM)
    assert ARM.homing.ready_pose_rad == tuple(Q_S)  # homing ends where the trajectory starts


def test_lasts_45_s_in_three_15_s_cycles():
    assert PAPER.name == "paper"
    assert PAPER.duration_s == 45.0
    assert len(PAPER.segments) == 12
    expected = [0.0, 2.5, 7.5, 10.0]
    for cycle in range(3):
        segs = PAPER.segments[4 * cycle:4 * cycle + 4]
        assert [s.t0_s for s in segs] == [15.0 * cycle + t for t in expected]
        assert [s.kind for s in segs] == ["hold", "move", "hold", "move"]
        assert all(s.label.startswith(f"cycle {cycle + 1} ") for s in segs)


def test_cycle_1_ends_at_15_s_at_s():
    q, qd, qdd = PAPER.sample(15.0)
    np.testing.assert_allclose(q, Q_S, atol=1e-15)
    np.testing.assert_allclose(qd, 0.0, atol=1e-15)
    assert PAPER.segments[3].label == "cycle 1 step 4 move G->S" and PAPER.segments[3].t1_s == 15.0
    np.testing.assert_allclose(kin.forward(ARM.geometry, q), [0.541, 0.0, 0.260], atol=5e-4)


def test_turning_point_g_is_reached_in_every_cycle():
    for cycle in range(3):
        for t in (15.0 * cycle + 7.5, 15.0 * cycle + 8.75, 15.0 * cycle + 10.0):
            np.testing.assert_allclose(PAPER.sample(t)[0], Q_G, atol=1e-15)


def test_starts_and_ends_at_rest():
    for t in (0.0, 1.0, 45.0):
        q, qd, qdd = PAPER.sample(t)
        np.testing.assert_allclose(q, Q_S, atol=1e-15)
        assert not qd.any() and not qdd.any()
    np.testing.assert_allclose(PAPER.start_q, Q_S)
    np.testing.assert_allclose(PAPER.end_q, Q_S)


@pytest.mark.parametrize("t", [t for t in boundaries() if 0.0 < t < 45.0])
def test_continuous_in_position_velocity_and_acceleration_at_every_boundary(t):
    """Segment and cycle boundaries: the quintic meets the holds with zero velocity and acceleration."""
    before, after = PAPER.sample(t - EPS), PAPER.sample(t + EPS)
    np.testing.assert_allclose(before[0], after[0], atol=1e-12)
    np.testing.assert_allclose(before[1], after[1], atol=1e-9)
    np.testing.assert_allclose(before[2], after[2], atol=1e-5)


def test_continuous_everywhere_on_a_fine_grid():
    t = np.arange(0.0, 45.0 + 1e-9, 0.005)
    q, qd, qdd = PAPER.sample_many(t)
    assert q.shape == (t.size, 3)
    # Steps bounded by the next derivative's bound: no jump anywhere.
    dt = np.diff(t)[:, None]
    assert (np.abs(np.diff(q, axis=0)) <= 1.0 * dt + 1e-12).all()
    assert (np.abs(np.diff(qd, axis=0)) <= 3.0 * dt + 1e-12).all()
    # q'_d is the derivative of q_d: trapezoidal integration of q'_d gives back q_d.
    integrated = q[0] + np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (qd[1:] + qd[:-1]) * dt, axis=0)])
    np.testing.assert_allclose(integrated, q, atol=1e-5)


def test_acceleration_bounded_within_the_arm_limits():
    t = np.arange(0.0, 45.0, 0.01)
    _, qd, qdd = PAPER.sample_many(t)
    assert np.abs(qdd).max() <= min(ARM.limits.a_max_rad_s2)
    assert np.abs(qd).max() <= min(ARM.limits.v_max_rad_s)
    # The quintic's exact peaks for the largest joint step (elbow, 0.6 rad in 5 s).
    assert np.abs(qd[:, 2]).max() == pytest.approx(1.875 * 0.6 / 5.0, rel=1e-3)
    assert np.abs(qdd[:, 2]).max() == pytest.approx(10 / np.sqrt(3) * 0.6 / 25.0, rel=1e-3)


def test_load_intervals_as_in_paper_model_5_1():
    assert [(iv.from_s, iv.to_s) for iv in PAPER.load] == [(16.25, 23.75), (31.25, 38.75)]
    t = np.arange(0.0, 45.0, 0.01)
    active = np.array([PAPER.load_active(float(x)) for x in t])
    expected = ((t >= 16.25) & (t < 23.75)) | ((t >= 31.25) & (t < 38.75))
    assert (active == expected).all()
    for cycle in (1, 2):  # picked in the S-dwell, released in the G-dwell of cycles 2 and 3
        pick, release = PAPER.load[cycle - 1].from_s, PAPER.load[cycle - 1].to_s
        assert PAPER.segment_at(pick).label == f"cycle {cycle + 1} step 1 hold at S"
        assert PAPER.segment_at(release).label == f"cycle {cycle + 1} step 3 hold at G"
    assert not any(PAPER.load_active(x) for x in np.arange(0.0, 15.0, 0.01))  # cycle 1 unloaded
