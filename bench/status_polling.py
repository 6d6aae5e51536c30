"""Does a client polling `status` as fast as it can disturb the control loop?

Starts a real scorbotd on the loopback plant (absolute encoders, no homing), runs a 24 s hold
trajectory with the PD controller and, in the same run, leaves the socket quiet for the first
and last thirds and polls status back to back during the middle third.  The loop's per-cycle
wake-up lateness comes from the run's telemetry (lateness_s), so both are measured in the same
run with the same load.  Prints JSON: lateness p50/p99/max per segment, the p99 ratio
polling/quiet (target: < 1.2), and the status requests served per second.
"""
from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from daemon.cli import Client  # noqa: E402
from daemon.demo import start_daemon  # noqa: E402
from daemon.telemetry import load_run  # noqa: E402

HOLD_S = 24.0
TRAJECTORY = {"format": 1, "name": "hold", "points": {"S": [0.0, 0.4, -0.9]}, "start": "S",
              "cycle": [{"hold_s": HOLD_S}]}


def stats_ms(x: np.ndarray) -> dict[str, float]:
    return {"p50_ms": float(np.percentile(x, 50) * 1e3), "p99_ms": float(np.percentile(x, 99) * 1e3),
            "max_ms": float(x.max() * 1e3), "cycles": int(x.size)}


def main() -> int:
    work = Path(tempfile.mkdtemp(prefix="scorbot-bench-"))
    import signal

    proc, sock = start_daemon(work, work / "scorbotd.log", "--set", "driver.override.sim.absolute_encoders=true")
    polls, poll_s = 0, 0.0
    try:
        with Client(sock) as c:
            assert c.request("start").ok
            assert c.request("run", {"trajectory": TRAJECTORY, "controller": "pd"}).ok, "run refused"
            while True:                                        # quiet first third (poll slowly)
                run = c.request("status").data.get("run") or {}
                if run.get("trajectory") == "hold" and run.get("progress", 0) >= 1 / 3:
                    break
                time.sleep(0.2)
            t0 = time.monotonic()
            while True:                                        # the middle third: as fast as possible
                run = c.request("status").data.get("run") or {}
                polls += 1
                if run.get("progress", 1.0) >= 2 / 3:
                    break
            poll_s = time.monotonic() - t0
            while c.request("status").data.get("run"):        # quiet last third
                time.sleep(0.2)
            run_dir = Path(c.request("status").data["last_result"]["run_dir"])
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    run = load_run(run_dir)
    sel = run.data["phase"] == 2
    t = run.data["t_s"][sel] - run.data["t_s"][sel][0]
    late = run.data["lateness_s"][sel]
    third = HOLD_S / 3
    quiet = np.concatenate([late[t < third], late[t >= 2 * third]])
    busy = late[(t >= third) & (t < 2 * third)]
    out = {"benchmark": "status_polling", "period_s": float(np.median(np.diff(run.data["t_s"]))),
           "quiet": stats_ms(quiet), "polling": stats_ms(busy),
           "p99_ratio_polling_over_quiet": stats_ms(busy)["p99_ms"] / stats_ms(quiet)["p99_ms"],
           "target_ratio": 1.2, "status_requests_per_s": polls / poll_s if poll_s else 0.0}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
