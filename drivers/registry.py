"""Driver names -> classes, imported only when asked for (python-can's interface registry).

Importing this module imports no driver and neither pyserial nor python-can.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

from controller.arm import ArmConfig
from drivers.base import Driver

#: Registry name -> "module:Class".
DRIVERS: dict[str, str] = {
    "loopback": "drivers.loopback:LoopbackDriver",
    "scorbot-serial": "drivers.serial_box:ScorbotSerialDriver",
    "daq-can": "drivers.daq_can:DaqCanDriver",
}


def driver_class(name: str) -> type[Driver]:
    """The class registered as ``name``, imported now.

    Raises:
        ValueError: ``name`` is not registered (the message lists the known names).
        ImportError: the driver's module cannot be imported.
    """
    target = DRIVERS.get(name) if isinstance(name, str) else None
    if target is None:
        raise ValueError(f"unknown driver {name!r}; known drivers: {', '.join(sorted(DRIVERS))}")
    module_name, _, class_name = target.partition(":")
    cls = getattr(importlib.import_module(module_name), class_name)
    if not (isinstance(cls, type) and issubclass(cls, Driver)):
        raise TypeError(f"{target} is not a Driver subclass")  # a programming error in DRIVERS
    return cls


def create_driver(name: str, arm: ArmConfig, options: Mapping[str, Any] | None = None,
                  clock: Callable[[], float] | None = None) -> Driver:
    """A new, not yet opened driver ``name`` for ``arm`` with its ``options`` and ``clock``.

    Raises:
        ValueError: an unknown driver name (listing the known ones) or a bad option (naming it).
    """
    return driver_class(name)(arm, options, clock)
