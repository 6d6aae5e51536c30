"""The telemetry writer on a failing disk (an injected OSError in the writer thread): degraded
health, one log line per errno, retries with back-off, catch-up in order, the outbox bound and
its drop count, the result's telemetry section; and the pure pieces of the operator's view
(daemon/run_outcome.py, the status line).  The same on a real full / read-only filesystem,
through real daemon processes: tests/test_telemetry_disk.py."""
from __future__ import annotations

import errno
import os
import threading

import pytest
from structlog.testing import capture_logs

from support.daemon_rig import DaemonRig, short_move

from daemon import cli_format
from daemon.loop import LoopConfig
from daemon.run_outcome import cut_short_note, telemetry_problem, with_final_result
from daemon.telemetry import Session, load_run


class FailingDisk:
    """Makes every chunk and result write of the writer raise ``OSError(code)`` while ``failing``."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.code: int | None = None
        self.tries = 0
        self._lock = threading.Lock()
        save_chunk, save_result = Session._save_chunk, Session._save_result

        def chunk(session, data, number):
            self._maybe_fail()
            return save_chunk(session, data, number)

        def result(session, res):
            self._maybe_fail()
            return save_result(session, res)

        monkeypatch.setattr(Session, "_save_chunk", chunk)
        monkeypatch.setattr(Session, "_save_result", result)

    def _maybe_fail(self) -> None:
        with self._lock:
            code = self.code
            if code is not None:
                self.tries += 1
        if code is not None:
            raise OSError(code, os.strerror(code))


def _rig(tmp_path, buffer_cycles: int = 400):
    return DaemonRig(run_root=tmp_path, loop=LoopConfig(gc_freeze=False, telemetry_chunk_cycles=50,
                                                        telemetry_buffer_cycles=buffer_cycles))


def _wait(cond, what: str) -> None:
    done = threading.Event()
    for _ in range(600):                     # polls of 50 ms: a bound on a loaded machine, not a timing test
        if cond():
            return
        done.wait(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_enospc_mid_run_is_degraded_then_caught_up_in_order(tmp_path, monkeypatch):
    disk = FailingDisk(monkeypatch)
    rig = _rig(tmp_path)
    writer = rig.loop.telemetry_writer
    try:
        assert rig.request("start").ok
        reply = rig.request("run", trajectory=short_move(rig), controller="pd")
        rig.cycles(60)                                   # chunk 0 written while the disk is well
        rig.loop.drain_telemetry()
        with capture_logs() as logs:
            disk.code = errno.ENOSPC
            rig.cycles(120)                              # chunks 1 and 2 fail
            _wait(lambda: writer.health().degraded, "the writer to report the failure")
            health = writer.health()
            assert health.errno_name == "ENOSPC" and reply.data["run_dir"] in health.path
            assert "No space left on device" in health.error and health.records_waiting >= 50
            _wait(lambda: disk.tries >= 3, "retries")   # it keeps trying, with back-off
            rig.run_until(lambda: rig.loop.status().run is None, 2000)
            _wait(lambda: writer.final_result(reply.data["run_dir"]) is not None, "the final result")
            unwritten = writer.final_result(reply.data["run_dir"])
            assert unwritten["telemetry"]["written"] is False and unwritten["indices"]
            assert unwritten["telemetry"]["unwritten_records"] > 0
            assert "result.json not written" in telemetry_problem(unwritten)
            disk.code = None
            assert rig.loop.drain_telemetry(30.0)
        failed = [e for e in logs if e["event"] == "telemetry_write_failed"]
        assert len(failed) == 1 and failed[0]["errno"] == errno.ENOSPC and failed[0]["error"] == "ENOSPC"
        assert reply.data["run_dir"] in failed[0]["path"]
        assert [e["event"] for e in logs if e["event"] == "telemetry_recovered"] == ["telemetry_recovered"]
        health = writer.health()
        assert not health.degraded and health.records_waiting == 0 and health.records_dropped == 0
    finally:
        rig.close()
    run = load_run(reply.data["run_dir"])
    tel = run.result["telemetry"]
    assert tel["written"] and not tel["complete"] and tel["records_dropped"] == 0
    assert any("ENOSPC" in e for e in tel["write_errors"])
    n = len(run.data["cycle"])
    assert n == run.result["samples"]                    # every record reached the disk, in order
    assert list(run.data["cycle"]) == list(range(int(run.data["cycle"][0]), int(run.data["cycle"][0]) + n))
    assert "every record was written after the disk recovered" in telemetry_problem(run.result)
    assert writer.final_result(reply.data["run_dir"])["telemetry"]["written"] is True


def test_a_disk_that_stays_read_only_drops_past_the_bound_and_counts_it(tmp_path, monkeypatch):
    disk = FailingDisk(monkeypatch)
    rig = _rig(tmp_path, buffer_cycles=100)             # the outbox holds 100 records (2 chunks)
    writer = rig.loop.telemetry_writer
    try:
        assert rig.request("start").ok
        reply = rig.request("run", trajectory=short_move(rig), controller="pd")
        disk.code = errno.EACCES
        rig.run_until(lambda: rig.loop.status().run is None, 2000)
        _wait(lambda: writer.final_result(reply.data["run_dir"]) is not None, "the final result")
        result = writer.final_result(reply.data["run_dir"])
        tel = result["telemetry"]
        assert tel["written"] is False and tel["records_dropped"] == result["samples"] - 100 > 0
        health = writer.health()
        assert health.degraded and health.errno_name == "EACCES" and health.records_waiting == 100
        assert health.records_dropped == tel["records_dropped"]
        problem = telemetry_problem(result)
        assert "EACCES" in problem and f"{tel['records_dropped']} records dropped" in problem
        assert "DEGRADED" in cli_format.format_telemetry(health.to_dict())
        disk.code = None                                 # writable again: the kept 100 and result.json
        assert rig.loop.drain_telemetry(30.0)
    finally:
        rig.close()
    run = load_run(reply.data["run_dir"])
    assert len(run.data["cycle"]) == 100 and run.result["telemetry"]["records_dropped"] == result["samples"] - 100
    assert run.result["indices"] == result["indices"]   # over every record the loop made


def test_stop_with_a_disk_that_still_fails_says_what_was_not_written(tmp_path, monkeypatch):
    disk = FailingDisk(monkeypatch)
    rig = _rig(tmp_path)
    assert rig.request("start").ok
    reply = rig.request("run", trajectory=short_move(rig), controller="pd")
    disk.code = errno.EIO
    rig.cycles(80)
    rig.close()                                          # stop(): one last try, then the report
    errors = rig.loop.writer_errors
    assert any("EIO" in e for e in errors)
    assert any("not written" in e and "the disk still fails" in e and reply.data["run_dir"] in e for e in errors)


def test_the_operators_view_of_a_result():
    loop_result = {"trajectory": "short", "controller": "pd", "end_reason": "estop: operator_estop",
                   "indices": {}, "samples": 10, "run_dir": "/r/x"}
    assert with_final_result(loop_result, None)["final"] is False
    final = {"samples": 1391, "indices": {"e_max": [1.0, 2.0, 3.0]},
             "telemetry": {"complete": True, "written": True, "write_errors": []}}
    merged = with_final_result(loop_result, final)
    assert merged["final"] and merged["samples"] == 1391 and merged["indices"]["e_max"] == [1.0, 2.0, 3.0]
    assert telemetry_problem(merged) is None and with_final_result(None, final) is None
    assert cut_short_note({"end_reason": "interrupted", "cut_short_at_s": 12.345, "samples": 1234}) == \
        "cut short at t = 12.35 s (1234 samples saved)"
    assert cut_short_note({"end_reason": "finished"}) is None
    assert cli_format.format_telemetry({"degraded": False, "records_dropped": 0}) == "ok"



def _recorded_run(tmp_path, chunks: int):
    """A run directory as a killed daemon leaves it: header.json and ``chunks`` chunk files of 50
    records (trajectory phase), no result.json; and its still-open session."""
    import numpy as np

    from daemon.telemetry import PHASE_TRAJECTORY, TelemetryWriter

    writer = TelemetryWriter(tmp_path, chunk_cycles=50, buffer_cycles=200)
    session = writer.begin("short", "pd", {}, k=0, m=0)
    for i in range(chunks * 50):
        session.record({"t_s": 0.5 + 0.01 * i, "cycle": 100 + i, "phase": PHASE_TRAJECTORY,
                        "e": np.full(3, 0.001 * (i % 7)), "s": np.full(3, 0.002)})
    return session


def test_a_run_without_result_is_closed_as_interrupted_unless_someone_records_into_it(tmp_path):
    from daemon.interrupted_runs import close_interrupted_runs

    session = _recorded_run(tmp_path, chunks=3)
    assert close_interrupted_runs(tmp_path) == []            # locked: its daemon is still recording
    session.release_dir_lock()                               # as the kernel does when it dies
    chunk = sorted(session.run_dir.glob("telemetry-*.npz"))[-1]
    chunk.write_bytes(chunk.read_bytes()[:100])              # a write the kill cut off
    (session.run_dir / "telemetry-0003.npz.tmp").write_bytes(b"half")
    with capture_logs() as logs:
        [closed] = close_interrupted_runs(tmp_path)
    result = closed.result
    assert result["end_reason"] == "interrupted" and result["samples"] == 100
    assert result["last_record_cycle"] == 199 and result["cut_short_at_s"] == pytest.approx(0.99)
    assert result["unreadable_chunks"] == ["telemetry-0002.npz"]
    assert (session.run_dir / "telemetry-0002.npz.unreadable").exists()     # kept, out of the way
    assert result["indices"] is not None and not list(session.run_dir.glob("*.tmp"))
    assert load_run(session.run_dir).result == result      # on disk
    assert [e["event"] for e in logs] == ["run_cut_short"] and logs[0]["run"] == str(session.run_dir)
    assert cut_short_note(result) == "cut short at t = 0.99 s (100 samples saved)"
    assert close_interrupted_runs(tmp_path) == []            # closed once
    from daemon.telemetry import list_runs

    [summary] = list_runs(tmp_path)
    assert summary.end_reason == "interrupted" and summary.note == cut_short_note(result)


def test_load_run_names_a_truncated_chunk_instead_of_raising_a_zip_error(tmp_path):
    from daemon.telemetry import TelemetryError

    session = _recorded_run(tmp_path, chunks=1)
    [chunk] = session.run_dir.glob("telemetry-*.npz")
    chunk.write_bytes(chunk.read_bytes()[:100])
    with pytest.raises(TelemetryError, match="telemetry-0000.npz: cannot read the chunk"):
        load_run(session.run_dir)


def test_runs_lists_a_run_that_records_now_apart_from_one_its_daemon_left(tmp_path):
    from daemon.telemetry import list_runs

    session = _recorded_run(tmp_path, chunks=1)
    [summary] = list_runs(tmp_path)
    assert summary.end_reason is None and summary.note == "recording now"
    session.release_dir_lock()
    [summary] = list_runs(tmp_path)
    assert summary.end_reason is None and "closed as cut short at its next start" in summary.note
