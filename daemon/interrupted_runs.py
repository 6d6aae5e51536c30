"""Runs cut short: at start, scorbotd closes every run directory that has no result.json.

A daemon killed mid-run (SIGKILL, power loss, OOM) leaves header.json and the chunks written so
far, but no result.json.  :func:`close_interrupted_runs` writes one for each such directory
that no live process is recording into (daemon/locks.py): ``end_reason`` "interrupted", the
samples saved, the loop time and cycle of the last saved record, ``cut_short_at_s`` (the last
record's time after the run's first record [s]) and the indices over the saved trajectory
records.  A chunk it cannot read (cut off by the kill: older runs, written before chunks were
renamed into place) is renamed ``*.unreadable`` and named in the result, so the rest can be
read back.  ``scorbotctl runs``, ``report`` and the figures show "cut short at t = ..." beside
such a run's indices (daemon/run_outcome.py).
"""
from __future__ import annotations

import datetime as _dt
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import structlog

from controller.indices import quality_indices
from daemon.locks import directory_in_use
from daemon.run_outcome import INTERRUPTED
from daemon.telemetry import FORMAT_VERSION, PHASE_TRAJECTORY, TelemetryError, read_json, write_json

log = structlog.get_logger("scorbotd.runs")


@dataclass(frozen=True)
class ClosedRun:
    """One run directory closed as interrupted (``result`` is what result.json now holds)."""

    path: Path
    result: dict[str, Any]


def close_interrupted_runs(run_root: Path, *, now: _dt.datetime | None = None) -> list[ClosedRun]:
    """Write result.json for every run under ``run_root`` without one (oldest first) and log
    each; a directory that cannot be read or written is logged and left as it is.  Never raises
    for a run's content: a broken run must not keep the daemon from starting."""
    if not run_root.is_dir():
        return []
    closed = []
    for d in sorted(p for p in run_root.iterdir() if p.is_dir()):
        if (d / "result.json").exists() or not (d / "header.json").exists() or directory_in_use(d):
            continue
        try:
            result = interrupted_result(d, now=now)
            write_json(d / "result.json", result)
        except (OSError, TelemetryError) as exc:
            log.warning("run_not_closed", run=str(d), error=str(exc),
                        detail="a run without result.json could not be closed as interrupted")
            continue
        for name in result["unreadable_chunks"]:   # kept, but out of load_run's way: report reads the rest
            try:
                (d / name).rename(d / f"{name}.unreadable")
            except OSError:
                pass
        for tmp in d.glob("*.tmp"):        # a write the kill cut off
            try:
                tmp.unlink()
            except OSError:
                pass
        log.warning("run_cut_short", run=str(d), samples=result["samples"], cut_short_at_s=result["cut_short_at_s"],
                    last_record_cycle=result["last_record_cycle"], unreadable_chunks=result["unreadable_chunks"],
                    detail="the daemon that recorded it ended without writing its result")
        closed.append(ClosedRun(d, result))
    return closed


def interrupted_result(run_dir: Path, *, now: _dt.datetime | None = None) -> dict[str, Any]:
    """The result.json of an interrupted run from the chunks on disk (an unreadable chunk, such
    as one the kill cut off, is skipped and named).

    Raises:
        TelemetryError: header.json is unreadable or of another format.
    """
    header = read_json(run_dir / "header.json")
    if header.get("format") != FORMAT_VERSION:
        raise TelemetryError(f"{run_dir}: header format {header.get('format')!r}, this version reads {FORMAT_VERSION}")
    t_s, cycles, e2, s2, unreadable = [], [], [], [], []
    notes: list[str] = []
    for f in sorted(run_dir.glob("telemetry-*.npz")):
        try:
            with np.load(f, allow_pickle=False) as z:
                t_s.append(z["t_s"])
                cycles.append(z["cycle"])
                sel = z["phase"] == PHASE_TRAJECTORY
                e2.append(z["e"][sel])
                s2.append(z["s"][sel])
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
            unreadable.append(f.name)
            notes.append(f"{f.name} unreadable ({exc}): renamed {f.name}.unreadable, not counted")
    t = np.concatenate(t_s) if t_s else np.zeros(0)
    cyc = np.concatenate(cycles) if cycles else np.zeros(0, dtype=np.int64)
    e = np.concatenate(e2) if e2 else np.zeros((0, 3))
    s = np.concatenate(s2) if s2 else np.zeros((0, 3))
    indices = None
    if len(e):
        try:
            indices = quality_indices(e, s).as_dict()
        except ValueError as exc:
            notes.append(f"no indices: {exc}")
    stamp = (now or _dt.datetime.now()).isoformat()
    return {
        "format": FORMAT_VERSION, "end_reason": INTERRUPTED, "trajectory": header.get("trajectory"),
        "controller": header.get("controller"), "faults": [], "indices": indices, "samples": int(len(t)),
        "trajectory_samples": int(len(e)), "records_lost": None, "chunks": len(t_s),
        "last_record_time_s": float(t[-1]) if len(t) else None,
        "last_record_cycle": int(cyc[-1]) if len(cyc) else None,
        "cut_short_at_s": float(t[-1] - t[0]) if len(t) else None,
        "unreadable_chunks": unreadable, "closed_at": stamp, "notes": notes,
        "telemetry": {"complete": False, "written": True, "records_dropped": 0, "records_lost": 0,
                      "unwritten_records": 0,
                      "write_errors": ["the daemon ended before writing result.json; "
                                       "records after the last saved chunk are lost"]},
    }
