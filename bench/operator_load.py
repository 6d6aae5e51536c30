"""Does load on the operator side disturb the control loop?  And how fast is estop?

Starts a real scorbotd on the loopback plant (absolute encoders, no homing) at 100 Hz and at
1 kHz, each running the DHP controller on a long hold trajectory, and measures the loop in
consecutive windows of the same run, one per load:

- ``quiet``: no client;
- ``status_pollers``: 12 clients polling status back to back, plus 3 that send requests and never
  read their replies;
- ``large_runs``: 5 clients sending a 10,000-step trajectory (~380 kB of JSON) in ``run``
  requests over and over (refused: the loop is RUNNING);
- ``idle_hogs``: 200 idle connections plus 4 clients reconnecting to take the reserved slot;
- ``telemetry_full_rate``: no client; the telemetry writer writes a chunk file every 10 cycles
  throughout the run (``loop.telemetry_chunk_cycles=10``, the smallest allowed), so it is at
  full rate in *every* window, this one included.

Per window: the loop's wake-up lateness p50 / p99 / max over exactly the window's cycles (the
status's loop statistics with ``stats_window_cycles`` = the window) and the deadlines missed in
it.  Then the estop latency: ``scorbotctl estop``'s datagram from send to the cycle that took it,
in cycles (``floor((taken - sent) / period) + 1``: 1 = the next cycle), over ``--tries`` tries
(estop, reset, start each).  Last, ``large_request_cost``: what one 10,000-step run request
costs the loop process per cycle (the bounded read) and once (its decode).

Schedulers (``--scheduler``): ``fifo`` runs the loop process on SCHED_FIFO 70 with locked memory,
as the real-arm deployments ask (``loop.realtime_priority``, ``loop.lock_memory``); ``default``
leaves it on the kernel's normal policy, as a developer's loopback daemon runs.  ``both`` (the
default) measures fifo and then default; ``--quick`` measures only the deployments' (fifo where
it is granted) unless ``--scheduler`` says otherwise.

Prints one JSON object.  The top level is the 100 Hz run under the first scheduler measured
(``scheduler`` says which), ``1kHz`` the same keys for 1 kHz, and ``default_scheduler`` (with
``both``) the same again under the default policy.

    .venv/bin/python bench/operator_load.py [--quick] [--window-s 5] [--tries 20] [--rounds 3] [--scheduler both]

``--rounds``: the loads are measured round after round (quiet, pollers, ..., quiet, pollers, ...),
and each load's figures are the medians over its rounds (missed deadlines: the sum), so that the
host's drift reaches the baseline and the loads alike; ``rounds`` in each load keeps the per-round
figures.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daemon import protocol  # noqa: E402
from daemon.cli import Client, DaemonUnreachable  # noqa: E402
from daemon.demo import start_daemon  # noqa: E402
from daemon.ipc import stop_datagram  # noqa: E402

LOADS = ("quiet", "status_pollers", "large_runs", "idle_hogs", "telemetry_full_rate")


def hold(seconds: float) -> dict[str, Any]:
    return {"format": 1, "name": "hold", "points": {"S": [0.0, 0.4, -0.9]}, "start": "S",
            "cycle": [{"hold_s": seconds}]}


def big_trajectory(steps: int = 10_000) -> dict[str, Any]:
    """A legal trajectory of ``steps`` steps: 380 kB of JSON on the wire for 10,000."""
    cycle: list[dict[str, Any]] = []
    for i in range(steps // 2):
        cycle += [{"move_to": "grasp_point" if i % 2 == 0 else "start_point", "duration_s": 0.3125390625},
                  {"hold_s": 0.0625390625}]
    return {"format": 1, "name": "big", "points": {"start_point": [0.0, 0.4, -0.9],
                                                   "grasp_point": [0.01, 0.405, -0.905]},
            "start": "start_point", "cycle": cycle}


class Load:
    """Client threads that keep at it until :meth:`stop`."""

    def __init__(self, sock: Path) -> None:
        self.sock, self.halt = sock, threading.Event()
        self.threads: list[threading.Thread] = []
        self.held: list[socket.socket] = []
        self.done = 0
        self.replies: list[protocol.Reply] = []     # of the run requests

    def spawn(self, n: int, body: Any) -> None:
        def loop() -> None:
            while not self.halt.is_set():
                try:
                    body()
                    self.done += 1
                except (OSError, DaemonUnreachable):
                    time.sleep(0.01)
        for _ in range(n):
            t = threading.Thread(target=loop, daemon=True)
            t.start()
            self.threads.append(t)

    def connect(self) -> socket.socket:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(self.sock))
        self.held.append(s)
        return s

    def stop(self) -> None:
        self.halt.set()
        for s in self.held:
            s.close()
        for t in self.threads:
            t.join(timeout=30)


def start_load(name: str, sock: Path, big: dict[str, Any]) -> Load:
    load = Load(sock)

    def request(cmd: str, args: dict[str, Any] | None = None) -> None:
        with Client(sock, timeout_s=30.0) as c:
            load.replies.append(c.request(cmd, args))

    if name == "status_pollers":
        def poll() -> None:
            with Client(sock, timeout_s=30.0) as c:
                while not load.halt.is_set():
                    c.request("status")
                    load.done += 1
        load.spawn(12, poll)

        def never_reads() -> None:
            s = load.connect()
            s.setblocking(False)
            line = protocol.encode_request("status")
            while not load.halt.is_set():
                try:
                    s.send(line)
                except BlockingIOError:
                    time.sleep(0.01)
        load.spawn(3, never_reads)
    elif name == "large_runs":
        load.spawn(5, lambda: request("run", {"trajectory": big, "controller": "dhp"}))
    elif name == "idle_hogs":
        for _ in range(200):
            try:
                load.connect()
            except OSError:
                break

        def hog() -> None:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                s.connect(str(sock))
                time.sleep(0.05)
            finally:
                s.close()
        load.spawn(4, hog)
    return load


def wait_tracking(sock: Path, run_dir: str | None, timeout_s: float = 120.0) -> dict[str, Any]:
    """Wait until the run the daemon accepted (``run_dir``: its ``run`` reply's) tracks its
    trajectory (status ``run.progress`` > 0: the approach and the settled start are over);
    returns that status.

    Raises:
        RuntimeError: the loop left its powered states, or that run ended first (its end reason in
            the message; an earlier run's result does not count), or it was still approaching
            after ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        s = status(sock)
        run = s.get("run")
        if s["state"] == "RUNNING" and run and run.get("progress", 0.0) > 0.0:
            return s
        result = s.get("last_result") or {}
        if s["state"] in ("FAULT", "ESTOP", "DISABLED") or (run is None and result.get("run_dir") == run_dir):
            raise RuntimeError(f"the run did not track: {s['state']}, faults {s.get('faults')}, "
                               f"result {result.get('end_reason')}")
        time.sleep(0.05)
    raise RuntimeError(f"the run was still approaching its start after {timeout_s:g} s")


def status(sock: Path) -> dict[str, Any]:
    """The status, asking again while a load holds every slot (the reserved one included)."""
    while True:
        try:
            with Client(sock, timeout_s=30.0) as c:
                reply = c.request("status")
            if reply.ok:
                return reply.data
        except DaemonUnreachable:
            pass
        time.sleep(0.02)


#: The real-arm deployments' loop priority (config/service/scorbot-serial.yaml, daq-can.yaml).
FIFO_PRIORITY = 70


def fifo_granted() -> bool:
    """Whether this user may put a thread on SCHED_FIFO (tried on a throwaway thread)."""
    ok: list[bool] = []

    def attempt() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
            ok.append(True)
        except (OSError, AttributeError):
            ok.append(False)
    t = threading.Thread(target=attempt)
    t.start()
    t.join()
    return ok[0]


def timing_daemon_args(period_s: float, stats_window_cycles: int, fifo: bool,
                       more: dict[str, str] | None = None) -> list[str]:
    """scorbotd's ``--set`` arguments for a timing bench (this one and bench/loop_realtime.py):
    loopback with absolute encoders (no homing), the period, loop statistics over exactly
    ``stats_window_cycles``, no overrun fault, a 50 Hz velocity filter at periods under 10 ms,
    SCHED_FIFO with locked memory when ``fifo``, and
    ``more`` (dotted key -> value)."""
    sets = {"driver.override.sim.absolute_encoders": "true", "loop.period_s": repr(period_s),
            "loop.stats_window_cycles": str(stats_window_cycles), "loop.overrun_fault_count": "100000",
            # These benches measure timing: a lateness spike of a loaded host lets the loopback
            # plant move further in one cycle than the encoder-jump check allows at 1 kHz (it
            # would fault the run).
            "safety.encoder_jump_floor_rad": "0.1",
            # ... and they wait for tracking: at 1 kHz on a loaded host (the suite's smoke run on
            # the default policy) the late cycles kept the hold law 1.5 mrad off the start for the
            # whole 10 s.  What is measured is the loop's timing, so the start may be 5 mrad off.
            "safety.start_position_tolerance_rad": "0.005"}
    if period_s < 0.01:
        # What docs/operations.md tells a 1 kHz deployment: differenced counts are too noisy for
        # the hold law and the settled start without it (the daemon warns velocity_count_noise).
        sets["loop.velocity_filter_hz"] = "50"
    if fifo:
        sets.update({"loop.realtime_priority": str(FIFO_PRIORITY), "loop.lock_memory": "true"})
    sets.update(more or {})
    return [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]


def merged_windows(windows: list[dict[str, Any]], *, medians: tuple[str, ...], sums: tuple[str, ...],
                   last: tuple[str, ...] = ()) -> dict[str, Any]:
    """Repeated windows of one measurement as one: ``medians`` the medians over the windows,
    ``sums`` their sums, ``last`` the last window's values; the windows kept as ``rounds``."""
    out: dict[str, Any] = {k: statistics.median(w[k] for w in windows) for k in medians}
    out.update({k: sum(w[k] for w in windows) for k in sums})
    out.update({k: windows[-1][k] for k in last if k in windows[-1]})
    out["rounds"] = windows
    return out


def measure_rate(period_s: float, window_s: float, tries: int, work: Path, fifo: bool, rounds: int = 1) -> dict[str, Any]:
    work.mkdir(parents=True, exist_ok=True)
    window_cycles = int(round(window_s / period_s))
    proc, sock = start_daemon(work, work / "scorbotd.log",
                              *timing_daemon_args(period_s, window_cycles, fifo, {"loop.telemetry_chunk_cycles": "10"}))
    big = big_trajectory()
    out: dict[str, Any] = {"scheduler": f"SCHED_FIFO {FIFO_PRIORITY}" if fifo else "default", "period_s": period_s,
                           "window_s": window_s, "window_cycles": window_cycles, "rounds": rounds, "loads": {}}
    try:
        with Client(sock, timeout_s=30.0) as c:
            assert c.request("start").ok
            reply = c.request("run", {"trajectory": hold((len(LOADS) * rounds + 1) * window_s * 3 + 60),
                                              "controller": "dhp"})
            assert reply.ok, reply.message
        # The loads are measured while DHP tracks (not during the hold law's approach), after one
        # window of warm-up: the first tracking cycles (the first chunk files) are not the
        # quiet baseline the loads are compared with.
        warm = wait_tracking(sock, reply.data.get("run_dir"))["cycle"] + window_cycles
        while status(sock)["cycle"] < warm:
            time.sleep(window_s / 20)
        rounds_seen: dict[str, list[dict[str, Any]]] = {name: [] for name in LOADS}
        for _ in range(rounds):
            # Every round passes through every load, so a drift of the host's speed over the run
            # (this kind of machine drifts 3x within minutes) reaches the loads and the quiet
            # baseline alike; each figure below is the median over the rounds.
            for name in LOADS:
                before = status(sock)
                load = start_load(name, sock, big)
                start_cycle = before["cycle"]
                while status(sock)["cycle"] < start_cycle + window_cycles:
                    time.sleep(window_s / 20)
                after = status(sock)
                load.stop()
                loop = after["loop"]
                rounds_seen[name].append({
                    "lateness_p50_us": loop["lateness_p50_s"] * 1e6, "lateness_p99_us": loop["lateness_p99_s"] * 1e6,
                    "lateness_max_us": loop["lateness_max_s"] * 1e6,
                    "missed": loop["missed_deadlines"] - before["loop"]["missed_deadlines"],
                    "cycles": after["cycle"] - start_cycle, "client_requests": load.done, "state": after["state"]})
        for name, seen in rounds_seen.items():
            out["loads"][name] = merged_windows(seen, medians=("lateness_p50_us", "lateness_p99_us", "lateness_max_us"),
                                                sums=("missed", "cycles", "client_requests"), last=("state",))
        out["quiet_p99_us"] = out["loads"]["quiet"]["lateness_p99_us"]
        out["estop_latency_cycles"] = estop_latency(sock, period_s, tries)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
    quiet = out["quiet_p99_us"]
    out["targets"] = {
        "p99_within_1.2x_quiet": {n: v["lateness_p99_us"] <= 1.2 * quiet for n, v in out["loads"].items()},
        "estop_within_2_cycles": out["estop_latency_cycles"]["max"] <= 2,
        "missed_under_load_minus_quiet": {n: v["missed"] - out["loads"]["quiet"]["missed"]
                                          for n, v in out["loads"].items()},
    }
    return out


def estop_latency(sock: Path, period_s: float, tries: int) -> dict[str, Any]:
    path = stop_datagram.stop_socket_path(sock)
    cycles: list[int] = []
    for _ in range(tries):
        answer = stop_datagram.send(path, "estop", timeout_s=10.0)
        assert answer.ok and answer.state == "ESTOP", answer
        cycles.append(int(max(0, answer.taken_ns - answer.sent_ns) / (period_s * 1e9)) + 1)
        with Client(sock, timeout_s=30.0) as c:
            assert c.request("reset").ok
            assert c.request("start").ok
    cycles.sort()
    return {"tries": tries, "p50": cycles[len(cycles) // 2], "max": cycles[-1], "all": cycles}


def request_cost(repeats: int = 10) -> dict[str, Any]:
    """What a 10,000-step ``run`` request costs the loop process: one bounded read per cycle
    (``REQUEST_BYTES_PER_CYCLE``) and the decode of the complete request (the trajectory's
    arrays and the DHP controller's pickle), each timed on its own [us]."""
    import pickle

    import numpy as np

    from config.loader import load_service_config
    from controller.factory import make_controller
    from controller.plant_model import nominal_params
    from controller.trajectory import from_mapping
    from daemon.ipc import frames
    from daemon.loop_process.endpoint import REQUEST_BYTES_PER_CYCLE

    cfg = load_service_config(None, [])
    traj = from_mapping(big_trajectory(), source="bench", geometry=cfg.arm.geometry)
    ctrl = make_controller("dhp", cfg.controllers, nominal_params(cfg.arm.plant_variant), 0, 0, True)
    payload = pickle.dumps((traj, ctrl), protocol=pickle.HIGHEST_PROTOCOL)
    frame = frames.encode_request(b"header", payload)
    reads, decodes = [], []
    for _ in range(repeats):
        a, b = socket.socketpair()
        b.setblocking(False)
        sender = threading.Thread(target=a.sendall, args=(frame,))
        sender.start()
        reader, got = frames.FrameReader(b), []
        while not got:
            t = time.perf_counter()
            got = reader.read_some(REQUEST_BYTES_PER_CYCLE)
            reads.append(time.perf_counter() - t)
            time.sleep(0.001)              # the rest of a cycle: the sender refills the socket
        sender.join()
        t = time.perf_counter()
        pickle.loads(frames.split_request(got[0][1])[1])
        decodes.append(time.perf_counter() - t)
        a.close()
        b.close()
    r, d = np.array(reads) * 1e6, np.array(decodes) * 1e6
    return {"payload_bytes": len(payload), "bytes_per_cycle": REQUEST_BYTES_PER_CYCLE,
            "cycles_to_arrive_min": -(-len(frame) // REQUEST_BYTES_PER_CYCLE),
            "read_per_cycle_us": {"p50": float(np.median(r)), "max": float(r.max())},
            "decode_us": {"p50": float(np.median(d)), "max": float(d.max())}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 s windows, 20 estops (under a minute)")
    ap.add_argument("--window-s", type=float, default=5.0)
    ap.add_argument("--tries", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=None,
                    help="passes through every load (medians over them; default 3, --quick 1)")
    ap.add_argument("--scheduler", choices=("fifo", "default", "both"), default=None,
                    help=f"the loop process on SCHED_FIFO {FIFO_PRIORITY} + locked memory (the real-arm deployments'), "
                         "on the default policy, or both in turn (default: both; --quick: fifo where granted)")
    a = ap.parse_args()
    window_s = 2.0 if a.quick else a.window_s
    tries = max(20, a.tries)
    rounds = max(1, a.rounds if a.rounds is not None else (1 if a.quick else 3))
    granted = fifo_granted()
    wanted = a.scheduler or ("fifo" if a.quick else "both")
    schedulers = {"fifo": [True], "default": [False], "both": [True, False]}[wanted]
    notes = []
    if not granted and True in schedulers:
        notes.append(f"SCHED_FIFO {FIFO_PRIORITY} is not granted to this user: measured on the default policy only")
        schedulers = [False]
    t0 = time.monotonic()
    results = []
    with tempfile.TemporaryDirectory(prefix="scorbot-load-") as tmp:
        for fifo in schedulers:
            work = Path(tmp) / ("fifo" if fifo else "default")
            slow = measure_rate(0.01, window_s, tries, work / "100Hz", fifo, rounds)
            fast = measure_rate(0.001, window_s, tries, work / "1kHz", fifo, rounds)
            results.append({**slow, "1kHz": fast})
    cost = request_cost(5 if a.quick else 20)
    out = {"bench": "operator_load", "controller": "dhp", "driver": "loopback", "cpus": os.cpu_count(),
           "load_average": os.getloadavg(), "seconds": time.monotonic() - t0, "notes": notes, **results[0]}
    if len(results) > 1:
        out["default_scheduler"] = results[1]
    out["large_request_cost"] = cost
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
