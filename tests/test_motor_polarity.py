"""Motor polarity (issue 11): ``arm.motors.direction`` is applied in one place
(``Driver.to_device_u``) for every driver, against simulated arms wired both ways
(``SimArmOptions.motor_direction``): a positive u always drives a joint toward a positive angle
when the configured direction matches the wiring, and the reported output is in the
controller's u again."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from support.rig_can import TOLERANT_OPTIONS as CAN_TOLERANT, TOLERANT_SIM, CanRig, unique_channel
from support.rig_loopback import LoopbackRig
from support.rig_serial import SerialRig

from config.schema import ConfigError, build
from controller.arm import ArmConfig, Motors
from drivers.base import Command
from drivers.sim_arm import SimArmOptions

#: A box on which positive duty raises the counts: the wiring is the encoder's sign.
RAISES_COUNTS = ArmConfig().encoders.direction
#: A pose well inside every limit, away from the home switches.
POSE = (0.0, 0.5, -0.9)


def _rig(kind: str, arm: ArmConfig, wiring: tuple[int, int, int], request: pytest.FixtureRequest):
    if kind == "loopback":
        return LoopbackRig(arm, {"sim": {"motor_direction": list(wiring), "initial_q_rad": list(POSE),
                                         "watchdog_timeout_s": 5.0}})
    if kind == "scorbot-serial":
        return SerialRig(arm, {"watchdog_ms": 1000},
                         sim_options=SimArmOptions(motor_direction=wiring, initial_q_rad=POSE))
    sim = dataclasses.replace(TOLERANT_SIM, motor_direction=wiring, initial_q_rad=POSE, watchdog_timeout_s=5.0)
    return CanRig(arm, unique_channel(request), CAN_TOLERANT, sim)


@pytest.mark.parametrize("kind", ["loopback", "scorbot-serial", "daq-can"])
@pytest.mark.parametrize("wiring", [(1, 1, 1), RAISES_COUNTS], ids=["positive-angle", "raises-counts"])
def test_a_matching_motor_direction_makes_positive_u_a_positive_angle(kind, wiring, request):
    arm = dataclasses.replace(ArmConfig(), motors=Motors(wiring))
    rig = _rig(kind, arm, wiring, request)
    try:
        expected_device = tuple(0.3 * w for w in wiring)
        for _ in range(200):                  # an emulator applies the frame a moment later
            rig.driver.write(Command((0.3, 0.3, 0.3), enable=True))
            if np.allclose(rig.sim.applied, expected_device, atol=2e-3):
                break
            rig.advance(0.005)
        assert np.allclose(rig.sim.applied, expected_device, atol=2e-3)     # the sign reached the device
        fb = rig.driver.read()
        assert np.allclose(fb.output, (0.3, 0.3, 0.3), atol=2e-3)             # back in the controller's u
        # The base (no gravity) turns toward a positive angle, whichever way the box is wired.
        q0 = float(rig.sim.q_true[0])
        for _ in range(30):
            rig.driver.write(Command((0.3, 0.3, 0.3), enable=True))
            rig.advance(0.01)
        assert float(rig.sim.q_true[0]) > q0 + 1e-3
    finally:
        rig.close()


def test_the_wrong_motor_direction_turns_the_joint_the_other_way():
    arm = ArmConfig()                                   # motors.direction (1, 1, 1) ...
    rig = LoopbackRig(arm, {"sim": {"motor_direction": list(RAISES_COUNTS), "initial_q_rad": list(POSE),
                                    "watchdog_timeout_s": 5.0}})   # ... on a box wired the other way
    try:
        q0 = float(rig.sim.q_true[0])
        for _ in range(30):
            rig.driver.write(Command((0.3, 0.0, 0.0), enable=True))
            rig.advance(0.01)
        assert float(rig.sim.q_true[0]) < q0 - 1e-3
    finally:
        rig.close()


@pytest.mark.parametrize("bad", [(1, 0, 1), (2, 1, 1), (True, 1, 1)])
def test_a_motor_direction_other_than_plus_or_minus_one_is_a_config_error(bad):
    with pytest.raises(ConfigError, match="motors"):
        build(ArmConfig, {"motors": {"direction": list(bad)}}, source="arm.yaml")
    with pytest.raises(ConfigError, match="motor_direction"):
        build(SimArmOptions, {"motor_direction": list(bad)}, source="sim")
