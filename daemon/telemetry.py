"""Per-cycle telemetry: a bounded in-memory buffer, a writer thread, and reading runs back.

Layout (docs/architecture.md, "Telemetry"): a run directory
``<run_root>/<YYYYmmdd-HHMMSS>-<trajectory>-<controller>/`` holds ``header.json``,
``telemetry-0000.npz``, ``telemetry-0001.npz``, ... (chunks of :data:`FIELDS`, first axis =
cycle) and ``result.json`` (how the run ended, the quality indices over ``phase == 2``, the
sample count).

The control loop only writes rows into preallocated numpy arrays (:meth:`Session.record`); a
full chunk is handed to the writer thread over a queue, and the writer hands the buffer back
for reuse.  The pool holds ``buffer_cycles // chunk_cycles`` chunk buffers: if the writer falls
that far behind, the loop either waits for a buffer (on a clock that does not sleep, where no
deadline exists) or counts the lost records in ``result.json`` (never blocks the real-time loop).
On fault, stop or shutdown the partial chunk is flushed before ``result.json``: nothing recorded
is lost.
"""
from __future__ import annotations

import datetime as _dt
import json
import math
import platform
import queue
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import structlog

from controller.indices import QualityIndices, quality_indices
from daemon.cycle_timing import run_timing
from daemon.thread_names import named

log = structlog.get_logger("scorbotd.telemetry")

FORMAT_VERSION = 1

#: Phase codes of the ``phase`` field.
PHASE_HOLD, PHASE_APPROACH, PHASE_TRAJECTORY, PHASE_STOPPING, PHASE_HOMING = 0, 1, 2, 3, 4

_VEC_FIELDS = ("q", "qd", "q_d", "qd_d", "qdd_d", "e", "e2", "s", "u_ctrl", "u", "U_A", "U_PD", "U_S", "U_D",
               "actor_error", "critic_error")
#: Field name -> (per-row shape marker, dtype); "k" and "m" are the controller's sizes.
FIELDS: dict[str, tuple[tuple[int | str, ...], str]] = {
    "t_s": ((), "f8"), "cycle": ((), "i8"), "state": ((), "i1"), "phase": ((), "i1"),
    **{name: ((3,), "f8") for name in _VEC_FIELDS},
    "iterations": ((), "i2"), "weight_norms": (("k",), "f8"), "weights": (("m",), "f8"),
    "load": ((), "?"), "lateness_s": ((), "f8"), "exec_s": ((), "f8"),
}


#: The float fields every cycle writes, in this order, as one row of :attr:`ChunkBuffer.rows`
#: (one numpy assignment a cycle instead of one per field).
ROW_FIELDS: tuple[str, ...] = ("t_s", *_VEC_FIELDS, "lateness_s", "exec_s")
_ROW_WIDTHS: tuple[int, ...] = tuple(int(FIELDS[name][0][0]) if FIELDS[name][0] else 1 for name in ROW_FIELDS)


class TelemetryError(ValueError):
    """A run directory is missing, incomplete or not in this format."""


class ChunkBuffer(dict):
    """One chunk's arrays, field name -> array (first axis = cycle).  The fields of
    :data:`ROW_FIELDS` are column views of ``rows`` (n, width), so a cycle can fill all of them
    with ``rows[i] = [t_s, q1, q2, q3, qd1, ...]`` in that order; the others are arrays of their own."""

    rows: np.ndarray


def _alloc(n: int, k: int, m: int) -> ChunkBuffer:
    rows = np.zeros((n, sum(_ROW_WIDTHS)))
    views, col = {}, 0
    for name, width in zip(ROW_FIELDS, _ROW_WIDTHS):
        views[name] = rows[:, col] if not FIELDS[name][0] else rows[:, col:col + width]
        col += width
    out = ChunkBuffer()
    for name, (shape, dtype) in FIELDS.items():   # keys in FIELDS order, as the files list them
        if name in views:
            out[name] = views[name]
        else:
            dims = tuple(k if d == "k" else m if d == "m" else d for d in shape)
            out[name] = np.zeros((n, *dims), dtype=dtype)
    out.rows = rows
    return out


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "run"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return repr(obj)


def _write_json(path: Path, data: dict[str, Any]) -> None:
    """Write strict JSON (non-finite floats become null) atomically (tmp file + rename)."""
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_finite(data), indent=1, default=_json_default, allow_nan=False), encoding="utf-8")
    tmp.replace(path)


