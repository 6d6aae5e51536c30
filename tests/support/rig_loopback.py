"""The loopback rig: the loopback driver on a manual clock (deterministic, no threads)."""
from __future__ import annotations

from pathlib import Path

import pytest

from controller.arm import ArmConfig
from drivers.loopback import LoopbackDriver
from drivers.sim_arm import SimArm


class ManualClock:
    """A clock that moves only when told to [s]."""

    def __init__(self, t0_s: float = 100.0) -> None:
        self.t_s = t0_s

    def __call__(self) -> float:
        return self.t_s


class LoopbackRig:
    def __init__(self, arm: ArmConfig, options: dict | None = None) -> None:
        self.clock = ManualClock()
        self.driver = LoopbackDriver(arm, options, clock=self.clock)
        self.driver.open()

    @property
    def sim(self) -> SimArm:
        return self.driver.sim

    def advance(self, seconds: float) -> None:
        self.clock.t_s += seconds

    def close(self) -> None:
        self.driver.close()


def make_rig(arm: ArmConfig, tmp_path: Path, request: pytest.FixtureRequest) -> LoopbackRig:
    """A loopback rig with the default options, its driver open."""
    return LoopbackRig(arm)
