"""The firmware rig: the scorbot-serial driver talking to the real firmware ELF running in simavr
(drivers/emulators/firmware_box.py), the simulated arm on its pins in lockstep with AVR time.

``advance(seconds)`` waits for that much *AVR* time, so the contract suite's deadlines are in
device time whether the simulation runs faster or slower than the wall clock."""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from controller.arm import ArmConfig
from drivers.emulators.firmware_box import F_CPU_HZ, FirmwareBoxHandle, start_firmware_box
from drivers.serial_box import ScorbotSerialDriver
from drivers.sim_arm import SimArmOptions
from support.firmware import require_firmware
from support.rig_serial import TOLERANT_OPTIONS
from support.rigs import EmulatorRig

#: The serial rig's tolerant options with a longer reply deadline: the simulation may run at a
#: fraction of real time on a loaded machine (a request and its reply take about 1.5 ms of AVR
#: time, the pty part paces host bytes in 1 ms of AVR time).
FIRMWARE_OPTIONS: dict[str, Any] = {**TOLERANT_OPTIONS, "reply_timeout_s": 0.25}


class FirmwareRig(EmulatorRig):
    """The firmware in simavr on a fresh pty plus an open :class:`ScorbotSerialDriver` on it."""

    def __init__(self, arm: ArmConfig, driver_options: Mapping[str, Any] | None = None,
                 sim_options: SimArmOptions | None = None, open_driver: bool = True, **box_options: Any) -> None:
        require_firmware()
        self.emulator: FirmwareBoxHandle = start_firmware_box(arm, sim_options, **box_options)
        options = {**FIRMWARE_OPTIONS, **(driver_options or {}), "port": self.emulator.device_path}
        try:
            self.driver = ScorbotSerialDriver(arm, options)
            if open_driver:
                self.driver.open()
        except BaseException:
            self.emulator.stop()
            raise

    def advance(self, seconds: float) -> None:
        """Wait until ``seconds`` of AVR time have passed."""
        self.emulator.wait_cycles(int(seconds * F_CPU_HZ))


def make_rig(arm: ArmConfig, tmp_path: Path, request: pytest.FixtureRequest) -> FirmwareRig:
    """A firmware rig, its driver open (the contract suite's factory)."""
    return FirmwareRig(arm)
