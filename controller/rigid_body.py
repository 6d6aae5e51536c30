"""A rigid-body Scorbot: the plant built from link lengths and masses, not from the article's p.

The article's parameters p1..p13 are identified lumped coefficients that no set of link lengths
and masses reproduces (paper-model.md 1.3: p4/p7 would have to equal l2).  A controller tuned on
them must also work on an arm that is physically consistent, so the simulated arm can run this
plant instead (the controllers keep their H2 model: ``controller/plants.py`` selects it).

The arm is the base, link 2 (A->B, the upper arm) and link 3 (B->C, the forearm with the locked
wrist and gripper), each link a slender rod with its mass at ``com_fraction`` of its length, and
the payload a point mass at the tool C.  With the shoulder pivot A offset ``d1`` from the base axis
and the angles of paper-model.md 1.6 (q2 from the horizontal, q3 relative to link 2), Lagrange's
equations give exactly the structure of the model in controller/plant_model.py plus two terms of
M11 from the offset d1 (``Coefficients.i5``, ``.i6``):

    rho_2 = d1 + c2 cos q2,     rho_3 = d1 + l2 cos q2 + c3 cos(q2+q3),     rho_C = ... + l3 cos(q2+q3)
    i2 = m2 c2^2 + I2 + (m3 + mp) l2^2,   i3 = m3 c3^2 + I3 + mp l3^2,   i4 = (m3 c3 + mp l3) l2
    i1 = J1 + d1^2 (m2 + m3 + mp),   i5 = 2 d1 (m2 c2 + (m3 + mp) l2),   i6 = 2 d1 (m3 c3 + mp l3)
    m22x = J2, m33x = J3 (reflected drive inertias),   ga = m2 c2 + (m3 + mp) l2,   gb = m3 c3 + mp l3

(I_k = m_k l_k^2 / 12, the rod's inertia about its centre; c_k = com_fraction_k l_k.)  Units:
inertia [kg m^2], gravity [N m]; the drive turns u into joint torque with ``torque_per_u_n_m``
[N m], and the friction is the article's, in the u scale (it is the drive's own: back-EMF
damping and gearbox).  tests/test_rigid_body.py checks M, C q' and G against the kinetic and
potential energy of the links computed from their Cartesian positions (a numerical Lagrangian)
and the integrated motion against energy conservation.

Pure numerics: no I/O; the values are config (``config/drivers/loopback.yaml``, ``sim.plant``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from config.schema import spec
from controller.plant_model import GRAVITY_M_S2, P_LOAD_H2, P_NOMINAL, Coefficients

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class RigidBodyArm:
    """Lengths, masses and drive constants of the rigid-body plant (labels as paper-model.md 0.1).

    The drive constants are not in any source: they are the least-squares fit that makes this
    arm the same size as the article's H2 model over the workspace (torque_per_u from gravity on
    joints 2-3 and from M11 on joint 1, then the drive inertias from the diagonal of M;
    ``bench/plant_seeds.py --fit`` prints the fit).  What then differs from H2 is what the
    rigid-body structure forces: the coupling M23, the shape of M11 and G, the payload's inertia.
    """

    d1_m: float = spec(0.016, ge=0.0, lt=1.0, doc="[EXTERNAL] offset of the shoulder pivot A from the base axis (DH a1)")
    l2_m: float = spec(0.221, gt=0.0, lt=2.0, doc="[EXTERNAL] upper arm A->B (DH)")
    l3_m: float = spec(0.366, gt=0.0, lt=2.0, doc="[EXTERNAL] forearm plus locked wrist and gripper B->C (DH 221 + 145 mm)")
    link2_mass_kg: float = spec(2.0, gt=0.0, le=50.0, doc="[GUESS] upper arm with the wrist motors (of the 11.5 kg arm)")
    link3_mass_kg: float = spec(1.2, gt=0.0, le=50.0, doc="[GUESS] forearm, wrist and gripper")
    link2_com_fraction: float = spec(0.5, ge=0.0, le=1.0, doc="[GUESS] centre of mass of link 2 from A, fraction of l2")
    link3_com_fraction: float = spec(0.4, ge=0.0, le=1.0, doc="[GUESS] centre of mass of link 3 from B, fraction of l3")
    payload_kg: float = spec(1.0, ge=0.0, le=10.0,
                             doc="[EXTERNAL] point mass at the tool while the load is carried (the rated 1 kg)")
    drive_inertia_kg_m2: Vec3 = spec((0.030, 0.898, 0.373), ge=0.0, le=100.0,
                                     doc="[fitted] reflected inertia of each drive (joint 1: with the turning trunk)")
    torque_per_u_n_m: Vec3 = spec((7.94, 36.5, 36.5), gt=0.0, le=10000.0,
                                  doc="[fitted] joint torque of a drive command u = 1 (joints 2, 3: the same drives)")


def rigid_body_coefficients(arm: RigidBodyArm, payload_kg: float = 0.0, g_m_s2: float = GRAVITY_M_S2,
                            friction_p: tuple[float, ...] = P_NOMINAL) -> Coefficients:
    """The model terms of ``arm`` carrying ``payload_kg`` at the tool (see the module docstring).

    ``friction_p``: a 13-value parameter vector whose p8..p13 are the friction (u scale).

    Raises:
        ValueError: a negative payload or a non-finite value.
    """
    if not payload_kg >= 0.0:
        raise ValueError(f"payload_kg must be >= 0 kg, got {payload_kg!r}")
    m2, m3, mp = arm.link2_mass_kg, arm.link3_mass_kg, float(payload_kg)
    l2, l3, d1 = arm.l2_m, arm.l3_m, arm.d1_m
    c2, c3 = arm.link2_com_fraction * l2, arm.link3_com_fraction * l3
    rod2, rod3 = m2 * l2 * l2 / 12.0, m3 * l3 * l3 / 12.0
    ga = m2 * c2 + (m3 + mp) * l2
    gb = m3 * c3 + mp * l3
    j1, j2, j3 = arm.drive_inertia_kg_m2
    return Coefficients.build(
        i1=j1 + d1 * d1 * (m2 + m3 + mp),
        i2=m2 * c2 * c2 + rod2 + (m3 + mp) * l2 * l2,
        i3=m3 * c3 * c3 + rod3 + mp * l3 * l3,
        i4=gb * l2,
        m22x=j2, m33x=j3, gga=g_m_s2 * ga, ggb=g_m_s2 * gb,
        visc=(friction_p[7], friction_p[8], friction_p[9]), coul=(friction_p[10], friction_p[11], friction_p[12]),
        i5=2.0 * d1 * ga, i6=2.0 * d1 * gb, gain=arm.torque_per_u_n_m)


@dataclass(frozen=True)
class RigidBodyPlant:
    """The rigid-body arm with or without its payload, as a plant for controller/plant_model.py's
    functions (``coefficients`` and the cached ``coefficient_array``)."""

    arm: RigidBodyArm = field(default_factory=RigidBodyArm)
    loaded: bool = False

    @property
    def coefficients(self) -> Coefficients:
        c = self.__dict__.get("_coeffs")
        if c is None:
            # Carrying the load, the drives' friction rises as in the article's load set (1.4).
            c = (rigid_body_coefficients(self.arm, self.arm.payload_kg, friction_p=P_LOAD_H2) if self.loaded
                 else rigid_body_coefficients(self.arm))
            object.__setattr__(self, "_coeffs", c)
        return c

    @property
    def coefficient_array(self) -> np.ndarray:
        a = self.__dict__.get("_coeff_array")
        if a is None:
            a = self.coefficients.coefficient_array
            object.__setattr__(self, "_coeff_array", a)
        return a
