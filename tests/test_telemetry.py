"""Telemetry: the run directory layout, completeness after a fault and after shutdown, reading back."""
from __future__ import annotations

import json

import numpy as np
import pytest

from support.daemon_rig import DaemonRig, short_move

from controller.indices import quality_indices
from daemon.loop import LoopConfig
from daemon.safety import State
from daemon.telemetry import FIELDS, TelemetryError, list_runs, load_run, run_indices


def _rig(tmp_path, **kw):
    return DaemonRig(run_root=tmp_path, loop=LoopConfig(gc_freeze=False, telemetry_chunk_cycles=50,
                                                        telemetry_buffer_cycles=200), **kw)


def test_a_run_that_faults_is_complete_on_disk(tmp_path):
    rig = _rig(tmp_path)
    try:
        assert rig.request("start").ok
        reply = rig.request("run", trajectory=short_move(rig), controller="pd")
        assert reply.ok
        first = rig.loop.cycle_count
        run_dir = reply.data["run_dir"]
        rig.cycles(173)
        rig.sim.faults.jump(1, 5000)
        rig.cycles(1)
        assert rig.state is State.FAULT
        last = rig.loop.cycle_count
        rig.cycles(10)                              # not recorded: the run ended with the fault
        rig.loop.drain_telemetry()
    finally:
        rig.close()
    run = load_run(run_dir)
    n = len(run.data["cycle"])
    assert n == last - first + 1 == run.result["samples"]
    assert list(run.data["cycle"]) == list(range(first, last + 1))
    assert run.result["end_reason"] == "fault: encoder_jump"
    assert run.result["faults"][0]["kind"] == "encoder_jump"
    assert set(run.data) == set(FIELDS)
    assert run.data["q"].shape == (n, 3) and run.data["state"][-1] == int(State.FAULT)
    assert run.header["trajectory"] == "short" and run.header["controller"] == "pd"
    assert sorted(p.name for p in run.path.glob("telemetry-*.npz"))[0] == "telemetry-0000.npz"
    assert run.result["records_lost"] == 0


def test_shutdown_mid_run_flushes_every_record_and_stops_in_a_controlled_way(tmp_path):
    rig = _rig(tmp_path)
    try:
        assert rig.request("start").ok
        reply = rig.request("run", trajectory=short_move(rig), controller="pd")
        first = rig.loop.cycle_count
        rig.cycles(150)
        rig.loop.request_shutdown()
        rig.loop.run()                               # returns once stopped, zeroed and flushed
        assert rig.loop.finished and rig.state is State.DISABLED
        assert rig.sim.applied == (0.0, 0.0, 0.0)
        end = rig.loop.cycle_count
    finally:
        rig.close()
    run = load_run(reply.data["run_dir"])
    assert run.result["end_reason"] == "shutdown"
    assert run.data["cycle"][0] == first and len(run.data["cycle"]) == run.result["samples"]
    assert run.data["cycle"][-1] <= end
    phases = set(run.data["phase"].tolist())
    assert {1, 2, 3} <= phases                      # approach, trajectory, stopping


def test_indices_from_the_directory_equal_the_result_and_the_status(tmp_path):
    rig = _rig(tmp_path)
    try:
        assert rig.request("start").ok
        reply = rig.request("run", trajectory=short_move(rig), controller="pd")
        rig.run_until(lambda: rig.loop.status().run is None, 1000)
        rig.loop.drain_telemetry()
        rig.cycles(1)
        status = rig.loop.status()
    finally:
        rig.close()
    run = load_run(reply.data["run_dir"])
    idx = run_indices(run)
    assert run.result["end_reason"] == "finished"
    assert run.result["indices"] == idx.as_dict()
    assert status.last_result.indices == idx.as_dict()
    sel = run.data["phase"] == 2
    assert idx == quality_indices(run.data["e"][sel], run.data["s"][sel])
    assert [r.path.name for r in list_runs(tmp_path)] == [run.path.name]
    assert json.loads((run.path / "header.json").read_text())["config"]["loop"]["period_s"] == 0.01


def test_a_refused_run_leaves_no_directory(tmp_path):
    rig = _rig(tmp_path)
    try:
        reply = rig.request("run", trajectory=short_move(rig), controller="pd")   # DISABLED
        assert not reply.ok and "start" in reply.message
        rig.loop.drain_telemetry()
        assert list(tmp_path.iterdir()) == []
    finally:
        rig.close()


def test_load_run_names_what_is_wrong(tmp_path):
    with pytest.raises(TelemetryError, match="not a run directory"):
        load_run(tmp_path / "missing")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "header.json").write_text("{not json")
    with pytest.raises(TelemetryError, match="not valid JSON"):
        load_run(tmp_path / "bad")
    assert list_runs(tmp_path) == []


def _stuck_disk(rig: DaemonRig):
    """Make the rig's telemetry writer hang on its next chunk until the returned event is set."""
    import threading

    release = threading.Event()
    session_cls = type(rig.loop.last_session)
    save_chunk = session_cls._save_chunk

    def stuck(self, data, number):
        release.wait()
        save_chunk(self, data, number)

    session_cls._save_chunk = stuck
    return release, lambda: setattr(session_cls, "_save_chunk", save_chunk)


def test_shutdown_with_a_stuck_writer_is_bounded_and_says_what_was_not_written(tmp_path, monkeypatch):
    import daemon.loop as loop_module

    monkeypatch.setattr(loop_module, "SHUTDOWN_DRAIN_S", 0.05)
    monkeypatch.setattr(loop_module, "WRITER_STOP_S", 0.05)
    rig = _rig(tmp_path)
    assert rig.request("start").ok
    reply = rig.request("run", trajectory=short_move(rig), controller="pd")
    release, restore = _stuck_disk(rig)
    try:
        rig.cycles(20)
        rig.loop.request_shutdown()
        rig.run_until(lambda: rig.loop.finished, 300)        # finishes although nothing was written
        rig.close()
        assert rig.sim.enabled == (False, False, False)
        errors = rig.loop.writer_errors
        assert errors and "not written" in errors[0] and reply.data["run_dir"] in errors[0]
    finally:
        restore()
        release.set()


def test_writer_stop_waits_for_the_queue_when_the_disk_is_well(tmp_path):
    rig = _rig(tmp_path)
    assert rig.request("start").ok
    reply = rig.request("run", trajectory=short_move(rig), controller="pd")
    rig.cycles(120)
    rig.close()
    assert rig.loop.writer_errors == []
    assert len(load_run(reply.data["run_dir"]).data["cycle"]) >= 120
