"""Round-trip time of one read() + write() cycle for each driver, as JSON on stdout.

- ``loopback``: in process on the real clock (each read integrates the time since the last one);
- ``loopback-10ms-steps``: in process on a manual clock moved 10 ms per cycle, so each read
  integrates one full control period (10 RK4 steps): the plant's share of a 100 Hz cycle;
- ``scorbot-serial``: the serial box driver over a pty to its emulator thread;
- ``daq-can``: the CAN DAQ driver over python-can's virtual bus to its emulator thread.

An emulator that cannot be started (not written yet, library missing) is reported as
``{"status": "unavailable", "reason": ...}``.  Usage: ``python bench/driver_rtt.py [--cycles N]``.
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.arm import ArmConfig  # noqa: E402
from drivers.base import Command, Driver  # noqa: E402
from drivers.loopback import LoopbackDriver  # noqa: E402

ARM = ArmConfig()
COMMAND = Command((0.05, 0.0, 0.0), enable=True)


def measure(driver: Driver, cycles: int, between: Callable[[], None] = lambda: None) -> dict[str, Any]:
    """p50/p99/max of read+write over ``cycles`` cycles after 50 warm-up cycles [us]."""
    samples = []
    for k in range(cycles + 50):
        between()
        t0 = time.perf_counter_ns()
        driver.read()
        driver.write(COMMAND)
        if k >= 50:
            samples.append(time.perf_counter_ns() - t0)
    driver.write(Command())
    samples.sort()

    def pct(p: float) -> float:
        return round(samples[min(len(samples) - 1, int(p * len(samples)))] / 1000.0, 1)

    return {"status": "ok", "cycles": cycles, "p50_us": pct(0.50), "p99_us": pct(0.99),
            "max_us": round(samples[-1] / 1000.0, 1)}


@contextmanager
def loopback_real() -> Iterator[tuple[Driver, Callable[[], None]]]:
    with LoopbackDriver(ARM) as d:
        yield d, lambda: None


@contextmanager
def loopback_stepped() -> Iterator[tuple[Driver, Callable[[], None]]]:
    t = [0.0]

    def step() -> None:
        t[0] += 0.01

    with LoopbackDriver(ARM, clock=lambda: t[0]) as d:
        yield d, step


@contextmanager
def serial_box() -> Iterator[tuple[Driver, Callable[[], None]]]:
    from drivers.emulators.serial_box import start_emulator_thread
    from drivers.serial_box import ScorbotSerialDriver

    emulator = start_emulator_thread(ARM)
    try:
        with ScorbotSerialDriver(ARM, {"port": emulator.device_path}) as d:
            yield d, lambda: None
    finally:
        emulator.stop()


@contextmanager
def daq_can() -> Iterator[tuple[Driver, Callable[[], None]]]:
    from drivers.daq_can import DaqCanDriver
    from drivers.emulators.can_daq import start_emulator_thread

    channel = f"bench-{uuid.uuid4().hex[:8]}"
    emulator = start_emulator_thread(ARM, "virtual", channel)
    try:
        with DaqCanDriver(ARM, {"interface": "virtual", "channel": channel}) as d:
            yield d, lambda: None
    finally:
        emulator.stop()


RIGS = {"loopback": loopback_real, "loopback-10ms-steps": loopback_stepped,
        "scorbot-serial": serial_box, "daq-can": daq_can}


def run(name: str, cycles: int) -> dict[str, Any]:
    try:
        with RIGS[name]() as (driver, between):
            return measure(driver, cycles, between)
    except (ImportError, AttributeError) as exc:
        return {"status": "unavailable", "reason": f"{type(exc).__name__}: {exc}"}
    except (OSError, ValueError) as exc:
        return {"status": "failed", "reason": f"{type(exc).__name__}: {exc}"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=2000, help="measured cycles per driver (>= 2000)")
    args = parser.parse_args(argv)
    if args.cycles < 2000:
        parser.error("--cycles must be at least 2000")
    result = {"benchmark": "driver_rtt", "python": platform.python_version(),
              "drivers": {name: run(name, args.cycles) for name in RIGS}}
    json.dump(result, sys.stdout, indent=2)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
