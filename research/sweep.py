"""``scorbotctl sweep``: the points of a spec through the offline scenario, on dask.distributed.

Each point is one :func:`daemon.simulate.run_scenario` call (:func:`run_point`, a plain function
that a worker process runs).  By default a :class:`distributed.LocalCluster` of worker processes
(one thread each: the scenario holds the GIL) runs them; ``scheduler="tcp://HOST:PORT"`` uses a
cluster somebody started (its workers need this package installed); ``workers=0`` runs them in
this process without dask (the benchmark's baseline, and a fallback without the extra).

Output folder:

- ``points.csv``: one row per finished point (settings, the 12 indices, wall time, error),
  appended and flushed as each point ends: the journal a resumed sweep reads;
- ``points.parquet``: the same rows, typed, rewritten when the sweep ends or is interrupted;
- ``summary-<key>.png``: each index against each swept key (:mod:`research.sweep_figures`);
- ``sweep.json``: the spec's source, the command line, counts, times.

A point already in ``points.csv`` (by its settings digest) is not run again, so an interrupted
sweep resumes where it stopped; a failing point is a row with its error, not the end of the sweep.
"""
from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import re
import socket
import time
import signal
import threading
from contextlib import closing, contextmanager
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.indices import INDEX_NAMES
from research.sweep_spec import Point, SweepSpec

CSV_NAME, PARQUET_NAME, META_NAME = "points.csv", "points.parquet", "sweep.json"
INDEX_COLUMNS = tuple(f"{name}_{j}" for name in INDEX_NAMES for j in (1, 2, 3))
TAIL_COLUMNS = ("wall_s", "error")
SCHEDULER_RE = re.compile(r"^tcp://[^\s/:]+:\d{1,5}$")
#: Seconds to wait for an existing scheduler to answer.
CONNECT_TIMEOUT_S = 20.0


class SweepError(RuntimeError):
    """The sweep cannot start or go on (output folder of another sweep, unreachable scheduler)."""


@dataclass(frozen=True)
class PointTask:
    """What a worker needs for one point (picklable: plain data and frozen config objects)."""

    point: Point
    trajectory: Mapping[str, Any]
    scenario: str
    arm: Any


@dataclass(frozen=True)
class SweepOutcome:
    """How a sweep went: points in the spec, skipped (already in the output), run now, failed now."""

    total: int
    skipped: int
    ran: int
    failed: int
    wall_s: float
    out_dir: Path
    figures: tuple[Path, ...]


