"""Where the control loop's cycle goes, measured in the real loop process.  Prints one JSON object.

    .venv/bin/python bench/loop_sections.py [--period-ms 1] [--seconds 5] [--controller dhp]
                                            [--scheduler fifo] [--spin-us 0] [--against DIR] [--repeats 3]

A scorbotd on the loopback deployment runs the article's paper.yaml with the chosen controller
at the chosen period (the timing benches' settings: bench/operator_load.py ``timing_daemon_args``).
It is started through this file (``--child``), which wraps the methods of :data:`SECTIONS` with
timers before it runs ``daemon.service``; the loop process, forked from it, appends each
window's sums to a file.  The figure of each section is its mean time per cycle [us] over the
first whole window of ``--seconds`` after the run tracks (the approach and the settled start
are over).  Sections nest: ``Activity.control`` holds the controller's ``step`` and
``Trajectory.sample``, ``Measurement.read`` holds ``LoopbackDriver.read``, which holds one of
the two ``SimArm.advance_to`` calls of a cycle (the other is in ``ControlLoop._write``).

Each wrapper costs about a microsecond a call, inside the sections around it, so compare
sections and trees, not the wrapped total with an unwrapped loop; ``status`` gives the loop's own
busy and execution p50 over the window (of the wrapped loop).  ``--against DIR`` (another
checkout of this project) measures both trees alternately ``--repeats`` times, each section's
figure the median over the repeats, and the ratio this / DIR per section: on a shared machine
whose speed drifts over minutes the ratio is the figure that holds.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

#: (module, class, method): the sections timed in the loop process.  A tree that lacks one (an
#: older checkout) is measured without it, and the JSON says which were missing.
SECTIONS = (
    ("daemon.loop", "ControlLoop", "_cycle_body"),
    ("daemon.clock", "RealClock", "wait_next"),
    ("daemon.measurement", "Measurement", "read"),
    ("daemon.loop", "ControlLoop", "_checks"),
    ("daemon.activity", "Activity", "control"),
    ("controller.dhp", "DHPController", "step"),
    ("controller.mnn", "MNNController", "step"),
    ("controller.pd", "PDController", "step"),
    ("controller.trajectory", "Trajectory", "sample"),
    ("daemon.limits", "LimitChain", "apply"),
    ("daemon.loop", "ControlLoop", "_write"),
    ("drivers.loopback", "LoopbackDriver", "read"),
    ("drivers.loopback", "LoopbackDriver", "write"),
    ("drivers.sim_arm", "SimArm", "advance_to"),
    ("daemon.loop", "ControlLoop", "_publish_when_due"),
    ("daemon.loop", "ControlLoop", "_publish"),
    ("daemon.ipc.status_shm", "StatusWriter", "write"),
    ("daemon.loop", "ControlLoop", "_record"),
    ("daemon.loop_process.endpoint", "LoopEndpoint", "cycle_inputs"),
    ("daemon.loop_process.endpoint", "LoopEndpoint", "after_cycle"),
)


# ---------------------------------------------------------------- the child: scorbotd with timers
def _child(out_path: str, window: int, service_args: list[str]) -> None:
    """Run daemon.service (of the tree in the working directory) with timed sections."""
    import importlib
    import runpy

    sys.path.insert(0, os.getcwd())
    sums: dict[str, float] = {}
    missing = []
    perf = time.perf_counter

    def timed(label: str, f: Any) -> Any:
        @functools.wraps(f)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            t0 = perf()
            try:
                return f(*args, **kwargs)
            finally:
                sums[label] = sums.get(label, 0.0) + (perf() - t0)
        return wrapper

    for module, cls_name, method in SECTIONS:
        cls = getattr(importlib.import_module(module), cls_name, None)
        if cls is None or not hasattr(cls, method):
            missing.append(f"{cls_name}.{method}")
            continue
        setattr(cls, method, timed(f"{cls_name}.{method}", getattr(cls, method)))
    from daemon.loop import ControlLoop
    run_cycle = ControlLoop.run_cycle

    def reporting_run_cycle(self: Any) -> None:
        run_cycle(self)
        if self.cycle_count % window == 0:
            line = {"cycle": self.cycle_count, "state": self.state.name, "missing": missing,
                    "us_per_cycle": {k: round(v / window * 1e6, 2) for k, v in sums.items()}}
            with open(out_path, "a") as f:
                f.write(json.dumps(line) + "\n")
            sums.clear()
    ControlLoop.run_cycle = reporting_run_cycle
    sys.argv = ["scorbotd", *service_args]
    runpy.run_module("daemon.service", run_name="__main__", alter_sys=True)


# ---------------------------------------------------------------- the parent
def measure(tree: Path, period_s: float, seconds: float, controller: str, fifo: bool, spin_s: float,
            work: Path) -> dict[str, Any]:
    """One scorbotd of ``tree`` with timers: the first whole window of tracking."""
    sys.path.insert(0, str(ROOT / "bench"))
    from operator_load import status, timing_daemon_args, wait_tracking

    from config.files import read_yaml, shipped
    from daemon.cli import Client
    from daemon.demo import start_daemon

    work.mkdir(parents=True, exist_ok=True)
    window = max(16, int(round(seconds / period_s)))
    sections_file = work / "sections.jsonl"
    sections_file.unlink(missing_ok=True)
    # scorbotd of ``tree``, started through this file's --child (which wraps the sections first).
    child = [sys.executable, str(Path(__file__).resolve()), "--child", str(sections_file), str(window), "--"]
    proc, sock = start_daemon(work, work / "scorbotd.log",
                              *timing_daemon_args(period_s, window, fifo, {"loop.spin_wait_s": repr(spin_s)}),
                              command=child, cwd=tree)
    try:
        with Client(sock, timeout_s=30.0) as c:
            if not c.request("start").ok:
                raise RuntimeError("start was refused")
            reply = c.request("run", {"trajectory": read_yaml(shipped("trajectories/paper.yaml")),
                                      "controller": controller})
            if not reply.ok:
                raise RuntimeError(f"run was refused: {reply.message}")
        s0 = wait_tracking(sock, reply.data.get("run_dir"))
        first_whole = (s0["cycle"] // window + 2) * window   # the window after the one tracking began in
        line = None
        while line is None:
            time.sleep(0.2)
            for text in sections_file.read_text().splitlines() if sections_file.exists() else []:
                got = json.loads(text)
                if got["cycle"] >= first_whole:
                    line = got
                    break
            if proc.poll() is not None:
                raise RuntimeError(f"scorbotd of {tree} ended; see {work / 'scorbotd.log'}")
        s1 = status(sock)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
    if line["state"] != "RUNNING":
        raise RuntimeError(f"the window ended in {line['state']}, not RUNNING (faults: {s1.get('faults')})")
    loop = s1["loop"]
    return {"us_per_cycle": line["us_per_cycle"], "missing_sections": line["missing"], "window_cycles": window,
            "status": {k[:-2] + "_us": round(loop[k] * 1e6, 1) for k in ("busy_p50_s", "busy_p99_s", "exec_p50_s")}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--period-ms", type=float, default=1.0)
    ap.add_argument("--seconds", type=float, default=5.0, help="the window [s] (at least 16 cycles)")
    ap.add_argument("--controller", default="dhp", choices=("dhp", "mnn", "pd"))
    ap.add_argument("--scheduler", choices=("default", "fifo"), default="fifo",
                    help="SCHED_FIFO 70 with locked memory (the real-arm deployments') or the default policy")
    ap.add_argument("--spin-us", type=float, default=0.0, help="loop.spin_wait_s [us]")
    ap.add_argument("--against", type=Path, metavar="DIR", help="another checkout: both trees alternately")
    ap.add_argument("--repeats", type=int, default=3, help="alternations with --against (medians)")
    ap.add_argument("--child", nargs=2, metavar=("FILE", "WINDOW"), help=argparse.SUPPRESS)
    a, rest = ap.parse_known_args()
    if a.child:
        _child(a.child[0], int(a.child[1]), rest[1:] if rest[:1] == ["--"] else rest)
        return
    if rest:
        ap.error(f"unrecognized arguments: {' '.join(rest)}")
    if a.against is not None and not (a.against / "daemon" / "service.py").is_file():
        print(f"loop_sections: {a.against} is not a checkout of this project (no daemon/service.py)", file=sys.stderr)
        raise SystemExit(2)
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "bench"))
    from operator_load import fifo_granted
    fifo = a.scheduler == "fifo"
    out: dict[str, Any] = {"bench": "loop_sections", "period_s": a.period_ms / 1e3, "seconds": a.seconds,
                           "controller": a.controller, "scheduler": a.scheduler, "spin_wait_s": a.spin_us * 1e-6,
                           "load_average_before": os.getloadavg(), "notes": []}
    if fifo and not fifo_granted():
        out["notes"].append("SCHED_FIFO is not granted to this user: the default policy")
        fifo = False
    trees = [ROOT] + ([a.against.resolve()] if a.against is not None else [])
    runs: dict[Path, list[dict[str, Any]]] = {t: [] for t in trees}
    with tempfile.TemporaryDirectory(prefix="scorbot-sections-") as tmp:
        for r in range(max(1, a.repeats) if a.against is not None else 1):
            for i, tree in enumerate(trees):
                runs[tree].append(measure(tree, a.period_ms / 1e3, a.seconds, a.controller, fifo, a.spin_us * 1e-6,
                                          Path(tmp) / f"{i}-{r}"))

    def medians(results: list[dict[str, Any]]) -> dict[str, Any]:
        keys = sorted({k for res in results for k in res["us_per_cycle"]})
        per = {k: round(statistics.median(res["us_per_cycle"].get(k, 0.0) for res in results), 1) for k in keys}
        per = dict(sorted(per.items(), key=lambda kv: -kv[1]))
        status_ = {k: round(statistics.median(res["status"][k] for res in results), 1) for k in results[0]["status"]}
        return {"us_per_cycle": per, "status": status_, "missing_sections": results[0]["missing_sections"],
                "window_cycles": results[0]["window_cycles"]}

    out["this"] = medians(runs[ROOT])
    if a.against is not None:
        other = medians(runs[trees[1]])
        out["against"] = {"tree": str(trees[1]), **other}
        out["ratio_this_over_against"] = {k: round(v / other["us_per_cycle"][k], 3)
                                          for k, v in out["this"]["us_per_cycle"].items()
                                          if other["us_per_cycle"].get(k)}
    out["load_average_after"] = os.getloadavg()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
