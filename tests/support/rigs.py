"""Rigs: one driver over one simulated arm, the seam of the driver contract suite.

A rig bundles a driver (already open) with the :class:`~drivers.sim_arm.SimArm` behind it, so a
test can command through the driver and check the truth, or inject a fault and check what the
driver reports.  ``advance(seconds)`` lets device time pass: the loopback rig moves its manual
clock; an emulator rig waits real time while the emulator thread runs.  Tests therefore poll
(:func:`poll`) instead of assuming that an effect is visible after a fixed time.

Each driver has a module ``support.rig_<name>`` with a factory
``make_rig(arm, tmp_path, request) -> Rig``; :data:`RIGS` maps the registry name to it.  A module
that does not exist yet (its driver is still being written) is left out of :func:`available_rigs`,
so the suite runs every driver that exists.
"""
from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import pytest

from controller.arm import ArmConfig
from drivers.base import Driver, Feedback
from drivers.sim_arm import SimArm


class Rig(Protocol):
    """A driver (open) and the simulated arm it talks to."""

    driver: Driver
    sim: SimArm

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` of device time pass (a manual clock, or a real wait)."""

    def close(self) -> None:
        """Close the driver and stop anything the rig started (threads, ptys, buses).  Idempotent."""


RigFactory = Callable[[ArmConfig, Path, pytest.FixtureRequest], Rig]


class EmulatorRig:
    """The part the emulator rigs share: a driver talking to an emulator thread that runs the
    simulated arm on the monotonic clock.  Subclasses set ``emulator`` (a handle with ``.sim``
    and an idempotent ``.stop()``) and ``driver``."""

    emulator: Any
    driver: Driver

    @property
    def sim(self) -> SimArm:
        return self.emulator.sim

    def advance(self, seconds: float) -> None:
        """Wait real time: the emulator thread runs the arm on the monotonic clock."""
        time.sleep(seconds)

    def close(self) -> None:
        """Close the driver, then stop the emulator (joins its thread, frees the pty or bus).  Idempotent."""
        try:
            self.driver.close()
        finally:
            self.emulator.stop()

#: Rig name -> module holding ``make_rig``.  A rig's name is its driver's registry name, plus
#: "@where" when the driver talks to something other than its emulator.
RIGS: dict[str, str] = {
    "loopback": "support.rig_loopback",
    "scorbot-serial": "support.rig_serial",
    "daq-can": "support.rig_can",
    "scorbot-serial@firmware": "support.rig_firmware",   # the real firmware in simavr
}
#: Marks of the rigs that need more than Python (their tests skip with one reason when absent).
RIG_MARKS: dict[str, tuple[pytest.MarkDecorator, ...]] = {
    "scorbot-serial@firmware": (pytest.mark.firmware,),
}


def driver_name(rig: str) -> str:
    """The registry name of the driver a rig runs."""
    return rig.partition("@")[0]


def rig_params() -> list:
    """The available rigs as pytest params, each with its marks."""
    return [pytest.param(name, marks=RIG_MARKS.get(name, ())) for name in available_rigs()]


def rig_factory(name: str) -> RigFactory | None:
    """The factory of the rig ``name``, or None while its module does not exist yet."""
    module_name = RIGS[name]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            return None
        raise
    return module.make_rig


def available_rigs() -> list[str]:
    """Names of the rigs whose module exists."""
    return [name for name in RIGS if rig_factory(name) is not None]


def poll(rig: Rig, predicate: Callable[[Feedback], Any], *, deadline_s: float = 2.0,
         step_s: float = 0.01) -> Feedback:
    """Read until ``predicate(feedback)`` holds, advancing ``step_s`` between reads.

    Raises:
        AssertionError: not within ``deadline_s`` of device time (the last feedback is shown).
    """
    waited = 0.0
    fb = rig.driver.read()
    while not predicate(fb):
        if waited >= deadline_s:
            raise AssertionError(f"condition not met within {deadline_s} s; last feedback: {fb}")
        rig.advance(step_s)
        waited += step_s
        fb = rig.driver.read()
    return fb
