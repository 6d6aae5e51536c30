"""Driver timeouts per minute over a pty soak, at the old and the new deadlines, in one run (JSON).

The serial box driver talks to its emulator over a pty at the loop's 100 Hz (read + an idle
write per cycle, as the daemon does while DISABLED).  Two settings, measured in the same run
in alternating blocks so that both see the same host load:

- ``old``: the shipped settings before issue 11: a fixed 3 ms reply deadline, and the first call
  that fails (3 misses in a row) latches driver_timeout;
- ``new``: the deadline derived from the period (``drivers.base.REPLY_DEADLINE_FRACTION`` of
  10 ms), and driver_timeout only once no reply came for ``safety.driver_miss_span_s`` (30 ms).

Per setting, per minute: ``misses`` (replies not there by the deadline, each retried),
``failed_calls`` (three misses in a row: DriverTimeout raised), ``latched_faults`` (what the
daemon would latch: old, every failed call; new, a failed call more than the miss span after
the last good reply).  Usage: ``python bench/driver_soak.py [--seconds 60] [--block 5]``
(seconds per setting; the run takes twice that).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controller.arm import ArmConfig  # noqa: E402
from daemon.safety import SafetyConfig  # noqa: E402
from drivers.base import Command, DriverTimeout  # noqa: E402
from drivers.emulators.serial_box import start_emulator_thread  # noqa: E402
from drivers.serial_box import ScorbotSerialDriver  # noqa: E402

PERIOD_S = 0.01
#: name -> (driver options, miss span [s]; 0: every failed call latches)
SETTINGS: dict[str, tuple[dict[str, Any], float]] = {
    "old": ({"reply_timeout_s": 0.003}, 0.0),
    "new": ({}, SafetyConfig().driver_miss_span_s),
}


class Soak:
    """One setting's driver on its own emulator, and its counts."""

    def __init__(self, name: str, options: dict[str, Any], span_s: float) -> None:
        self.name, self.span_s = name, span_s
        self.box = start_emulator_thread(ArmConfig())
        self.driver = ScorbotSerialDriver(ArmConfig(), {**options, "port": self.box.device_path, "watchdog_ms": 1000})
        self.driver.set_cycle_period(PERIOD_S)
        self.driver.open()
        self.failed_calls = self.latched = 0
        self.seconds = 0.0
        self._last_good = time.monotonic()

    def run(self, seconds: float) -> None:
        """Cycles at PERIOD_S for ``seconds`` of wall time."""
        start = time.monotonic()
        next_t = start
        while True:
            now = time.monotonic()
            if now - start >= seconds:
                break
            for call in (self.driver.read, lambda: self.driver.write(Command())):
                try:
                    call()
                    self._last_good = time.monotonic()
                except DriverTimeout:
                    self.failed_calls += 1
                    if time.monotonic() - self._last_good >= self.span_s:
                        self.latched += 1
                        self._last_good = time.monotonic()   # a reset would follow: count it once
            next_t += PERIOD_S
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()
        self.seconds += time.monotonic() - start

    def result(self) -> dict[str, Any]:
        per_min = 60.0 / self.seconds if self.seconds else 0.0
        return {"reply_timeout_s": self.driver.reply_timeout_s, "miss_span_s": self.span_s,
                "seconds": round(self.seconds, 1),
                "misses_per_min": round(self.driver.stats.timeouts * per_min, 1),
                "failed_calls_per_min": round(self.failed_calls * per_min, 1),
                "latched_faults_per_min": round(self.latched * per_min, 1),
                "resyncs": self.driver.stats.extra.get("resyncs", 0)}

    def close(self) -> None:
        try:
            self.driver.close()
        finally:
            self.box.stop()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=60.0, help="soak time per setting [s]")
    p.add_argument("--block", type=float, default=5.0, help="alternate the settings every this many seconds")
    args = p.parse_args()
    soaks = [Soak(name, options, span) for name, (options, span) in SETTINGS.items()]
    try:
        done = 0.0
        while done < args.seconds:
            block = min(args.block, args.seconds - done)
            for s in soaks:
                s.run(block)
            done += block
        results = {s.name: s.result() for s in soaks}
    finally:
        for s in soaks:
            s.close()
    old, new = results["old"]["latched_faults_per_min"], results["new"]["latched_faults_per_min"]
    print(json.dumps({"bench": "driver_soak", "python": platform.python_version(), "period_s": PERIOD_S,
                      "seconds_per_setting": args.seconds, "settings": results,
                      "latched_old_over_new": round(old / new, 2) if new else None}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
