"""The control loop at 1 kHz on the real clock with the DHP controller on loopback, beside a bare
Python sleep loop measured in the same run.  Prints one JSON object.

    .venv/bin/python bench/loop_realtime.py [--seconds 10] [--period-ms 1] [--controller dhp]
                                            [--spin-us 200] [--scheduler both] [--timer-slack-ns 1000]
                                            [--repeats 3]

"The control loop" is the real one: a scorbotd on the loopback deployment whose loop process
runs the article's paper.yaml with the chosen controller at the chosen period.  The figures cover
``--seconds`` of cycles from the moment the run tracks its trajectory, once the approach and the
settled start are over (the status's loop statistics over exactly that window): deadline misses
(and their rate), wake-up lateness, execution time (wake-up to the write) and busy time (wake-up
to the next wait: a deadline is missed when lateness + busy > period) p50 / p99 / max.  (Until a3b034a a 1 kHz
run never settled, and this bench measured the hold law's approach, not the controller.)  (An earlier version drove a ``ControlLoop`` inside the bench's own process; its
telemetry writer thread shared the interpreter with the loop, so it measured the very GIL
contention that the loop process removed, and a SCHED_FIFO loop thread waited for the GIL of a
normal-priority thread.)

The bare loop sleeps to the same absolute deadlines with ``time.sleep`` and does nothing else, in
a process of its own under the same settings: the floor the machine and Python impose.  Then both
again with the sleep-then-spin wait (``loop.spin_wait_s``): sleep until ``spin_s`` before the
deadline, busy-wait the rest.

Each of these four runs under each scheduler asked for (``--scheduler``): ``default`` (the
kernel's normal policy, as a developer's loopback daemon runs) and ``fifo`` (SCHED_FIFO 70 with
locked memory, as the real-arm deployments ask with ``loop.realtime_priority`` and
``loop.lock_memory``; skipped with a note where it is not granted).  Every run has the loop's
timer slack (``loop.timer_slack_ns``), the bare loop the same.  Per scheduler,
``miss_rate_pp_over_bare`` and ``spin_miss_rate_pp_over_bare``: the control loop's miss rate
minus the bare sleep loop's [percentage points], the target being <= 0.2, and the same per repeat,
each against the bare loop that ran just before it with the same wait: ``miss_rate_pp_over_bare_by_repeat``
and ``spin_miss_rate_pp_over_bare_spin_by_repeat`` (the spinning loop against the bare spinning loop:
the summed spin figure is against the bare *sleep* loop, which ran in other minutes).  Misses come in
bursts (one VM stall late by a few ms misses several deadlines in a row, in either loop), so
a figure from 10 s moves by a few tenths of a point between runs: quote a longer run
(``--seconds 30 --repeats 6``) and the spread of its repeats.  Each comparison
alternates the bare and the control loop ``--repeats`` times (``--seconds`` in all, split over
them): misses are summed, timing figures are medians over the repeats.  The top level repeats the
first scheduler's figures under the keys of one scheduler.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from config.files import read_yaml, shipped  # noqa: E402
from controller.factory import CONTROLLER_NAMES  # noqa: E402
from daemon.cli import Client  # noqa: E402
from daemon.clock import RealClock  # noqa: E402
from daemon.demo import start_daemon  # noqa: E402
from daemon.loop import LoopConfig  # noqa: E402
from daemon.realtime import apply_realtime, timer_slack_ns  # noqa: E402
from operator_load import FIFO_PRIORITY, fifo_granted, merged_windows, timing_daemon_args  # noqa: E402  (shared)
from operator_load import status as _status  # noqa: E402
from operator_load import wait_tracking  # noqa: E402


def _rate(misses: int, cycles: int) -> float:
    return misses / max(1, cycles + misses)


def bare_sleep_loop(period_s: float, seconds: float, spin_s: float = 0.0) -> dict[str, Any]:
    """Absolute deadlines with time.sleep (then a spin of ``spin_s``) and nothing else (on the
    calling thread, under its present scheduler)."""
    clock = RealClock(period_s, spin_s=spin_s)
    n = max(1, int(seconds / period_s))
    lateness = np.zeros(n)
    misses = 0
    for i in range(n):
        tick = clock.wait_next()
        lateness[i] = tick.lateness_s
        misses += tick.missed
    return {"cycles": n, "missed_deadlines": misses, "miss_rate": _rate(misses, n),
            "lateness_p50_us": float(np.percentile(lateness, 50) * 1e6),
            "lateness_p99_us": float(np.percentile(lateness, 99) * 1e6),
            "lateness_max_us": float(lateness.max() * 1e6)}


def bare_in_child(period_s: float, seconds: float, spin_s: float, priority: int | None,
                  slack_ns: int | None, cpus: list[int] | None = None) -> dict[str, Any]:
    """:func:`bare_sleep_loop` in a fresh process with the loop process's settings."""
    args = [sys.executable, __file__, "--bare", "--period-ms", repr(period_s * 1e3), "--seconds", repr(seconds),
            "--spin-us", repr(spin_s * 1e6), "--timer-slack-ns", str(slack_ns if slack_ns is not None else 0)]
    if priority is not None:
        args += ["--priority", str(priority)]
    if cpus:
        args += ["--cpu-affinity", *map(str, cpus)]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=seconds * 3 + 60)
    if proc.returncode != 0:
        raise RuntimeError(f"the bare loop failed: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout)


def daemon_loop(period_s: float, seconds: float, controller: str, spin_s: float, priority: int | None,
                slack_ns: int | None, work: Path, cpus: list[int] | None = None) -> dict[str, Any]:
    """A scorbotd running paper.yaml: the loop process's figures over ``seconds`` of DHP tracking."""
    work.mkdir(parents=True, exist_ok=True)
    window = max(16, int(round(seconds / period_s)))
    args = timing_daemon_args(period_s, window, priority is not None,
                              {"loop.spin_wait_s": repr(spin_s),
                               "loop.timer_slack_ns": "null" if slack_ns is None else str(slack_ns),
                               **({"loop.cpu_affinity": json.dumps(cpus)} if cpus else {})})
    proc, sock = start_daemon(work, work / "scorbotd.log", *args)
    try:
        with Client(sock, timeout_s=30.0) as c:
            assert c.request("start").ok
            reply = c.request("run", {"trajectory": read_yaml(shipped("trajectories/paper.yaml")),
                                      "controller": controller})
            assert reply.ok, reply.message
        s0 = wait_tracking(sock, reply.data.get("run_dir"))   # the window: tracking, not the hold law's approach
        while (s1 := _status(sock))["cycle"] < s0["cycle"] + window:
            time.sleep(min(0.5, seconds / 10))
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
    loop = s1["loop"]
    cycles, misses = s1["cycle"] - s0["cycle"], loop["missed_deadlines"] - s0["loop"]["missed_deadlines"]
    return {"cycles": cycles, "missed_deadlines": misses, "miss_rate": _rate(misses, cycles),
            **{f"{k[:-2]}_us": loop[k] * 1e6 for k in ("lateness_p50_s", "lateness_p99_s", "lateness_max_s",
                                                       "exec_p50_s", "exec_p99_s", "exec_max_s",
                                                       "busy_p50_s", "busy_p99_s", "busy_max_s")},
            "state_at_end": s1["state"], "faults": [f.get("cause") for f in s1.get("faults") or []]}


def _merged(windows: list[dict[str, Any]]) -> dict[str, Any]:
    """Repeats of one loop as one: cycles and misses summed (the rate from the sums), the timing
    figures the medians over the repeats, the per-repeat figures kept in ``repeats``."""
    out = merged_windows(windows, medians=tuple(k for k in windows[0] if k.endswith("_us")),
                         sums=("cycles", "missed_deadlines"), last=("state_at_end", "faults"))
    out["miss_rate"] = _rate(out["missed_deadlines"], out["cycles"])
    out["repeats"] = out.pop("rounds")
    return out


def scheduler_runs(period: float, seconds: float, controller: str, spin: float, priority: int | None,
                   slack_ns: int | None, work: Path, repeats: int, cpus: list[int] | None = None) -> dict[str, Any]:
    """The bare loop and the daemon's loop, sleeping and then sleeping-then-spinning, under one
    scheduler (``priority`` None: the default policy).  Each pair alternates ``repeats`` times
    (bare, daemon, bare, daemon, ...; ``seconds`` split between them), so that a drift of the
    host's speed over the minutes reaches both alike."""
    out: dict[str, Any] = {"scheduler": "default" if priority is None else f"SCHED_FIFO {priority}",
                           "timer_slack_ns": slack_ns, "repeats": repeats, "cpu_affinity": cpus}
    each = seconds / repeats
    waits = [("", 0.0)] + ([("_sleep_then_spin", spin)] if spin > 0 else [])
    for suffix, spin_s in waits:
        bare, ctrl = [], []
        for r in range(repeats):
            bare.append(bare_in_child(period, each, spin_s, priority, slack_ns, cpus))
            ctrl.append(daemon_loop(period, each, controller, spin_s, priority, slack_ns, work / f"w{suffix}{r}", cpus))
        b, c = _merged(bare), _merged(ctrl)
        out["bare_sleep_then_spin_loop" if suffix else "bare_sleep_loop"] = b
        out[f"control_loop{suffix}"] = c
        # The target compares with the bare *sleep* loop (the floor of the plain wait).
        floor = out["bare_sleep_loop"]["miss_rate"]
        key = "spin_miss_rate_pp_over_bare" if suffix else "miss_rate_pp_over_bare"
        out[key] = 100.0 * (c["miss_rate"] - floor)
        # Each repeat against the bare loop that ran just before it, with the same wait (the same
        # minutes): the spread says how much of the figure is the host (misses come in bursts,
        # one VM stall late by a few ms).
        out[f"{key}_spin_by_repeat" if suffix else f"{key}_by_repeat"] = [
            100.0 * (cr["miss_rate"] - br["miss_rate"]) for cr, br in zip(c["repeats"], b["repeats"])]
    if spin > 0:
        out["spin_s"] = spin
    return out


def _bare_main(a: argparse.Namespace) -> None:
    warnings = apply_realtime(a.priority, a.cpu_affinity, lock_memory=a.priority is not None,
                              timer_slack_ns=a.timer_slack_ns or None)
    if warnings:
        raise SystemExit("; ".join(warnings))
    out = bare_sleep_loop(a.period_ms / 1e3, a.seconds, a.spin_us * 1e-6)
    out["timer_slack_ns"] = timer_slack_ns()
    print(json.dumps(out))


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
                    help="the loop's timer slack (loop.timer_slack_ns; 0: the kernel's, 50000)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="alternations of the bare and the control loop per wait (--seconds split over them)")
    ap.add_argument("--cpu-affinity", type=int, nargs="+", default=None, metavar="CPU",
                    help="the CPUs of the loop process and of the bare loop (loop.cpu_affinity; default: all)")
    ap.add_argument("--bare", action="store_true", help=argparse.SUPPRESS)      # the child of bare_in_child
    ap.add_argument("--priority", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.bare:
        _bare_main(a)
        return
    period = a.period_ms / 1000.0
    spin = a.spin_us * 1e-6
    slack = a.timer_slack_ns or None
    out: dict[str, Any] = {"bench": "loop_realtime", "period_s": period, "seconds": a.seconds,
                           "controller": a.controller, "driver": "loopback (scorbotd)", "cpus": os.cpu_count(),
                           "load_average_before": os.getloadavg(), "notes": []}
    priorities: list[int | None] = {"default": [None], "fifo": [FIFO_PRIORITY],
                                    "both": [FIFO_PRIORITY, None]}[a.scheduler]
    if FIFO_PRIORITY in priorities and not fifo_granted():
        out["notes"].append(f"SCHED_FIFO {FIFO_PRIORITY} is not granted to this user: the default policy only")
        priorities = [None]
    with tempfile.TemporaryDirectory(prefix="scorbot-rt-") as tmp:
        for priority in priorities:
            key = "default" if priority is None else "fifo"
            out[key] = scheduler_runs(period, a.seconds, a.controller, spin, priority, slack, Path(tmp) / key,
                                      max(1, a.repeats), a.cpu_affinity)
    first = out["fifo" if "fifo" in out else "default"]
    out.update({k: v for k, v in first.items() if k != "timer_slack_ns"})
    out["load_average_after"] = os.getloadavg()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