def _finite(data: Any) -> Any:
    if isinstance(data, float):
        return data if math.isfinite(data) else None
    if isinstance(data, dict):
        return {k: _finite(v) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [_finite(v) for v in data]
    return data


class Session:
    """One recording: a run directory (or memory only) with its chunk buffers.

    Created by :meth:`TelemetryWriter.begin` in the caller's thread (allocation and directory
    creation happen there, not in the cycle).  The loop calls :meth:`record` once per cycle and
    :meth:`finish` once.
    """

    def __init__(self, writer: "TelemetryWriter", run_dir: Path | None, header: dict[str, Any],
                 k: int, m: int, chunk_cycles: int, pool_chunks: int, keep: bool, block_when_full: bool) -> None:
        self.writer = writer
        self.run_dir = run_dir
        self.header = header
        self.k, self.m = k, m
        self.chunk_cycles = chunk_cycles
        self.keep = keep
        self.block_when_full = block_when_full
        self._pool: queue.SimpleQueue[ChunkBuffer] = queue.SimpleQueue()
        for _ in range(max(1, pool_chunks)):
            self._pool.put(_alloc(chunk_cycles, k, m))
        self._buf: ChunkBuffer | None = self._pool.get()
        self._i = 0
        self._chunk_no = 0
        self.records = 0
        self.records_lost = 0
        self.finished = False
        #: Set by the writer thread once result.json is written (or computed, without a run_dir).
        self.result: dict[str, Any] | None = None
        self.kept: list[dict[str, np.ndarray]] = []
        self._e2: list[np.ndarray] = []   # e rows of phase 2 (writer thread only)
        self._s2: list[np.ndarray] = []
        self._timing: list[np.ndarray] = []   # (lateness_s, exec_s) rows of every chunk (writer thread only)

    # -- loop thread -----------------------------------------------------------------------
    def row(self) -> tuple[ChunkBuffer, int] | None:
        """The buffer and row index to fill for this cycle, or None when the record is lost."""
        if self._buf is None:
            try:
                self._buf = self._pool.get(block=self.block_when_full, timeout=10.0 if self.block_when_full else None)
            except queue.Empty:
                self.records_lost += 1
                return None
        return self._buf, self._i

    def commit(self) -> None:
        """The row returned by :meth:`row` is complete."""
        self._i += 1
        self.records += 1
        if self._i >= self.chunk_cycles:
            self._flush()

    def record(self, values: dict[str, Any]) -> None:
        """Write one cycle's values (field name -> scalar or row); missing fields stay zero."""
        slot = self.row()
        if slot is None:
            return
        buf, i = slot
        for name, v in values.items():
            buf[name][i] = v
        self.commit()

    def finish(self, result: dict[str, Any]) -> None:
        """Flush the partial chunk and queue result.json (idempotent)."""
        if self.finished:
            return
        self.finished = True
        self._flush()
        self.writer.submit(("result", self, dict(result)))

    def _flush(self) -> None:
        if self._buf is None or self._i == 0:
            return
        self.writer.submit(("chunk", self, self._buf, self._i, self._chunk_no))
        self._chunk_no += 1
        self._buf, self._i = None, 0
        if not self.finished:
            try:
                self._buf = self._pool.get_nowait()
            except queue.Empty:
                self._buf = None

    # -- writer thread ------------------------------------------------------------------------
    def _write_chunk(self, buf: dict[str, np.ndarray], n: int, number: int) -> None:
        data = {name: arr[:n].copy() for name, arr in buf.items()}
        self.buffer_returned(buf)
        p2 = data["phase"] == PHASE_TRAJECTORY
        if p2.any():
            self._e2.append(data["e"][p2])
            self._s2.append(data["s"][p2])
        self._timing.append(np.stack([data["lateness_s"], data["exec_s"]]))
        if self.keep:
            self.kept.append(data)
        if self.run_dir is not None:
            np.savez(self.run_dir / f"telemetry-{number:04d}.npz", **data)

    def buffer_returned(self, buf: dict[str, np.ndarray]) -> None:
        self._pool.put(buf)

    def _write_result(self, result: dict[str, Any]) -> None:
        indices = None
        if self._e2:
            try:
                indices = quality_indices(np.concatenate(self._e2), np.concatenate(self._s2)).as_dict()
            except ValueError as exc:
                result.setdefault("notes", []).append(f"no indices: {exc}")
        timing = np.concatenate(self._timing, axis=1) if self._timing else np.zeros((2, 0))
        period = ((self.header.get("config") or {}).get("loop") or {}).get("period_s")
        result["loop_timing"] = run_timing(timing[0], timing[1], period)
        result.update({"format": FORMAT_VERSION, "indices": indices, "samples": self.records,
                       "records_lost": self.records_lost, "chunks": self._chunk_no,
                       "trajectory_samples": int(sum(len(a) for a in self._e2))})
        if self.run_dir is not None:
            _write_json(self.run_dir / "result.json", result)
        self.result = result

    def data(self) -> dict[str, np.ndarray]:
        """The kept records as one array per field (``keep=True`` sessions, after the writer drained)."""
        return _concat(self.kept, self.k, self.m)


class TelemetryWriter:
    """The writer thread and the factory of :class:`Session` objects.

    Args:
        run_root: where run directories go; None keeps nothing on disk.
        chunk_cycles: records per chunk file.
        buffer_cycles: records the in-memory pool holds (rounded up to whole chunks).
    """

    def __init__(self, run_root: Path | None, chunk_cycles: int, buffer_cycles: int) -> None:
        self.run_root = Path(run_root) if run_root is not None else None
        self.chunk_cycles = int(chunk_cycles)
        self.pool_chunks = max(2, -(-int(buffer_cycles) // self.chunk_cycles))
        self._q: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self.errors: list[str] = []
        self._pending = 0
        self._pending_runs: dict[str, int] = {}    # run directory -> jobs queued, not yet written
        self._idle = threading.Condition()

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=named(self._run, "telemetry-write"), name="telemetry-writer",
                                            daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Write everything queued, waiting at most ``timeout_s`` [s], then end the thread.

        Returns:
            False when the writer had not finished in time (a stuck disk): what was not written
            is logged and added to :attr:`errors`; the (daemon) thread is abandoned.
        """
        if self._thread is None:
            return True
        self._q.put(None)
        self._thread.join(timeout_s)
        alive = self._thread.is_alive()
        self._thread = None
        if alive:
            self.report_unwritten(f"stop waited {timeout_s:g} s")
        return not alive

    def unwritten(self) -> dict[str, int]:
        """Jobs queued but not yet written, per run directory ("memory" for sessions without one)."""
        with self._idle:
            return dict(self._pending_runs)

    def report_unwritten(self, why: str) -> None:
        """Log and record in :attr:`errors` what the writer has not written yet."""
        left = self.unwritten()
        if not left:
            return
        msg = (f"telemetry writer: {sum(left.values())} job(s) not written ({why}): "
               + ", ".join(f"{run} ({n})" for run, n in sorted(left.items())))
        self.errors.append(msg)
        log.warning("telemetry_not_flushed", why=why, jobs=sum(left.values()), runs=sorted(left))

    def drain(self, timeout_s: float = 30.0) -> bool:
        """Wait until every queued job is written (tests, simulate).  True when idle."""
        with self._idle:
            return self._idle.wait_for(lambda: self._pending == 0, timeout=timeout_s)

    def submit(self, job: tuple[Any, ...]) -> None:
        run = _run_key(job[1])
        with self._idle:
            self._pending += 1
            self._pending_runs[run] = self._pending_runs.get(run, 0) + 1
        if self._thread is None:      # not started: do it inline (never in a real-time loop)
            self._do(job)
        else:
            self._q.put(job)

    def begin(self, trajectory: str, controller: str, header: dict[str, Any], *, k: int, m: int,
              keep: bool = False, block_when_full: bool = False,
              now: Callable[[], _dt.datetime] = _dt.datetime.now) -> Session:
        """A new session; creates its run directory and writes header.json (caller's thread).

        Raises:
            OSError: the run directory cannot be created or written.
        """
        run_dir = None
        stamp = now()
        if self.run_root is not None:
            base = f"{stamp:%Y%m%d-%H%M%S}-{_safe(trajectory)}-{_safe(controller)}"
            self.run_root.mkdir(parents=True, exist_ok=True)
            for n in range(1, 1000):
                cand = self.run_root / (base if n == 1 else f"{base}-{n}")
                try:
                    cand.mkdir()
                except FileExistsError:
                    continue
                run_dir = cand
                break
            else:
                raise OSError(f"cannot find a free run directory name for {base} in {self.run_root}")
        full_header = {
            "format": FORMAT_VERSION, "start_time": stamp.isoformat(), "trajectory": trajectory,
            "controller": controller, **header,
            "versions": {"python": platform.python_version(), "numpy": np.__version__, "scorbot-dhp": _version()},
            "fields": {name: {"shape": ["n", *[k if d == "k" else m if d == "m" else d for d in shape]],
                              "dtype": dtype} for name, (shape, dtype) in FIELDS.items()},
        }
        if run_dir is not None:
            _write_json(run_dir / "header.json", full_header)
        return Session(self, run_dir, full_header, k, m, self.chunk_cycles, self.pool_chunks, keep, block_when_full)

    def discard(self, session: Session) -> None:
        """Drop a session that never recorded (its request was refused): its directory goes."""
        session.finished = True
        self.submit(("discard", session))

    def _run(self) -> None:
        while True:
            job = self._q.get()
            if job is None:
                return
            self._do(job)

    def _do(self, job: tuple[Any, ...]) -> None:
        try:
            kind, session = job[0], job[1]
            if kind == "chunk":
                session._write_chunk(job[2], job[3], job[4])
            elif kind == "discard":
                if session.run_dir is not None:
                    for f in session.run_dir.iterdir():
                        f.unlink()
                    session.run_dir.rmdir()
            else:
                session._write_result(job[2])
        except Exception as exc:  # a full disk must never stop the loop; report it instead
            self.errors.append(f"telemetry writer: {type(exc).__name__}: {exc}")
            if job[0] == "chunk":
                job[1].buffer_returned(job[2])
            elif job[0] == "result":
                job[1].result = {"error": str(exc), **job[2]}
        finally:
            run = _run_key(job[1])
            with self._idle:
                self._pending -= 1
                left = self._pending_runs.get(run, 1) - 1
                if left:
                    self._pending_runs[run] = left
                else:
                    self._pending_runs.pop(run, None)
                self._idle.notify_all()


def _run_key(session: Session) -> str:
    return str(session.run_dir) if session.run_dir is not None else "memory"


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("scorbot-dhp")
    except Exception:  # not installed (a source checkout): still record something
        return "unknown"


def _concat(chunks: list[dict[str, np.ndarray]], k: int, m: int) -> dict[str, np.ndarray]:
    if not chunks:
        return {name: arr[:0] for name, arr in _alloc(0, k, m).items()}
    return {name: np.concatenate([c[name] for c in chunks]) for name in chunks[0]}


# ------------------------------------------------------------------------------ reading back

@dataclass(frozen=True)
class Run:
    """A run directory read back: header, the concatenated fields, result (None if the run did not end)."""

    path: Path
    header: dict[str, Any]
    data: dict[str, np.ndarray]
    result: dict[str, Any] | None


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise TelemetryError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TelemetryError(f"{path}: not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise TelemetryError(f"{path}: expected a JSON object")
    return data


def load_run(path: str | Path) -> Run:
    """Read a run directory.

    Raises:
        TelemetryError: no header.json, a header of another format, a chunk that cannot be read
            or lacks a field.
    """
    p = Path(path)
    if not p.is_dir():
        raise TelemetryError(f"{p}: not a run directory")
    header = _read_json(p / "header.json")
    if header.get("format") != FORMAT_VERSION:
        raise TelemetryError(f"{p}: header format {header.get('format')!r}, this version reads {FORMAT_VERSION}")
    chunks = []
    for f in sorted(p.glob("telemetry-*.npz")):
        try:
            with np.load(f, allow_pickle=False) as z:
                chunk = {name: z[name] for name in z.files}
        except (OSError, ValueError) as exc:
            raise TelemetryError(f"{f}: cannot read the chunk: {exc}") from exc
        missing = sorted(set(FIELDS) - set(chunk))
        if missing:
            raise TelemetryError(f"{f}: missing fields {', '.join(missing)}")
        chunks.append(chunk)
    shapes = header.get("fields", {})
    k = int(shapes.get("weight_norms", {}).get("shape", ["n", 0])[1])
    m = int(shapes.get("weights", {}).get("shape", ["n", 0])[1])
    result_path = p / "result.json"
    result = _read_json(result_path) if result_path.exists() else None
    return Run(p, header, _concat(chunks, k, m), result)


def run_indices(run: Run) -> QualityIndices:
    """The article's indices over the records with ``phase == 2``.

    Raises:
        ValueError: the run has no trajectory-phase records.
    """
    sel = run.data["phase"] == PHASE_TRAJECTORY
    if not sel.any():
        raise ValueError(f"{run.path}: no records of the trajectory phase (phase 2)")
    return quality_indices(run.data["e"][sel], run.data["s"][sel])


@dataclass(frozen=True)
class RunSummary:
    """One line of :func:`list_runs`."""

    path: Path
    trajectory: str
    controller: str
    start_time: str
    end_reason: str | None
    samples: int | None

    def to_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "trajectory": self.trajectory, "controller": self.controller,
                "start_time": self.start_time, "end_reason": self.end_reason, "samples": self.samples}


def list_runs(run_root: str | Path) -> list[RunSummary]:
    """Every readable run directory under ``run_root``, oldest first (by name: the time stamp).
    Directories without a readable header are skipped; a missing root gives an empty list."""
    root = Path(run_root)
    if not root.is_dir():
        return []
    out = []
    for d in sorted(x for x in root.iterdir() if x.is_dir()):
        try:
            header = _read_json(d / "header.json")
        except TelemetryError:
            continue
        result = None
        if (d / "result.json").exists():
            try:
                result = _read_json(d / "result.json")
            except TelemetryError:
                result = None
        out.append(RunSummary(d, str(header.get("trajectory", "?")), str(header.get("controller", "?")),
                              str(header.get("start_time", "")), result.get("end_reason") if result else None,
                              result.get("samples") if result else None))
    return out
