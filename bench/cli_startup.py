"""How long `scorbotctl estop` takes to start: the client's imports, lazy versus eager.

scorbotctl imports only the standard library and the wire format at start; the numerical layers
(numpy, PyYAML, the controllers) load in the commands that need them (daemon/cli.py).  Measured
here, each in fresh interpreters, interleaved, in the same run:

- ``python``: an interpreter doing nothing (the floor);
- ``cli``: ``import daemon.cli`` (what `scorbotctl estop` loads before it connects);
- ``eager``: ``import daemon.cli`` plus what it imported at start before (config.loader,
  controller.arm, controller.indices: numpy, PyYAML);
- ``estop_unreachable``: the whole ``scorbotctl estop`` against a socket nobody listens on
  (argument parsing, the connect, the error envelope).

Prints JSON: the median wall time [s] of each, and the ratios of the imports above the floor
(cli / eager) and of the whole interpreter (cli / eager).
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def cases(sock: Path) -> dict[str, list[str]]:
    return {
        "python": [sys.executable, "-c", "pass"],
        "cli": [sys.executable, "-c", "import daemon.cli"],
        "eager": [sys.executable, "-c", "import daemon.cli, config.loader, controller.arm, controller.indices"],
        "estop_unreachable": [sys.executable, "-m", "daemon.cli", "--socket", str(sock), "--json", "estop"],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=15, help="interpreters started per case (default 15)")
    args = p.parse_args()
    times: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        todo = cases(Path(tmp) / "nobody.sock")
        for _ in range(max(1, args.runs)):
            for name, argv in todo.items():      # interleaved: a load change hits every case alike
                t0 = time.perf_counter()
                proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
                times.setdefault(name, []).append(time.perf_counter() - t0)
                if name != "estop_unreachable" and proc.returncode != 0:
                    print(proc.stderr, file=sys.stderr)
                    return 1
    med = {name: statistics.median(v) for name, v in times.items()}
    floor = med["python"]
    above = {name: max(med[name] - floor, 1e-9) for name in ("cli", "eager")}
    print(json.dumps({"runs": args.runs, "median_s": med,
                      "import_ratio_cli_over_eager": above["cli"] / above["eager"],
                      "startup_ratio_cli_over_eager": med["cli"] / med["eager"]}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
