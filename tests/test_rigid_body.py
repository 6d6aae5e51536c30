"""The rigid-body plant (controller/rigid_body.py) against an independent computation, and the
selection of the simulated arm's plant (controller/plants.py, drivers/sim_arm.py).

The independent model is a set of point masses in Cartesian space: each link a uniform rod of
its length centred at its centre of mass, represented by two-point Gauss-Legendre quadrature
(exact here: a point's velocity is linear along the rod, so |v|^2 is quadratic), the payload a
point at the tool, and each drive's reflected inertia on its own joint.  Its kinetic energy gives
M (Jacobians by central differences of the point positions), C q' follows from Lagrange's
equations by differences of that M, and G from differences of the potential energy: nothing of
the closed-form coefficients is used.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from config.schema import ConfigError, build
from controller import plant_model as pm
from controller.arm import ArmConfig
from controller.plants import FOREIGN_PLANTS, PLANT_NAMES, PlantOptions, plant_pair
from controller.rigid_body import RigidBodyArm, RigidBodyPlant, rigid_body_coefficients
from drivers.sim_arm import SimArm, SimArmOptions

G = 9.81
ARM = RigidBodyArm()
NO_FRICTION = (0.0,) * 13

angles = st.floats(-2.5, 2.5, allow_nan=False)
vels = st.floats(-2.0, 2.0, allow_nan=False)
payloads = st.sampled_from([0.0, 0.4, 1.0])


def point_masses(arm: RigidBodyArm, payload_kg: float, q: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """(mass [kg], position [m]) of the quadrature points and the payload at pose q."""
    q1, q2, q3 = q                            # complex for the complex-step Jacobian below
    radial = np.array([np.cos(q1), np.sin(q1), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    a = arm.d1_m * radial + 0.349 * up                      # A (its height does not matter)
    u2 = np.cos(q2) * radial + np.sin(q2) * up
    u3 = np.cos(q2 + q3) * radial + np.sin(q2 + q3) * up
    b = a + arm.l2_m * u2
    gauss = (-1.0 / (2.0 * math.sqrt(3.0)), 1.0 / (2.0 * math.sqrt(3.0)))
    pts = []
    for mass, length, com, start, u in ((arm.link2_mass_kg, arm.l2_m, arm.link2_com_fraction, a, u2),
                                        (arm.link3_mass_kg, arm.l3_m, arm.link3_com_fraction, b, u3)):
        for x in gauss:
            pts.append((mass / 2.0, start + (com * length + x * length) * u))
    pts.append((payload_kg, b + arm.l3_m * u3))
    return pts


def jacobians(arm: RigidBodyArm, payload_kg: float, q: np.ndarray, eps: float = 1e-30) -> list[tuple[float, np.ndarray]]:
    """(mass, 3x3 Jacobian d position / d q) per point, by the complex step Im p(q + i eps) / eps
    (exact to rounding, so the differences of M below are not swamped by noise)."""
    out = []
    base = point_masses(arm, payload_kg, q)
    cols = []
    for i in range(3):
        dq = np.zeros(3, dtype=complex)
        dq[i] = 1j * eps
        plus = point_masses(arm, payload_kg, q + dq)
        cols.append([p[1].imag / eps for p in plus])
    for k, (mass, _) in enumerate(base):
        out.append((mass, np.column_stack([cols[i][k] for i in range(3)])))
    return out


def mass_matrix_independent(arm: RigidBodyArm, payload_kg: float, q: np.ndarray) -> np.ndarray:
    m = np.diag(np.array(arm.drive_inertia_kg_m2, dtype=float))
    for mass, jac in jacobians(arm, payload_kg, np.asarray(q, float)):
        m += mass * jac.T @ jac
    return m


def potential_independent(arm: RigidBodyArm, payload_kg: float, q: np.ndarray) -> float:
    return float(sum(mass * G * pos[2] for mass, pos in point_masses(arm, payload_kg, np.asarray(q, float))))


def lagrange_bias_independent(arm: RigidBodyArm, payload_kg: float, q: np.ndarray, qd: np.ndarray,
                              eps: float = 1e-5) -> np.ndarray:
    """C(q, q') q' + G(q) = M' q' - 1/2 d/dq (q'^T M q') + dP/dq, all by differences."""
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    mdot = (mass_matrix_independent(arm, payload_kg, q + eps * qd)
            - mass_matrix_independent(arm, payload_kg, q - eps * qd)) / (2 * eps)
    grad_t, grad_p = np.zeros(3), np.zeros(3)
    for i in range(3):
        dq = np.zeros(3)
        dq[i] = eps
        mp, mm = mass_matrix_independent(arm, payload_kg, q + dq), mass_matrix_independent(arm, payload_kg, q - dq)
        grad_t[i] = 0.5 * qd @ (mp - mm) @ qd / (2 * eps)
        grad_p[i] = (potential_independent(arm, payload_kg, q + dq)
                     - potential_independent(arm, payload_kg, q - dq)) / (2 * eps)
    return mdot @ qd - grad_t + grad_p


@settings(max_examples=60, deadline=None)
@given(st.tuples(angles, angles, angles), payloads)
def test_mass_matrix_equals_the_kinetic_energy_of_the_links(q, payload):
    c = rigid_body_coefficients(ARM, payload)
    m = pm.mass_matrix(c, q)
    np.testing.assert_allclose(m, mass_matrix_independent(ARM, payload, np.array(q)), rtol=0, atol=1e-8)
    assert np.linalg.eigvalsh(m).min() > 0.0


@settings(max_examples=40, deadline=None)
@given(st.tuples(angles, angles, angles), st.tuples(vels, vels, vels), payloads)
def test_forward_dynamics_satisfy_lagranges_equations(q, qd, payload):
    """With no friction and no drive, M q'' + C q' + G = 0 (the torques of the independent model)."""
    c = rigid_body_coefficients(ARM, payload, friction_p=NO_FRICTION)
    qdd = pm.forward_dynamics(c, q, qd, (0.0, 0.0, 0.0))
    m = mass_matrix_independent(ARM, payload, np.array(q))
    residual = m @ qdd + lagrange_bias_independent(ARM, payload, np.array(q), np.array(qd))
    assert np.abs(residual).max() < 1e-7 * (1.0 + np.abs(m @ qdd).max())


def test_drive_gain_scales_the_command_into_joint_torque():
    """Holding still takes u = G(q) / torque_per_u per joint."""
    c = rigid_body_coefficients(ARM, 0.0)
    q = (0.3, 0.4, -0.9)
    u = pm.gravity(c, q) / np.array(ARM.torque_per_u_n_m)
    np.testing.assert_allclose(pm.forward_dynamics(c, q, (0.0, 0.0, 0.0), u), 0.0, atol=1e-12)


def test_energy_is_conserved_without_friction_and_drive():
    c = rigid_body_coefficients(ARM, 1.0, friction_p=NO_FRICTION)
    q, qd = np.array([0.2, 0.6, -1.1]), np.array([0.8, -0.5, 1.2])

    def energy(q, qd):
        return pm.kinetic_energy(c, q, qd) + pm.potential_energy(c, q)

    e0 = energy(q, qd)
    for _ in range(100):                      # 1 s in 1 ms RK4 steps
        q, qd = pm.rk4_step(c, q, qd, (0.0, 0.0, 0.0), 0.01, substeps=10)
    assert abs(energy(q, qd) - e0) < 1e-8 * (1.0 + abs(e0))
    assert pm.potential_energy(c, (0.0, 0.0, 0.0)) == 0.0    # zero with the links horizontal


def test_offset_terms_vanish_for_the_article_model():
    """H2/H1 have no shoulder offset and a unit gain: the kernels' extra terms are exactly off."""
    for variant in ("H2", "H1"):
        c = pm.nominal_params(variant).coefficients
        assert (c.i5, c.i6, c.gain) == (0.0, 0.0, (1.0, 1.0, 1.0))


def test_the_rigid_body_plant_differs_from_the_model():
    """The foreign plant must be foreign: the coupling M23 and the load's gravity differ from H2."""
    model = pm.nominal_params()
    rb = RigidBodyPlant(ARM)
    gain = np.array(ARM.torque_per_u_n_m)
    q = (0.0, 0.4, -0.9)
    m_u = gain[:, None] ** -1 * pm.mass_matrix(rb, q)          # in the u scale
    m_h2 = pm.mass_matrix(model, q)
    assert abs(m_u[1, 2] - m_h2[1, 2]) > 0.5 * abs(m_h2[1, 2])
    assert abs(m_u[1, 1] - m_h2[1, 1]) < 0.3 * m_h2[1, 1]        # but of the same size
    loaded = RigidBodyPlant(ARM, True)
    assert pm.gravity(loaded, q)[1] > 1.3 * pm.gravity(rb, q)[1]


def test_plant_pair_by_name():
    for name in PLANT_NAMES:
        plant, load = plant_pair(PlantOptions(name=name))   # type: ignore[arg-type]
        assert plant.coefficient_array.shape == load.coefficient_array.shape == (pm.N_COEFFICIENTS,)
        assert not np.array_equal(plant.coefficient_array, load.coefficient_array)
    nominal, _ = plant_pair(PlantOptions())
    assert nominal == pm.nominal_params("H2")
    assert plant_pair(PlantOptions(name="h1"))[0] == pm.nominal_params("H1")
    assert set(FOREIGN_PLANTS) == set(PLANT_NAMES) - {"nominal"}


def test_the_simulated_arm_takes_its_plant_from_its_options():
    opts = build(SimArmOptions, {"plant": {"name": "rigid-body", "rigid_body": {"payload_kg": 0.5}}})
    sim = SimArm(ArmConfig(), opts)
    assert isinstance(sim.params, RigidBodyPlant) and not sim.params.loaded
    sim.set_payload(True)
    assert sim.params.loaded and sim.params.arm.payload_kg == 0.5
    assert SimArm(ArmConfig()).params == pm.nominal_params("H2")


@pytest.mark.parametrize("data, key", [({"plant": {"name": "H3"}}, "plant.name"),
                                       ({"plant": {"rigid_body": {"payload_kg": -1.0}}}, "plant.rigid_body.payload_kg"),
                                       ({"plant": {"rigid_body": {"masses": 1}}}, "plant.rigid_body.masses")])
def test_bad_plant_options_are_named(data, key):
    with pytest.raises(ConfigError) as info:
        build(SimArmOptions, data, source="loopback.yaml")
    assert info.value.key == key


def test_a_rigid_body_arm_at_rest_under_its_gravity_command_stays_put():
    """Through the simulated arm's own integration (end stops, zero-order hold)."""
    opts = SimArmOptions(initial_q_rad=(0.0, 0.4, -0.9), absolute_encoders=True,
                         plant=PlantOptions(name="rigid-body"))
    sim = SimArm(ArmConfig(), opts)
    u = pm.gravity(sim.params, (0.0, 0.4, -0.9)) / np.array(ARM.torque_per_u_n_m)
    assert sim.set_enabled(True)
    for k in range(1, 21):
        sim.command(tuple(u))
        sim.advance_to(0.01 * k)
    np.testing.assert_allclose(sim.q_true, (0.0, 0.4, -0.9), atol=1e-9)
