"""Nothing lost in silence, through real scorbotd processes on the loopback plant: the run
directory fills up (ENOSPC) or turns read-only mid-run; ``run --wait`` exits 1 naming the
errno and path, ``status`` says telemetry degraded with records waiting, the log has one line
per errno, and once the disk takes writes again the writer catches up and result.json says what
happened.

Two variants, each its own test so the report shows which ran:
- ``real``: a 4 MiB tmpfs (ENOSPC by filling it) and a read-only bind mount over the run
  directory (EROFS; chmod would not stop root).  Skipped when this host does not let the test
  mount (not root, no CAP_SYS_ADMIN).
- ``injected``: the daemon started through tests/support/disk_fault_daemon.py, whose telemetry
  writes raise OSError(ENOSPC) and OSError(EACCES) on demand.  Always runs.
"""
from __future__ import annotations

import os
import subprocess
import threading
from collections.abc import Callable
from pathlib import Path

import pytest

from daemon.telemetry import load_run
from test_cli import SHORT, Daemon, ctl

pytestmark = pytest.mark.slow
#: Small chunks: a 2.3 s run writes five, so a fault mid-run always hits some.
CHUNKS = ("--set", "loop.telemetry_chunk_cycles=50")


def _mount(*args: str) -> None:
    subprocess.run(["mount", *args], check=True, capture_output=True, text=True, timeout=30)


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True, timeout=30)


def disrupted_run(d: Daemon, short_file: Path, break_disk: Callable[[], None], mend_disk: Callable[[], None],
                  errno_name: str) -> None:
    """A run whose disk breaks once it is under way: what the operator sees, then the catch-up."""
    outcome: dict[str, tuple[int, str, str]] = {}
    waiter = threading.Thread(target=lambda: outcome.update(r=ctl(d, "run", str(short_file), "--controller", "pd",
                                                                  "--wait")))
    waiter.start()
    d.wait_until(lambda: d.status()["run"] is not None, "the run to start")
    run_dir = d.status()["run"]["run_dir"]
    break_disk()
    waiter.join(timeout=300)
    code, out, err = outcome["r"]
    assert code == 1, (out, err)
    assert "run short with pd: finished" in out and "Table 1" in out      # the final result, indices too
    assert "telemetry incomplete" in err and errno_name in err and run_dir in err
    status = d.status()
    tel = status["telemetry"]
    assert tel["degraded"] and tel["errno_name"] == errno_name and run_dir in tel["path"]
    assert tel["records_waiting"] > 0 and tel["records_dropped"] == 0
    assert status["last_result"]["final"] and status["last_result"]["telemetry"]["written"] is False
    code, text, _ = ctl(d, "status")
    assert code == 0 and "telemetry  DEGRADED" in text and errno_name in text
    mend_disk()
    d.wait_until(lambda: (lambda t: not t["degraded"] and t["records_waiting"] == 0)(d.status()["telemetry"]),
                 "the writer to catch up")
    run = load_run(run_dir)
    assert run.result["end_reason"] == "finished" and len(run.data["cycle"]) == run.result["samples"]
    assert any(errno_name in e for e in run.result["telemetry"]["write_errors"])
    assert d.status()["last_result"]["telemetry"]["written"] is True
    failed = [e for e in d.log_events() if e["event"] == "telemetry_write_failed" and e["error"] == errno_name]
    assert len(failed) == 1 and run_dir in failed[0]["path"], failed          # logged once, path and errno
    code, listing, _ = ctl(d, "runs")
    assert "telemetry incomplete" in listing


@pytest.fixture
def short_file(tmp_path: Path) -> Path:
    path = tmp_path / "short.yaml"
    path.write_text(SHORT)
    return path


def test_real_full_and_read_only_filesystem(tmp_path: Path, short_file: Path) -> None:
    runs = tmp_path / "runs"
    runs.mkdir()
    try:
        _mount("-t", "tmpfs", "-o", "size=4m", "tmpfs", str(runs))
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"cannot mount a tmpfs here ({getattr(exc, 'stderr', exc)}); test_injected_disk_faults "
                    "covers the same with an injected OSError")
    print("disk fault variant: real 4 MiB tmpfs (ENOSPC) and read-only bind mount (EROFS)")
    filler = runs / "filler"
    try:
        d = Daemon(tmp_path, *CHUNKS)
        try:
            assert ctl(d, "start")[0] == 0

            def fill() -> None:
                with open(filler, "wb") as f:
                    try:
                        while True:
                            f.write(b"\0" * 65536)
                            f.flush()
                    except OSError:
                        pass

            disrupted_run(d, short_file, fill, filler.unlink, "ENOSPC")
            disrupted_run(d, short_file, lambda: (_mount("--bind", str(runs), str(runs)),
                                                  _mount("-o", "remount,bind,ro", str(runs))),
                          lambda: _umount(runs), "EROFS")
            assert ctl(d, "stop")[0] == 0
        finally:
            assert d.stop() == 0, d.log()
    finally:
        _umount(runs)
        _umount(runs)


def test_injected_disk_faults(tmp_path: Path, short_file: Path) -> None:
    print("disk fault variant: injected OSError (ENOSPC, EACCES) in the daemon's telemetry writes")
    control = tmp_path / "disk-fault"
    d = Daemon(tmp_path, *CHUNKS, env={"TEST_DISK_FAULT_FILE": str(control)},
               launcher=(os.path.join("tests", "support", "disk_fault_daemon.py"),))
    try:
        assert ctl(d, "start")[0] == 0
        for name in ("ENOSPC", "EACCES"):
            disrupted_run(d, short_file, lambda n=name: control.write_text(n), control.unlink, name)
        assert ctl(d, "stop")[0] == 0
    finally:
        assert d.stop() == 0, d.log()
