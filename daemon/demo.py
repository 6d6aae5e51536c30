"""`make demo`: a real scorbotd on the loopback plant, driven through scorbotctl's client code.

Starts ``scorbotd`` (a subprocess, the shipped loopback deployment, a temporary socket and run
directory: no root, no hardware), then runs the operator sequence start -> home -> run paper
--controller dhp --wait (the article's 45 s scenario in real time), prints the quality indices
beside the article's Table 1, stops, sends SIGTERM and checks the daemon exits cleanly.  The
temporary directory is removed after a successful demo (``--keep DIR`` keeps the runs and the
log there); after a failure it is kept and named.
Exit 0 when every step succeeded; otherwise 1 with a message naming the step.
"""
from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from daemon import cli
from daemon.cli import Client, DaemonUnreachable

ROOT = Path(__file__).resolve().parents[1]


class DemoFailed(RuntimeError):
    """A step of the demo did not succeed; the message names it."""


def say(text: str) -> None:
    print(f"[demo] {text}", flush=True)


def start_daemon(workdir: Path, controller_log: Path, *extra_args: str, command: Sequence[str] | None = None,
                 cwd: Path = ROOT) -> tuple[subprocess.Popen, Path]:
    """A scorbotd subprocess on the loopback deployment; returns once it answers ping.

    ``command`` replaces ``python -m daemon.service`` (a bench that wraps the service, e.g.
    bench/loop_sections.py), run in ``cwd`` (another checkout's tree); the socket, run directory
    and ``extra_args`` follow it.

    Raises:
        DemoFailed: the daemon exited at start, or did not answer within 60 s.
    """
    sock = workdir / "scorbotd.sock"
    args = [*(command or (sys.executable, "-m", "daemon.service")), "--socket", str(sock),
            "--run-dir", str(workdir / "runs"), *extra_args]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SCORBOT_", "NOTIFY_", "WATCHDOG_"))}
    proc = subprocess.Popen(args, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=controller_log.open("wb"))
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise DemoFailed(f"scorbotd exited with {proc.returncode} at start; see {controller_log}")
        try:
            with Client(sock, timeout_s=5.0) as c:
                if c.request("ping").ok:
                    return proc, sock
        except DaemonUnreachable:
            time.sleep(0.1)
    proc.kill()
    raise DemoFailed("scorbotd did not answer on its socket within 60 s")


def step(sock: Path, *argv: str) -> None:
    say("scorbotctl " + " ".join(argv))
    code = cli.main([*argv, "--socket", str(sock)])
    if code != 0:
        raise DemoFailed(f"'scorbotctl {' '.join(argv)}' exited with {code}")


def run_demo(controller: str, trajectory: str, keep: Path | None) -> int:
    workdir = keep or Path(tempfile.mkdtemp(prefix="scorbot-demo-"))
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        _run_demo(controller, trajectory, workdir)
    except BaseException:
        say(f"the work directory {workdir} is kept (runs and scorbotd.log)")
        raise
    if keep is None:
        shutil.rmtree(workdir, ignore_errors=True)
        say(f"removed the work directory {workdir} (python -m daemon.demo --keep DIR keeps the runs and the log)")
    else:
        say(f"runs and log kept in {workdir}")
    return 0


def _run_demo(controller: str, trajectory: str, workdir: Path) -> None:
    log_path = workdir / "scorbotd.log"
    say(f"starting scorbotd on the loopback plant: a simulation of the arm (work dir {workdir}, log {log_path})")
    proc, sock = start_daemon(workdir, log_path)
    try:
        step(sock, "status")
        step(sock, "start")
        say("homing every joint on its switch (shoulder, elbow, base): about half a minute")
        step(sock, "home", "--wait")
        say(f"tracking '{trajectory}' with {controller} in real time (the paper scenario lasts 45 s); 'ours' below "
            "is this simulated run, 'Table 1' the article's experiment on the real arm, ratio = ours / Table 1")
        step(sock, "run", trajectory, "--controller", controller, "--wait")
        say("the recorded runs: the homing record (kind homing: where each switch was found) and the tracking run")
        step(sock, "runs")
        step(sock, "stop")
    finally:
        say("SIGTERM to scorbotd")
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise DemoFailed("scorbotd did not stop within 60 s of SIGTERM") from None
    if code != 0:
        raise DemoFailed(f"scorbotd exited with {code} after SIGTERM; see {log_path}")
    say("scorbotd stopped cleanly")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m daemon.demo", description=__doc__.splitlines()[0])
    p.add_argument("--controller", choices=("dhp", "pd", "mnn"), default="dhp")
    p.add_argument("--trajectory", default="paper", help="shipped name or YAML file (default: paper)")
    p.add_argument("--keep", type=Path, help="work directory to keep (default: a new temporary one)")
    args = p.parse_args(argv)
    try:
        return run_demo(args.controller, args.trajectory, args.keep)
    except DemoFailed as exc:
        print(f"[demo] FAILED: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("[demo] interrupted", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
