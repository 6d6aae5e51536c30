"""The serial rig: the scorbot-serial driver talking to the serial box emulator over a real pty
(the emulator serves the pty master in a thread; the driver opens the slave with pyserial)."""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from controller.arm import ArmConfig
from drivers.emulators.serial_box import EmulatorHandle, start_emulator_thread
from drivers.serial_box import ScorbotSerialDriver
from drivers.sim_arm import SimArmOptions
from support.rigs import EmulatorRig

#: Driver options that tolerate a loaded, shared test machine: a 50 ms reply deadline instead of
#: 3 ms (a stalled emulator thread is not a lost reply), a 200 ms box watchdog instead of 50 ms
#: (sent with SET_WATCHDOG at open, so the real path is exercised), and the full duty range so
#: that u maps 1:1 onto the simulated arm.
TOLERANT_OPTIONS: dict[str, Any] = {"reply_timeout_s": 0.05, "watchdog_ms": 200, "duty_limit_permille": 1000}


class SerialRig(EmulatorRig):
    """An emulator thread on a fresh pty plus an open :class:`ScorbotSerialDriver` on it.

    Args:
        arm: the arm for both sides.
        driver_options: overrides of :data:`TOLERANT_OPTIONS` (the port is set here).
        sim_options: the simulated arm's options.
        open_driver: False leaves the driver closed (tests of ``open`` itself).
        **emulator_options: ``BoxEmulatorOptions`` keys (protocol, firmware, duty_permille_per_u, ...).
    """

    def __init__(self, arm: ArmConfig, driver_options: Mapping[str, Any] | None = None,
                 sim_options: SimArmOptions | None = None, open_driver: bool = True,
                 **emulator_options: Any) -> None:
        self.emulator: EmulatorHandle = start_emulator_thread(arm, sim_options, **emulator_options)
        options = {**TOLERANT_OPTIONS, **(driver_options or {}), "port": self.emulator.device_path}
        try:
            self.driver = ScorbotSerialDriver(arm, options)
            if open_driver:
                self.driver.open()
        except BaseException:
            self.emulator.stop()
            raise


def make_rig(arm: ArmConfig, tmp_path: Path, request: pytest.FixtureRequest) -> SerialRig:
    """A serial rig, its driver open (the contract suite's factory), with the tolerant options."""
    return SerialRig(arm)
