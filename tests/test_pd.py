"""The PD-only law (paper-model.md 4.2) against a hand computation, and its input checks."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from config.files import read_yaml, shipped
from config.schema import ConfigError, build
from controller.base import ControllerDiverged, Reference
from controller.pd import PDConfig, PDController, TrackingGains
from controller.plant_model import P_NOMINAL, nominal_params


def test_pd_law_by_hand():
    p = P_NOMINAL
    gains = TrackingGains(lambda_=(1.0, 2.0, 0.5), k_d=(1.2, 0.8, 1.5))
    ctrl = PDController(PDConfig(gains), nominal_params())
    q = np.array([0.3, 0.01, -0.02])
    qd = np.array([0.1, -0.2, 0.05])
    ref = Reference(np.array([0.25, 0.0, 0.0]), np.array([0.0, 0.1, 0.0]), np.array([1.0, -2.0, 0.5]))
    h = 0.01
    # M of paper-model.md 1.3 (H2) written out at the measured q.
    c2, c23, c3 = math.cos(0.01), math.cos(-0.01), math.cos(-0.02)
    m = np.array([[p[0] + p[1] * c2**2 + p[2] * c23**2 + 2 * p[3] * c2 * c23, 0, 0],
                  [0, p[1] + p[2] + 2 * p[3] * c3 + p[4], p[2] + p[3] * c3],
                  [0, p[2] + p[3] * c3, p[2]]])
    e = np.array([0.05, 0.01, -0.02])
    e2 = np.array([0.1, -0.3, 0.05])
    s = e2 + np.array([1.0, 2.0, 0.5]) * e
    y_d = h * (ref.qdd - np.array([1.0, 2.0, 0.5]) * e2)
    u_expected = -(1 / h) * m @ (np.array([1.2, 0.8, 1.5]) * s - y_d)
    out = ctrl.step(q, qd, ref, h)
    assert out.s == pytest.approx(s, abs=1e-15)
    assert out.u == pytest.approx(u_expected, rel=1e-12)
    assert out.U_PD == pytest.approx(-(1 / h) * m @ (np.array([1.2, 0.8, 1.5]) * s), rel=1e-12)
    assert out.U_D == pytest.approx(m @ (ref.qdd - np.array([1.0, 2.0, 0.5]) * e2), rel=1e-12)
    assert not out.U_A.any() and not out.U_S.any()


finite = st.floats(-3.0, 3.0, allow_nan=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)


@settings(max_examples=100, deadline=None)
@given(vec3, vec3, vec3, vec3, vec3)
def test_parts_add_up_to_u(q, qd, q_d, qd_d, qdd_d):
    out = PDController(PDConfig(), nominal_params()).step(q, qd, Reference(q_d, qd_d, qdd_d), 0.01)
    assert out.U_A + out.U_PD + out.U_S + out.U_D == pytest.approx(out.u, abs=1e-12)


def test_holding_at_the_reference_commands_nothing_but_feed_forward():
    q = np.array([0.0, 0.4, -0.9])
    out = PDController(PDConfig(), nominal_params()).step(q, np.zeros(3), Reference.hold(q), 0.01)
    assert not out.u.any()  # no gravity model in the PD law: the sag is what the PD rows measure


def test_non_finite_input_is_a_typed_error_not_a_command():
    ctrl = PDController(PDConfig(), nominal_params())
    with pytest.raises(ControllerDiverged, match="q' joint 2"):
        ctrl.step(np.zeros(3), np.array([0.0, math.nan, 0.0]), Reference.hold(np.zeros(3)), 0.01)
    with pytest.raises(ValueError, match="sample time"):
        ctrl.step(np.zeros(3), np.zeros(3), Reference.hold(np.zeros(3)), 0.0)


def test_gains_outside_the_stable_range_are_rejected_with_the_key():
    with pytest.raises(ConfigError, match=r"gains\.k_d\[1\]"):
        build(PDConfig, {"gains": {"k_d": [1.2, 2.5, 1.2]}})


def test_shipped_yaml_builds_and_all_three_controllers_share_the_gains():
    from controller.dhp import DHPConfig
    from controller.mnn import MNNConfig

    configs = {name: build(cls, read_yaml(shipped(f"controllers/{name}.yaml")))
               for name, cls in (("pd", PDConfig), ("dhp", DHPConfig), ("mnn", MNNConfig))}
    assert configs["pd"] == PDConfig()
    assert configs["pd"].gains == configs["dhp"].gains == configs["mnn"].gains == TrackingGains()
