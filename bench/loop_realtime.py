"""The control loop at 1 kHz on the real clock with the DHP controller on loopback, beside a bare
Python sleep loop measured in the same run.  Prints one JSON object.

    .venv/bin/python bench/loop_realtime.py [--seconds 10] [--period-ms 1] [--controller dhp]
                                            [--spin-us 200] [--scheduler both] [--timer-slack-ns 1000]

The loop runs a trajectory (the article's paper.yaml, approach included) with the chosen
controller; the statistics cover every cycle: deadline misses (and their rate), wake-up lateness
and execution time p50 / p99 / max.  The bare loop sleeps to the same absolute deadlines with
``time.sleep`` and does nothing else: the floor the machine and Python impose.  Then both again
with the sleep-then-spin wait (``RealClock(spin_s=...)``, ``loop.spin_wait_s``): sleep until
``spin_s`` before the deadline, busy-wait the rest.

Each of these four runs under each scheduler asked for (``--scheduler``): ``default`` (the
kernel's normal policy, as a developer's loopback daemon runs) and ``fifo`` (SCHED_FIFO 70, as the
real-arm deployments ask with ``loop.realtime_priority``; skipped with a note where it is not
granted).  Every run has the loop's timer slack (``loop.timer_slack_ns``) and the bare loop the
same.  Per scheduler, ``miss_rate_pp_over_bare`` and ``spin_miss_rate_pp_over_bare``: the control
loop's miss rate minus the bare sleep loop's [percentage points], the target being <= 0.2.  The
top level repeats the default scheduler's figures under their former keys.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from config.files import read_yaml, shipped  # noqa: E402
from controller.arm import ArmConfig  # noqa: E402
from controller.factory import CONTROLLER_NAMES, ControllersConfig  # noqa: E402
from controller.trajectory import from_mapping  # noqa: E402
from daemon.clock import RealClock  # noqa: E402
from daemon.loop import ControlLoop, LoopConfig  # noqa: E402
from daemon.operator import OperatorRequest  # noqa: E402
from daemon.realtime import apply_realtime, timer_slack_ns  # noqa: E402
from daemon.safety import SafetyConfig  # noqa: E402
from drivers.loopback import LoopbackDriver, LoopbackOptions  # noqa: E402
from drivers.sim_arm import SimArmOptions  # noqa: E402

#: The real-arm deployments' loop priority (config/service/scorbot-serial.yaml, daq-can.yaml).
FIFO_PRIORITY = 70


def _stats(lateness: np.ndarray, misses: int, cycles: int, exec_s: np.ndarray | None = None) -> dict:
    out = {"cycles": cycles, "missed_deadlines": misses, "miss_rate": misses / max(1, cycles + misses),
           "lateness_p50_us": float(np.percentile(lateness, 50) * 1e6),
           "lateness_p99_us": float(np.percentile(lateness, 99) * 1e6),
           "lateness_max_us": float(lateness.max() * 1e6)}
    if exec_s is not None:
        out.update({"exec_p50_us": float(np.percentile(exec_s, 50) * 1e6),
                    "exec_p99_us": float(np.percentile(exec_s, 99) * 1e6),
                    "exec_max_us": float(exec_s.max() * 1e6)})
    return out


def bare_sleep_loop(period_s: float, seconds: float, spin_s: float = 0.0) -> dict:
    """Absolute deadlines with time.sleep (then a spin of ``spin_s``) and nothing else."""
    clock = RealClock(period_s, spin_s=spin_s)
    n = int(seconds / period_s)
    lateness = np.zeros(n)
    misses = 0
    for i in range(n):
        tick = clock.wait_next()
        lateness[i] = tick.lateness_s
        misses += tick.missed
    return _stats(lateness, misses, n)


def control_loop(period_s: float, seconds: float, controller: str, spin_s: float = 0.0,
                 priority: int | None = None, slack_ns: int | None = None) -> dict:
    arm = ArmConfig()
    traj = from_mapping(read_yaml(shipped("trajectories/paper.yaml")))
    clock = RealClock(period_s, spin_s=spin_s)
    driver = LoopbackDriver(arm, LoopbackOptions(sim=SimArmOptions(initial_q_rad=tuple(traj.start_q),  # type: ignore[arg-type]
                                                                   absolute_encoders=True)), clock.now)
    cfg = LoopConfig(period_s=period_s, telemetry_chunk_cycles=1000, telemetry_buffer_cycles=20000,
                     overrun_fault_count=100000, stats_window_cycles=int(seconds / period_s) + 10,
                     realtime_priority=priority, timer_slack_ns=slack_ns)
    loop = ControlLoop(arm=arm, driver=driver, controllers=ControllersConfig(), loop=cfg, safety=SafetyConfig(),
                       clock=clock, run_root=None)
    loop.open()
    # Both requests are taken in the first cycle (preparing the run happens here, before the loop
    # runs: the device watchdog would trip if the loop paused between an enable and the run).
    loop.submit(OperatorRequest("start", source="bench"))
    loop.submit(OperatorRequest("run", trajectory=traj, controller=controller, source="bench"))
    n0 = loop.cycle_count
    t_end = time.monotonic() + seconds
    loop.run(until=lambda: time.monotonic() >= t_end)
    timing = loop.timing
    m = min(timing.n, len(timing.lateness))
    state = loop.state.name
    faults = [f"{f.kind}: {f.cause}" for f in loop.status().faults]
    loop.close()
    out = _stats(timing.lateness[:m], timing.missed, loop.cycle_count - n0, timing.exec[:m])
    out.update({"state_at_end": state, "faults": faults, "overruns": timing.overruns})
    return out


def scheduler_runs(period: float, seconds: float, controller: str, spin: float, priority: int | None,
                   slack_ns: int | None) -> dict:
    """The bare loop and the control loop, sleeping and then sleeping-then-spinning, all on the
    calling thread under one scheduler (``priority`` None: the default policy)."""
    warnings = apply_realtime(priority, timer_slack_ns=slack_ns)     # the bare loops' settings
    out: dict = {"scheduler": "default" if priority is None else f"SCHED_FIFO {priority}",
                 "timer_slack_ns": timer_slack_ns(), "not_granted": warnings}
    out["bare_sleep_loop"] = bare_sleep_loop(period, seconds)
    out["control_loop"] = loop = control_loop(period, seconds, controller, 0.0, priority, slack_ns)
    out["miss_rate_pp_over_bare"] = 100.0 * (loop["miss_rate"] - out["bare_sleep_loop"]["miss_rate"])
    if spin > 0:
        out["spin_s"] = spin
        out["bare_sleep_then_spin_loop"] = bare_sleep_loop(period, seconds, spin)
        out["control_loop_sleep_then_spin"] = spun = control_loop(period, seconds, controller, spin, priority, slack_ns)
        out["spin_miss_rate_pp_over_bare"] = 100.0 * (spun["miss_rate"] - out["bare_sleep_loop"]["miss_rate"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--period-ms", type=float, default=1.0)
    ap.add_argument("--controller", default="dhp", choices=CONTROLLER_NAMES)
    ap.add_argument("--spin-us", type=float, default=200.0,
                    help="the sleep-then-spin variant's spin before each deadline [us] (0: skip it)")
    ap.add_argument("--scheduler", choices=("default", "fifo", "both"), default="both",
                    help=f"default policy, SCHED_FIFO {FIFO_PRIORITY} (the real-arm deployments'), or both in turn")
    ap.add_argument("--timer-slack-ns", type=int, default=LoopConfig.timer_slack_ns,
                    help="the loop's timer slack (loop.timer_slack_ns; 50000 is the kernel's default)")
    a = ap.parse_args()
    period = a.period_ms / 1000.0
    spin = a.spin_us * 1e-6
    out: dict = {"bench": "loop_realtime", "period_s": period, "seconds": a.seconds, "controller": a.controller,
                 "driver": "loopback", "cpus": os.cpu_count(), "load_average_before": os.getloadavg()}
    # The default policy first: once the thread is SCHED_FIFO it stays so.
    if a.scheduler in ("default", "both"):
        out["default"] = runs = scheduler_runs(period, a.seconds, a.controller, spin, None, a.timer_slack_ns)
        out.update({k: v for k, v in runs.items() if k not in ("scheduler", "not_granted")})
    if a.scheduler in ("fifo", "both"):
        runs = scheduler_runs(period, a.seconds, a.controller, spin, FIFO_PRIORITY, a.timer_slack_ns)
        out["fifo"] = runs if not runs["not_granted"] else {"skipped": runs["not_granted"]}
    out["load_average_after"] = os.getloadavg()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
