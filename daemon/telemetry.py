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

A write that fails (``OSError``: ENOSPC, EACCES, EROFS, EIO, ...) is never lost in silence: the
writer logs it once with the path and errno, keeps the chunk in its outbox (bounded by
``buffer_cycles`` records; past that it drops and counts), retries with a doubling back-off
and writes the outbox in order once the disk takes writes again.  :meth:`TelemetryWriter.health`
says whether it is degraded, what failed, and how many records wait and were dropped; every
``result.json`` carries a ``telemetry`` section with the run's own count and errors.  Files are
written to a ``.tmp`` name and renamed, so a failed or killed write leaves no half file.
"""
from __future__ import annotations

import collections
import datetime as _dt
import errno as _errno
import json
import math
import os
import platform
import queue
import re
import threading
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import structlog

from controller.indices import QualityIndices, quality_indices
from daemon.cycle_timing import run_timing
from daemon.locks import directory_in_use, lock_directory, unlock
from daemon.thread_names import named
from daemon.run_outcome import cut_short_note, telemetry_problem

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


def _other_fields(k: int, m: int) -> list[tuple[str, tuple[int, ...], np.dtype]]:
    """The fields that are not columns of ``rows``: name, per-row shape, dtype (FIELDS order)."""
    out = []
    for name, (shape, dtype) in FIELDS.items():
        if name not in ROW_FIELDS:
            out.append((name, tuple(k if d == "k" else m if d == "m" else int(d) for d in shape), np.dtype(dtype)))
    return out


def _aligned(nbytes: int) -> int:
    return -(-nbytes // 8) * 8


def chunk_bytes(n: int, k: int, m: int) -> int:
    """Bytes one chunk of ``n`` records takes in a flat buffer (:func:`_alloc` with ``into``)."""
    total = _aligned(n * sum(_ROW_WIDTHS) * 8)
    for _name, dims, dtype in _other_fields(k, m):
        total += _aligned(n * int(np.prod(dims, dtype=np.int64)) * dtype.itemsize)
    return total


def _alloc(n: int, k: int, m: int, into: Any = None) -> ChunkBuffer:
    """A chunk's arrays: zeros, or views laid out in the writable buffer ``into`` (at least
    :func:`chunk_bytes` long: the loop process's shared-memory telemetry ring)."""
    offset = 0

    def array(shape: tuple[int, ...], dtype: Any) -> np.ndarray:
        nonlocal offset
        if into is None:
            return np.zeros(shape, dtype=dtype)
        arr = np.ndarray(shape, dtype=dtype, buffer=into, offset=offset)
        offset += _aligned(arr.nbytes)
        return arr

    rows = array((n, sum(_ROW_WIDTHS)), np.float64)
    views, col = {}, 0
    for name, width in zip(ROW_FIELDS, _ROW_WIDTHS):
        views[name] = rows[:, col] if not FIELDS[name][0] else rows[:, col:col + width]
        col += width
    others = {name: array((n, *dims), dtype) for name, dims, dtype in _other_fields(k, m)}
    out = ChunkBuffer()
    for name in FIELDS:   # keys in FIELDS order, as the files list them
        out[name] = views[name] if name in views else others[name]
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


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write strict JSON (non-finite floats become null) atomically (tmp file + rename).

    Raises:
        OSError: the file cannot be written (no half file is left behind).
    """
    text = json.dumps(_finite(data), indent=1, default=_json_default, allow_nan=False)
    _atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def _atomic_write(path: Path, fill: Callable[[Any], object]) -> None:
    """``fill(binary file)`` into ``path`` + ".tmp", then rename it over ``path``.  On failure the
    tmp file is removed (on a full disk that gives its blocks back) and the OSError raised."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            fill(f)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise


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
        self._records_lost = 0         # no free buffer in the cycle (loop side): see records_lost
        self.records_dropped = 0       # the writer's outbox was full while the disk failed
        self.write_errors: list[str] = []    # distinct write errors of this run (writer thread)
        self.finished = False
        #: Set by the writer thread once the run's result is computed and its first write tried
        #: (``telemetry.written`` says whether result.json is on disk); replaced by a new dict
        #: when a later retry writes it.
        self.result: dict[str, Any] | None = None
        #: An flock on the run directory while it records (daemon/interrupted_runs.py skips it).
        self.dir_lock: int | None = None
        self.kept: list[dict[str, np.ndarray]] = []
        self._e2: list[np.ndarray] = []   # e rows of phase 2 (writer thread only)
        self._s2: list[np.ndarray] = []
        self._timing: list[np.ndarray] = []   # (lateness_s, exec_s) rows of every chunk (writer thread only)

    @property
    def records_lost(self) -> int:
        """Records lost because no buffer was free when they came (the writer was behind)."""
        return self._records_lost

    @records_lost.setter
    def records_lost(self, value: int) -> None:
        # Whoever counts a loss here (the cycle, or a ring drain feeding this session) also
        # counts it in the writer's health: one place to count, none to forget.
        self.writer.records_lost += value - self._records_lost
        self._records_lost = value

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

    def take_chunk(self, src: ChunkBuffer, n: int, timeout_s: float) -> bool:
        """Copy the first ``n`` records of a chunk recorded elsewhere (the loop process's
        telemetry ring, :mod:`daemon.server_process.telemetry_drain`) and queue them for writing.

        Returns:
            False when no buffer came free within ``timeout_s`` [s] (the writer is behind): the
            records are lost and counted in ``records_lost``.
        """
        buf = self._buf
        if buf is None:
            try:
                buf = self._pool.get(timeout=timeout_s)
            except queue.Empty:
                self.records_lost += n
                return False
        buf.rows[:n] = src.rows[:n]
        for name, _dims, _dtype in _other_fields(self.k, self.m):
            buf[name][:n] = src[name][:n]
        self._buf, self._i = buf, n
        self.records += n
        self._flush()
        return True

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
    def _absorb(self, buf: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
        """Copy a chunk out of its buffer (given back to the pool at once), add its trajectory
        rows to the run's indices and keep it in memory if asked: all before any disk write, so
        the result and the loop's buffers never wait on a failing disk."""
        data = {name: arr[:n].copy() for name, arr in buf.items()}
        self.buffer_returned(buf)
        p2 = data["phase"] == PHASE_TRAJECTORY
        if p2.any():
            self._e2.append(data["e"][p2])
            self._s2.append(data["s"][p2])
        self._timing.append(np.stack([data["lateness_s"], data["exec_s"]]))
        if self.keep:
            self.kept.append(data)
        return data

    def _save_chunk(self, data: dict[str, np.ndarray], number: int) -> None:
        """Write one chunk file (raises OSError)."""
        if self.run_dir is not None:
            _atomic_write(self.run_dir / f"telemetry-{number:04d}.npz", lambda f: np.savez(f, **data))

    def buffer_returned(self, buf: dict[str, np.ndarray]) -> None:
        self._pool.put(buf)

    def _compute_result(self, result: dict[str, Any]) -> dict[str, Any]:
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
        return result

    def telemetry_outcome(self, *, written: bool, unwritten_records: int) -> dict[str, Any]:
        """The ``telemetry`` section of this run's result: complete or what went wrong."""
        return {"complete": written and not (self.records_dropped or self.records_lost or self.write_errors
                                             or unwritten_records),
                "written": written, "records_dropped": self.records_dropped, "records_lost": self.records_lost,
                "unwritten_records": unwritten_records, "write_errors": list(self.write_errors)}

    def _save_result(self, result: dict[str, Any]) -> dict[str, Any]:
        """Write result.json (raises OSError); returns what was written."""
        out = {**result, "telemetry": self.telemetry_outcome(written=True, unwritten_records=0)}
        if self.run_dir is not None:
            write_json(self.run_dir / "result.json", out)
        return out

    def release_dir_lock(self) -> None:
        if self.dir_lock is not None:
            unlock(self.dir_lock)
            self.dir_lock = None

    def data(self) -> dict[str, np.ndarray]:
        """The kept records as one array per field (``keep=True`` sessions, after the writer drained)."""
        return _concat(self.kept, self.k, self.m)


@dataclass(frozen=True)
class TelemetryHealth:
    """What the writer can say about the disk (``scorbotctl status``'s telemetry line).

    ``degraded``: the last write failed and the writer is retrying; ``error``, ``errno_name`` and
    ``path`` name that failure; ``records_waiting``: records handed to the writer and not on
    disk yet; ``records_dropped``: records that will never reach the disk (the writer's outbox
    was full, or the loop found no free buffer) since the daemon started.
    """

    degraded: bool = False
    error: str | None = None
    errno_name: str | None = None
    path: str | None = None
    records_waiting: int = 0
    records_dropped: int = 0

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class _Outgoing:
    """A job in the writer's outbox: written in order, retried while the disk fails."""

    kind: str                      # "chunk" or "result"
    session: Session
    data: Any                      # the chunk's arrays, or the computed result
    number: int = 0                # chunk number
    records: int = 0               # records of a chunk
    published: bool = False        # a result: session.result set


#: First and longest wait between two tries of a failed write [s] (doubling in between).
RETRY_INITIAL_S = 0.05
RETRY_MAX_S = 1.0
#: Final results kept for :meth:`TelemetryWriter.final_result` (the status asks for the last).
FINAL_RESULTS_KEPT = 32
_RETRY = object()                  # the writer's queue timed out: time to retry


class TelemetryWriter:
    """The writer thread and the factory of :class:`Session` objects.

    Args:
        run_root: where run directories go; None keeps nothing on disk.
        chunk_cycles: records per chunk file.
        buffer_cycles: records the in-memory pool holds (rounded up to whole chunks); the
            writer's outbox of chunks not yet written holds as many more.
        retry_initial_s, retry_max_s: back-off between tries of a failed write [s].

    Public state read by other threads: :meth:`health`, :meth:`final_result`,
    :meth:`unwritten`, :attr:`errors` (what :meth:`stop` and :meth:`report_unwritten` could not
    write, and each distinct write failure).
    """

    def __init__(self, run_root: Path | None, chunk_cycles: int, buffer_cycles: int, *,
                 retry_initial_s: float = RETRY_INITIAL_S, retry_max_s: float = RETRY_MAX_S) -> None:
        self.run_root = Path(run_root) if run_root is not None else None
        self.chunk_cycles = int(chunk_cycles)
        self.pool_chunks = max(2, -(-int(buffer_cycles) // self.chunk_cycles))
        self.outbox_records_max = self.pool_chunks * self.chunk_cycles
        self.retry_initial_s, self.retry_max_s = float(retry_initial_s), float(retry_max_s)
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self.errors: list[str] = []
        self.records_lost = 0          # incremented by Session.row in the loop thread
        self._pending = 0
        self._pending_runs: dict[str, int] = {}    # run directory -> jobs queued, not yet written
        self._idle = threading.Condition()
        # Writer-thread state; the counters are changed under self._idle (health() reads them).
        self._outbox: collections.deque[_Outgoing] = collections.deque()
        self._outbox_records = 0
        self._queued_records = 0
        self._dropped = 0
        self._fault: tuple[str, str, str, float] | None = None   # (error text, errno name, path, since)
        self._logged: set[str] = set()     # errno names logged in this degraded episode
        self._drop_logged = False
        self._backoff_s = self.retry_initial_s
        self._next_try = 0.0
        self._finals: collections.OrderedDict[str, dict[str, Any]] = collections.OrderedDict()

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=named(self._run, "telemetry-write"), name="telemetry-writer",
                                            daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Write everything queued, waiting at most ``timeout_s`` [s], then end the thread (one
        last try of the outbox, back-off or not).

        Returns:
            False when something was not written (a stuck or failing disk): what is logged and
            added to :attr:`errors`; a stuck (daemon) thread is abandoned.
        """
        if self._thread is None:
            return True
        self._q.put(None)
        self._thread.join(timeout_s)
        alive = self._thread.is_alive()
        self._thread = None
        if alive:
            self.report_unwritten(f"stop waited {timeout_s:g} s")
        elif self.unwritten():
            fault = self._fault
            self.report_unwritten(f"the disk still fails: {fault[0]}" if fault else "stopped")
        return not alive and not self.unwritten()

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
        log.warning("telemetry_not_flushed", why=why, jobs=sum(left.values()), runs=sorted(left),
                    records_waiting=self.health().records_waiting)

    def drain(self, timeout_s: float = 30.0) -> bool:
        """Wait until every queued job is written (tests, simulate).  True when idle."""
        with self._idle:
            return self._idle.wait_for(lambda: self._pending == 0, timeout=timeout_s)

    def health(self) -> TelemetryHealth:
        """The writer's state now (any thread)."""
        with self._idle:
            fault = self._fault
            return TelemetryHealth(degraded=fault is not None, error=fault[0] if fault else None,
                                   errno_name=fault[1] if fault else None, path=fault[2] if fault else None,
                                   records_waiting=self._queued_records + self._outbox_records,
                                   records_dropped=self._dropped + self.records_lost)

    def final_result(self, run_dir: str | None) -> dict[str, Any] | None:
        """The computed result of the run recorded in ``run_dir`` (None: not computed yet, or
        unknown); its ``telemetry.written`` says whether result.json is on disk.  Any thread."""
        with self._idle:
            return self._finals.get(str(run_dir) if run_dir is not None else "memory")

    def submit(self, job: tuple[Any, ...]) -> None:
        run = _run_key(job[1])
        with self._idle:
            self._pending += 1
            self._pending_runs[run] = self._pending_runs.get(run, 0) + 1
            if job[0] == "chunk":
                self._queued_records += job[3]
        if self._thread is None:      # not started: do it inline (never in a real-time loop)
            self._accept(job)
            self._flush(force=True)
        else:
            self._q.put(job)

    def begin(self, trajectory: str, controller: str, header: dict[str, Any], *, k: int, m: int,
              keep: bool = False, block_when_full: bool = False,
              now: Callable[[], _dt.datetime] = _dt.datetime.now) -> Session:
        """A new session; creates its run directory, locks it (flock: a daemon starting meanwhile
        does not take it for a cut-short run) and writes header.json (caller's thread).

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
        session = Session(self, run_dir, full_header, k, m, self.chunk_cycles, self.pool_chunks, keep, block_when_full)
        if run_dir is not None:
            session.dir_lock = lock_directory(run_dir)
            try:
                write_json(run_dir / "header.json", full_header)
            except OSError:
                session.release_dir_lock()
                try:
                    run_dir.rmdir()
                except OSError:
                    pass
                raise
        return session

    def discard(self, session: Session) -> None:
        """Drop a session that never recorded (its request was refused): its directory goes."""
        session.finished = True
        self.submit(("discard", session))

    # -- the writer thread ----------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            wait = self._retry_wait()
            try:
                job = self._q.get(timeout=wait) if wait is not None else self._q.get()
            except queue.Empty:
                job = _RETRY
            if job is None:
                self._flush(force=True)
                return
            if job is not _RETRY:
                self._accept(job)
            self._flush(force=False)

    def _retry_wait(self) -> float | None:
        """Seconds until the next try of the outbox (None: nothing to retry)."""
        if not self._outbox:
            return None
        return max(0.0, self._next_try - time.monotonic())

    def _accept(self, job: tuple[Any, ...]) -> None:
        """Take a job off the queue: absorb a chunk and put it in the outbox (or drop it when
        the outbox is full), compute a result, remove a discarded directory."""
        kind, session = job[0], job[1]
        try:
            if kind == "chunk":
                buf, n, number = job[2], job[3], job[4]
                data = session._absorb(buf, n)
                with self._idle:
                    self._queued_records -= n
                    full = self._outbox_records + n > self.outbox_records_max
                    if full:
                        self._dropped += n
                    else:
                        self._outbox_records += n
                if full:
                    session.records_dropped += n
                    self._log_drop(session, n)
                    self._done(session)
                else:
                    self._outbox.append(_Outgoing("chunk", session, data, number, n))
            elif kind == "discard":
                try:
                    if session.run_dir is not None:
                        for f in session.run_dir.iterdir():
                            f.unlink()
                        session.run_dir.rmdir()
                except OSError as exc:
                    log.warning("telemetry_discard_failed", path=str(session.run_dir), error=str(exc))
                session.release_dir_lock()
                self._done(session)
            else:
                self._outbox.append(_Outgoing("result", session, session._compute_result(dict(job[2]))))
        except Exception as exc:  # noqa: BLE001 - a bug here must never stop the writer; report it
            log.exception("telemetry_writer_failed", job=kind, run=_run_key(session))
            self.errors.append(f"telemetry writer: {type(exc).__name__}: {exc}")
            if kind == "chunk":
                with self._idle:
                    self._queued_records -= job[3]
            self._done(session)

    def _flush(self, *, force: bool) -> None:
        """Write the outbox in order until it is empty or a write fails (then back off).  Results
        that could not be written are published unwritten, so nobody waits on a failing disk."""
        if self._outbox and (force or time.monotonic() >= self._next_try):
            while self._outbox:
                item = self._outbox[0]
                try:
                    self._write(item)
                except OSError as exc:
                    self._failed(item, exc)
                    break
                except Exception as exc:  # noqa: BLE001 - not the disk: a bug; never retried forever
                    log.exception("telemetry_writer_failed", job=item.kind, run=_run_key(item.session))
                    self.errors.append(f"telemetry writer: {type(exc).__name__}: {exc}")
                    self._pop(item, dropped=True)
                    continue
                self._pop(item, dropped=False)
                self._recovered()
        for item in self._outbox:
            if item.kind == "result" and not item.published:
                item.published = True
                self._publish(item.session, {**item.data, "telemetry": item.session.telemetry_outcome(
                    written=False, unwritten_records=self._unwritten_records(item.session))})

    def _write(self, item: _Outgoing) -> None:
        if item.kind == "chunk":
            item.session._save_chunk(item.data, item.number)
        else:
            written = item.session._save_result(item.data)
            item.session.release_dir_lock()
            item.published = True
            self._publish(item.session, written)

    def _pop(self, item: _Outgoing, *, dropped: bool) -> None:
        self._outbox.popleft()
        if item.kind == "chunk":
            with self._idle:
                self._outbox_records -= item.records
                if dropped:
                    self._dropped += item.records
            if dropped:
                item.session.records_dropped += item.records
        self._done(item.session)

    def _unwritten_records(self, session: Session) -> int:
        return sum(i.records for i in self._outbox if i.session is session)

    def _publish(self, session: Session, result: dict[str, Any]) -> None:
        session.result = result
        with self._idle:
            self._finals[_run_key(session)] = result
            self._finals.move_to_end(_run_key(session))
            while len(self._finals) > FINAL_RESULTS_KEPT:
                self._finals.popitem(last=False)

    def _failed(self, item: _Outgoing, exc: OSError) -> None:
        """A write failed: degraded, back off, log once per errno in this episode."""
        target = (item.session.run_dir or Path(".")) / (f"telemetry-{item.number:04d}.npz" if item.kind == "chunk"
                                                        else "result.json")
        name = _errno.errorcode.get(exc.errno or 0, "E?")
        text = f"{target}: [Errno {exc.errno}] {exc.strerror or exc} ({name})"
        now = time.monotonic()
        with self._idle:
            since = self._fault[3] if self._fault else now
            self._fault = (text, name, str(target), since)
        if text not in item.session.write_errors and len(item.session.write_errors) < 8:
            item.session.write_errors.append(text)
        if name not in self._logged:
            self._logged.add(name)
            self.errors.append(f"telemetry writer: {text}")
            log.error("telemetry_write_failed", path=str(target), errno=exc.errno, error=name,
                      detail=exc.strerror or str(exc), records_waiting=self.health().records_waiting,
                      retry="with back-off up to {:g} s; records kept up to {}".format(
                          self.retry_max_s, self.outbox_records_max))
        self._next_try = now + self._backoff_s
        self._backoff_s = min(self.retry_max_s, 2.0 * self._backoff_s)

    def _recovered(self) -> None:
        if self._fault is None:
            return
        with self._idle:
            fault, self._fault = self._fault, None
        log.warning("telemetry_recovered", after_s=round(time.monotonic() - fault[3], 3), last_error=fault[0],
                    records_dropped=self.health().records_dropped)
        self._logged.clear()
        self._drop_logged = False
        self._backoff_s = self.retry_initial_s
        self._next_try = 0.0

    def _log_drop(self, session: Session, n: int) -> None:
        if not self._drop_logged:
            self._drop_logged = True
            log.error("telemetry_records_dropped", run=_run_key(session), records=n,
                      outbox_records=self.outbox_records_max,
                      detail="the writer's outbox is full while the disk fails; counting what is dropped")

    def _done(self, session: Session) -> None:
        run = _run_key(session)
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


def read_json(path: Path) -> dict[str, Any]:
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
    header = read_json(p / "header.json")
    if header.get("format") != FORMAT_VERSION:
        raise TelemetryError(f"{p}: header format {header.get('format')!r}, this version reads {FORMAT_VERSION}")
    chunks = []
    for f in sorted(p.glob("telemetry-*.npz")):
        try:
            with np.load(f, allow_pickle=False) as z:
                chunk = {name: z[name] for name in z.files}
        except (OSError, ValueError, zipfile.BadZipFile) as exc:   # a truncated .npz is a BadZipFile
            raise TelemetryError(f"{f}: cannot read the chunk: {exc}") from exc
        missing = sorted(set(FIELDS) - set(chunk))
        if missing:
            raise TelemetryError(f"{f}: missing fields {', '.join(missing)}")
        chunks.append(chunk)
    shapes = header.get("fields", {})
    k = int(shapes.get("weight_norms", {}).get("shape", ["n", 0])[1])
    m = int(shapes.get("weights", {}).get("shape", ["n", 0])[1])
    result_path = p / "result.json"
    result = read_json(result_path) if result_path.exists() else None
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
    #: "cut short at t = ..." (an interrupted run) or what its telemetry lacks; None: nothing to say.
    note: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "trajectory": self.trajectory, "controller": self.controller,
                "start_time": self.start_time, "end_reason": self.end_reason, "samples": self.samples,
                "note": self.note}


def list_runs(run_root: str | Path) -> list[RunSummary]:
    """Every readable run directory under ``run_root``, oldest first (by name: the time stamp).
    Directories without a readable header are skipped; a missing root gives an empty list."""
    root = Path(run_root)
    if not root.is_dir():
        return []
    out = []
    for d in sorted(x for x in root.iterdir() if x.is_dir()):
        try:
            header = read_json(d / "header.json")
        except TelemetryError:
            continue
        result = None
        if (d / "result.json").exists():
            try:
                result = read_json(d / "result.json")
            except TelemetryError:
                result = None
        if result is not None:
            note = cut_short_note(result) or telemetry_problem(result)
        else:
            note = ("recording now" if directory_in_use(d) else
                    "no result.json: its daemon ended without one (closed as cut short at its next start)")
        out.append(RunSummary(d, str(header.get("trajectory", "?")), str(header.get("controller", "?")),
                              str(header.get("start_time", "")), result.get("end_reason") if result else None,
                              result.get("samples") if result else None, note))
    return out
