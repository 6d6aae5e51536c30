"""The CAN rig: the daq-can driver talking to the DAQ node emulator over python-can's in-process
virtual bus, on a channel of its own (buses on one channel share traffic)."""
from __future__ import annotations

import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from controller.arm import ArmConfig
from drivers.daq_can import DaqCanDriver
from drivers.emulators.can_daq import EmulatorHandle, start_emulator_thread
from drivers.sim_arm import SimArmOptions
from support.rigs import EmulatorRig


def unique_channel(request: pytest.FixtureRequest | None = None) -> str:
    """A virtual channel name no other test uses (the test id keeps bus traces readable)."""
    name = request.node.name if request is not None else "can"
    return f"{name}-{uuid.uuid4().hex[:10]}"


class CanRig(EmulatorRig):
    """An emulator thread plus an open :class:`DaqCanDriver` on the same virtual channel.

    Args:
        arm: the arm for both sides.
        channel: the virtual channel (unique per test).
        driver_options: overrides of the driver's options (interface and channel are set here).
        sim_options: the simulated arm's options.
        node_id: the DAQ's node id (driver and emulator).
    """

    def __init__(self, arm: ArmConfig, channel: str, driver_options: Mapping[str, Any] | None = None,
                 sim_options: SimArmOptions | None = None, node_id: int = 1) -> None:
        self.emulator: EmulatorHandle = start_emulator_thread(arm, "virtual", channel, node_id, sim_options)
        options = {"interface": "virtual", "channel": channel, "node_id": node_id, **(driver_options or {})}
        self.driver = DaqCanDriver(arm, options)
        try:
            self.driver.open()
        except BaseException:
            self.emulator.stop()
            raise


#: Driver options that tolerate a loaded test machine (the virtual bus round trip has a p99 of
#: about 1.3 ms on an idle one, but shared CI cores can stall a thread for tens of ms).
TOLERANT_OPTIONS = {"sync_reply_timeout_s": 0.05}

#: The same for the simulated arm: a 0.2 s watchdog instead of the protocol's 50 ms, so a stalled
#: test thread does not trip it between two cycles (tests of the watchdog itself poll for it).
TOLERANT_SIM = SimArmOptions(watchdog_timeout_s=0.2)


def make_rig(arm: ArmConfig, tmp_path: Path, request: pytest.FixtureRequest) -> CanRig:
    """A CAN rig, its driver open (the contract suite's factory), with the tolerant options."""
    return CanRig(arm, unique_channel(request), TOLERANT_OPTIONS, TOLERANT_SIM)