def run_point(task: PointTask) -> dict[str, Any]:
    """Run one point; never raises for the point's own failure: the row's ``error`` says it."""
    from config.loader import trajectory_from_mapping
    from daemon.simulate import run_scenario

    pt = task.point
    row: dict[str, Any] = {"point_id": pt.point_id, **pt.settings}
    t0 = time.perf_counter()
    try:
        traj = trajectory_from_mapping(task.trajectory, source=task.scenario, arm=task.arm)
        result = run_scenario(traj, pt.controller, arm=task.arm, controllers=pt.controllers, seed=pt.seed,
                              realism=pt.realism, loop=pt.loop, plant=pt.plant)
        values = result.indices.values()
        row.update({col: float(values[i // 3, i % 3]) for i, col in enumerate(INDEX_COLUMNS)})
        row["error"] = None
    except Exception as exc:   # the point failed (fault, divergence, refusal): record it, go on
        row.update({col: None for col in INDEX_COLUMNS})
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["wall_s"] = time.perf_counter() - t0
    return row


def columns_of(spec: SweepSpec) -> list[str]:
    return ["point_id", *spec.setting_keys, *INDEX_COLUMNS, *TAIL_COLUMNS]


def run_sweep(spec: SweepSpec, out_dir: Path, *, workers: int = 2, scheduler: str | None = None,
              progress: Callable[[int, int, int], None] | None = None, command: str = "",
              on_row: Callable[[dict[str, Any]], None] | None = None) -> SweepOutcome:
    """Run the points of ``spec`` that ``out_dir`` does not hold yet.

    ``progress(done, total, failed)`` after each point (done counts skipped points too);
    ``on_row(row)`` after each row is written.  A KeyboardInterrupt (Ctrl-C) stops the sweep:
    the rows so far stay in the CSV, the Parquet file is written, and it propagates.

    Raises:
        SweepError: ``out_dir`` holds a sweep with other columns; a bad or unreachable scheduler.
        ImportError: dask.distributed or pyarrow missing (the ``research`` extra).
        KeyboardInterrupt: see above.
    """
    if scheduler is not None and not (SCHEDULER_RE.match(scheduler) and 0 < int(scheduler.rpartition(":")[2]) < 65536):
        raise SweepError(f"--scheduler {scheduler!r}: give the scheduler's address as tcp://HOST:PORT")
    if scheduler is None and workers < 0:
        raise SweepError(f"--workers {workers}: give 0 (this process) or more worker processes")
    pa = _pyarrow()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    columns = columns_of(spec)
    done_rows = read_rows(out_dir / CSV_NAME, columns)
    done_ids = {r["point_id"] for r in done_rows}
    todo = [pt for pt in spec.points if pt.point_id not in done_ids]
    total, skipped = len(spec.points), len(spec.points) - len(todo)
    failed = 0
    t0 = time.perf_counter()
    started = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    rows = list(done_rows)
    if progress is not None:
        progress(skipped, total, 0)
    tasks = [PointTask(pt, spec.trajectory, spec.scenario, spec.arm) for pt in todo]
    try:
        # closing(): on an interruption the generator's finally (cancel, close the cluster) runs now
        with _Journal(out_dir / CSV_NAME, columns) as journal, closing(_execute(tasks, workers=workers,
                                                                                scheduler=scheduler)) as results:
            for row in results:
                journal.write(row)
                rows.append(row)
                failed += row["error"] is not None
                if progress is not None:
                    progress(skipped + len(rows) - len(done_rows), total, failed)
                if on_row is not None:
                    on_row(row)
    finally:
        write_parquet(pa, out_dir / PARQUET_NAME, rows, columns)
        _write_meta(out_dir, spec, command, started, total, len(rows), time.perf_counter() - t0)
    figures: tuple[Path, ...] = ()
    if spec.swept_keys and any(r["error"] is None for r in rows):
        from research.sweep_figures import write_summary_figures

        figures = tuple(write_summary_figures(out_dir, rows, spec))
    return SweepOutcome(total, skipped, len(tasks), failed, time.perf_counter() - t0, out_dir, figures)


def _reachable(address: str, timeout_s: float) -> None:
    """Connect to ``tcp://HOST:PORT`` and close again.

    Raises:
        OSError: nothing accepts there (refused at once, or no answer within ``timeout_s``).
    """
    host, _, port = address[len("tcp://"):].rpartition(":")
    with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
        pass


def _execute(tasks: Sequence[PointTask], *, workers: int, scheduler: str | None) -> Iterator[dict[str, Any]]:
    """Rows as the points finish: in this process (workers == 0) or on a dask cluster."""
    if not tasks:
        return
    if scheduler is None and workers == 0:
        for task in tasks:
            yield run_point(task)
        return
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    try:
        if scheduler is None:
            # Worker processes, one thread each (the scenario holds the GIL), on loopback, no
            # dashboard (no extra port, no bokeh); the workers' logs stay quiet unless they fail.
            with _sigint_ignored_by_children():
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=40)
            client = Client(cluster)
        else:
            try:
                # A plain connect first: a refused port answers at once, where dask's Client
                # retries for its whole timeout (20 s of waiting for nothing).
                _reachable(scheduler, CONNECT_TIMEOUT_S)
                client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError) as exc:
                raise SweepError(f"no dask scheduler answers at {scheduler} ({exc}); start one "
                                 "(dask scheduler, dask worker) or drop --scheduler for a local cluster") from exc
        by_future = {}
        try:
            futures = client.map(run_point, list(tasks), pure=False)
            by_future = dict(zip(futures, tasks))
            for future in as_completed(futures):
                task = by_future[future]
                try:
                    yield future.result()
                except Exception as exc:       # the worker died or could not unpickle: still a row
                    yield _failed_row(task, f"{type(exc).__name__}: {exc}")
        finally:
            for f in by_future:
                f.cancel()
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


@contextmanager
def _sigint_ignored_by_children() -> Iterator[None]:
    """SIGINT ignored while the worker processes are spawned (they inherit it): Ctrl-C reaches the
    whole process group, and only this process should act on it (cancel, close the cluster, keep
    the rows), not every worker with a traceback of its own."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _failed_row(task: PointTask, error: str) -> dict[str, Any]:
    return {"point_id": task.point.point_id, **task.point.settings, **{c: None for c in INDEX_COLUMNS},
            "wall_s": None, "error": error}


# ------------------------------------------------------------------------------ the files

class _Journal:
    """``points.csv``, opened for appending; each row is flushed and synced as it is written."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path, self.columns = path, list(columns)

    def __enter__(self) -> "_Journal":
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._fh = self.path.open("a", newline="", encoding="utf-8")
        self._writer = csv.DictWriter(self._fh, fieldnames=self.columns)
        if new:
            self._writer.writeheader()
        return self

    def write(self, row: Mapping[str, Any]) -> None:
        self._writer.writerow({c: _cell(row.get(c)) for c in self.columns})
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def __exit__(self, *exc: object) -> None:
        self._fh.close()


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple, dict)):
        return json.dumps(value)
    return str(value)


