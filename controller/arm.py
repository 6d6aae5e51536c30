"""The arm's static description: geometry, joint limits, encoders and homing switches.

Plain frozen data, shared by the kinematics, the trajectory validation, the drivers (counts and
directions) and the daemon (limits, homing).  Loaded from ``config/arm/*.yaml`` by
``config.schema.build(ArmConfig, ...)``; the defaults here are the Scorbot-ER 4pc values of
``shared/design/scorbot-hardware.md`` and paper-model.md section 1.6.

Joint order everywhere: 1 base, 2 shoulder, 3 elbow (index 0, 1, 2 in arrays).  Angles follow the
paper model: q2 from the horizontal, q3 relative to link 2, elbow-up means q3 < 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from config.schema import spec

Vec3 = tuple[float, float, float]

_DEG = math.pi / 180.0


@dataclass(frozen=True)
class Geometry:
    """Link dimensions of point C's kinematic chain [m] (paper-model.md 1.6, EXTERNAL)."""

    l1_m: float = spec(0.349, gt=0.0, lt=2.0, doc="height of the shoulder pivot A above the base origin O")
    d1_m: float = spec(0.016, ge=0.0, lt=1.0, doc="horizontal offset of A from the base axis")
    l2_m: float = spec(0.221, gt=0.0, lt=2.0, doc="upper arm A->B")
    l3_m: float = spec(0.366, gt=0.0, lt=2.0, doc="forearm plus locked wrist and gripper B->C")


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits used by trajectory validation and the daemon's limit chain."""

    q_min_rad: Vec3 = spec((-2.60, -0.55, -2.20), doc="soft lower position limit (a few degrees inside the manual span)")
    q_max_rad: Vec3 = spec((2.60, 2.20, 2.20), doc="soft upper position limit")
    hard_min_rad: Vec3 = spec((-155 * _DEG, -35 * _DEG, -130 * _DEG), doc="mechanical end stop (manual span)")
    hard_max_rad: Vec3 = spec((155 * _DEG, 130 * _DEG, 130 * _DEG), doc="mechanical end stop (manual span)")
    v_max_rad_s: Vec3 = spec((1.0, 1.0, 1.0), gt=0.0, doc="joint speed limit")
    a_max_rad_s2: Vec3 = spec((3.0, 3.0, 3.0), gt=0.0, doc="joint acceleration limit (trajectory validation, braking)")
    u_max: Vec3 = spec((1.0, 1.0, 1.0), gt=0.0, le=1.0, doc="saturation of the normalised drive command u [-]")
    singular_margin_rad: float = spec(0.05, ge=0.0, lt=1.0,
                                      doc="minimum |sin q3| margin and wrist radius margin/l2 kept from singular poses")

    def __post_init__(self) -> None:
        for j in range(3):
            if not (self.hard_min_rad[j] <= self.q_min_rad[j] < self.q_max_rad[j] <= self.hard_max_rad[j]):
                raise ValueError(f"joint {j + 1}: need hard_min <= q_min < q_max <= hard_max")


@dataclass(frozen=True)
class Encoders:
    """Incremental encoders: counts per joint radian and the sign between counts and the paper's angle."""

    counts_per_rad: Vec3 = spec((141.89 / _DEG, 113.51 / _DEG, 113.51 / _DEG), gt=0.0,
                                doc="x4-decoded counts per joint radian (Intelitek ER-4u parameters; measure on a 4pc)")
    direction: tuple[int, int, int] = spec((-1, -1, 1), doc="+1 or -1: sign of counts for a positive joint angle")

    def __post_init__(self) -> None:
        if any(d not in (-1, 1) for d in self.direction):
            raise ValueError("encoders.direction entries must be +1 or -1")


@dataclass(frozen=True)
class Motors:
    """Motor polarity: which way a positive device output turns each joint.

    The serial box and the CAN DAQ apply no sign (docs/protocol-serial.md, docs/protocol-can.md):
    a positive duty or DAC voltage puts the positive side on the motor's + terminal, and which
    way that turns the joint is the arm's wiring.  ``direction[j]`` is +1 when a positive device
    output drives joint j toward a positive angle (the paper's frame), -1 when it drives it toward
    a negative one.  Every driver applies it in one place (``drivers.base.Driver.to_device_u``);
    ``scorbotctl commission`` measures it and ``--write`` records it in the deployment file.
    """

    direction: tuple[int, int, int] = spec((1, 1, 1), doc="+1 or -1: sign of the joint motion for a positive "
                                                         "device output (duty, DAC voltage)")

    def __post_init__(self) -> None:
        if any(isinstance(d, bool) or d not in (-1, 1) for d in self.direction):
            raise ValueError("motors.direction entries must be +1 or -1")


@dataclass(frozen=True)
class Homing:
    """Home microswitches and the homing procedure (scorbot-hardware.md section 4)."""

    order: tuple[int, ...] = spec((2, 3, 1), doc="joints (1-based) in homing order; the manual homes shoulder, elbow, base")
    switch_edge_rad: Vec3 = spec((0.0, 1.0, -1.2),
                                 doc="joint angle of the switch edge that defines home, in the paper's angles")
    switch_width_rad: Vec3 = spec((0.03, 0.03, 0.03), gt=0.0, lt=0.5,
                                  doc="angular width over which the switch stays closed")
    search_direction: tuple[int, int, int] = spec((1, 1, -1), doc="+1/-1: direction of the search move onto the switch")
    search_speed_rad_s: Vec3 = spec((0.15, 0.15, 0.15), gt=0.0, le=1.0, doc="speed of the search move")
    backoff_speed_rad_s: Vec3 = spec((0.02, 0.02, 0.02), gt=0.0, le=0.5, doc="speed while backing off the switch")
    max_search_rad: Vec3 = spec((5.5, 2.8, 4.4), gt=0.0, doc="search travel after which homing fails")
    timeout_s: float = spec(90.0, gt=0.0, doc="time limit for one joint's search and back-off")
    ready_pose_rad: Vec3 = spec((0.0, 0.4, -0.9), doc="pose moved to after homing (the scenario's start S)")

    def __post_init__(self) -> None:
        if sorted(self.order) != sorted(set(self.order)) or not set(self.order) <= {1, 2, 3} or not self.order:
            raise ValueError("homing.order must list distinct joints from 1, 2, 3")
        if any(d not in (-1, 1) for d in self.search_direction):
            raise ValueError("homing.search_direction entries must be +1 or -1")


@dataclass(frozen=True)
class ArmConfig:
    """Everything static about the arm.  ``plant_variant`` selects the M/G reconstruction (H2 default)."""

    name: str = "scorbot-er4pc"
    plant_variant: Literal["H2", "H1"] = "H2"
    geometry: Geometry = field(default_factory=Geometry)
    limits: JointLimits = field(default_factory=JointLimits)
    encoders: Encoders = field(default_factory=Encoders)
    motors: Motors = field(default_factory=Motors)
    homing: Homing = field(default_factory=Homing)