def parse_cell(text: str) -> Any:
    """A CSV cell back to the value :func:`_cell` wrote (None, bool, int, float, list or text)."""
    if text == "":
        return None
    if text in ("True", "False"):
        return text == "True"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    if text[:1] in "[{":
        try:
            return json.loads(text)
        except json.JSONDecodeError:
            pass
    return text


def read_rows(path: Path, columns: Sequence[str]) -> list[dict[str, Any]]:
    """The rows of an existing ``points.csv`` (none if it does not exist).

    Raises:
        SweepError: its header is not ``columns`` (the folder holds another spec's sweep).
    """
    if not path.exists():
        return []
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            return []
        if header != list(columns):
            raise SweepError(f"{path} holds a sweep with other columns ({', '.join(header[:6])}, ...) than this "
                             "spec's; give another --out, or remove that folder to start over")
        rows = []
        for line in reader:
            if len(line) != len(header):      # a row cut short by a crash mid-write: run it again
                continue
            row = {k: parse_cell(v) for k, v in zip(header, line)}
            row["point_id"] = line[0]
            row["error"] = line[header.index("error")] or None
            rows.append(row)
    return rows


def _pyarrow() -> Any:
    try:
        import pyarrow
        import pyarrow.parquet  # noqa: F401  (the submodule is what writes the file)
    except ImportError as exc:
        raise ImportError("scorbotctl sweep needs pyarrow and dask.distributed: "
                          "pip install 'scorbot-dhp[research]'") from exc
    return pyarrow


def write_parquet(pa: Any, path: Path, rows: Sequence[Mapping[str, Any]], columns: Sequence[str]) -> Path:
    """The rows as one Parquet table; each column typed (float64 for numbers, bool, or text)."""
    arrays = {c: _column(pa, [r.get(c) for r in rows]) for c in columns}
    table = pa.table(arrays)
    tmp = path.with_name(f".{path.name}.tmp")
    import pyarrow.parquet as pq

    pq.write_table(table, tmp)
    tmp.replace(path)
    return path


def _column(pa: Any, values: list[Any]) -> Any:
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, type=pa.int64())
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], type=pa.float64())
    return pa.array([None if v is None else v if isinstance(v, str) else json.dumps(v) for v in values],
                    type=pa.string())


def _write_meta(out_dir: Path, spec: SweepSpec, command: str, started: str, total: int, rows: int,
                wall_s: float) -> None:
    doc = {"source": spec.source, "description": spec.description, "scenario": spec.scenario, "command": command,
           "started_utc": started, "points": total, "rows": rows, "swept_keys": list(spec.swept_keys),
           "last_wall_s": wall_s if math.isfinite(wall_s) else None}
    (out_dir / META_NAME).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")

