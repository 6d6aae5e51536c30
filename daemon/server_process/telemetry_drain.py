"""The server process's end of the telemetry ring: chunks into the telemetry writer's sessions.

The server process creates each run's :class:`~daemon.telemetry.Session` (directory and
header.json) before its request crosses to the loop process (:meth:`TelemetryDrain.begin`), and a
thread of its own moves every published ring slot into that session (``Session.take_chunk``),
where the :class:`~daemon.telemetry.TelemetryWriter` writes it as before.  A session ends when
the loop process's SESSION_END frame has come *and* every chunk it names has been moved: then
``result.json`` follows the last chunk.
"""
from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass
from typing import Any

import structlog

from daemon.ipc.telemetry_ring import TelemetryRing
from daemon.telemetry import Session, TelemetryWriter
from daemon.thread_names import named

log = structlog.get_logger("scorbotd.telemetry")

#: How long the drain waits for a free buffer of a session before counting a chunk as lost [s].
BUFFER_WAIT_S = 2.0


@dataclass
class _Entry:
    session: Session
    received: int = 0
    end: tuple[int, int, int, dict[str, Any]] | None = None    # records, records lost, chunks, result


class TelemetryDrain:
    """Sessions by id and the thread draining the ring into them."""

    def __init__(self, ring: TelemetryRing, writer: TelemetryWriter, header: dict[str, Any], *,
                 poll_s: float = 0.01) -> None:
        self.ring, self.writer, self.header, self.poll_s = ring, writer, header, poll_s
        self._ids = itertools.count(1)
        self._entries: dict[int, _Entry] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.chunks = 0           # slots moved (statistics)
        self.orphan_chunks = 0    # slots of a session this process does not know (dropped)

    def start(self) -> None:
        self.writer.start()
        self._thread = threading.Thread(target=named(self._run, "telemetry-drain"), name="telemetry-drain", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Move what is left, end the sessions whose end has come, stop the writer."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self._drain_once()
        with self._lock:
            late = [(sid, e) for sid, e in self._entries.items() if e.end is not None]
        for sid, entry in late:      # chunks that never came were lost (counted by the loop as published)
            self._finish(sid, entry, missing=entry.end[2] - entry.received)  # type: ignore[index]
        return self.writer.stop(timeout_s)

    def begin(self, trajectory: str, controller: str, k: int, m: int) -> tuple[int, Session]:
        """A new session (its directory and header.json) and its id for the loop process.

        Raises:
            OSError: the run directory cannot be created or written.
        """
        session = self.writer.begin(trajectory, controller, self.header, k=k, m=m)
        with self._lock:
            sid = next(self._ids)
            self._entries[sid] = _Entry(session)
        return sid, session

    def discard(self, sid: int) -> None:
        """The loop refused the request: its session goes, directory and all."""
        with self._lock:
            entry = self._entries.pop(sid, None)
        if entry is not None:
            self.writer.discard(entry.session)

    def end(self, sid: int, records: int, records_lost: int, chunks: int, result: dict[str, Any]) -> None:
        """The loop process ended session ``sid`` after publishing ``chunks`` chunks."""
        with self._lock:
            entry = self._entries.get(sid)
            if entry is not None:
                entry.end = (records, records_lost, chunks, result)

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._drain_once() == 0:
                self._stop.wait(self.poll_s)

    def _drain_once(self) -> int:
        moved = 0
        ring = self.ring
        while ring.pending() > 0:
            sid, _chunk_no, n, buf = ring.peek()
            with self._lock:
                entry = self._entries.get(sid)
            if entry is None:
                self.orphan_chunks += 1
            else:
                entry.session.take_chunk(buf, n, BUFFER_WAIT_S)
                entry.received += 1
            del buf
            ring.release()
            moved += 1
            self.chunks += 1
        with self._lock:
            ready = [(sid, e) for sid, e in self._entries.items() if e.end is not None and e.received >= e.end[2]]
        for sid, entry in ready:
            self._finish(sid, entry, missing=0)
        return moved

    def _finish(self, sid: int, entry: _Entry, missing: int) -> None:
        assert entry.end is not None
        _records, records_lost, _chunks, result = entry.end
        session = entry.session
        session.records_lost += records_lost
        if missing:
            result = {**result, "notes": [*result.get("notes", []), f"{missing} chunk(s) never reached the writer"]}
        session.finish(result)
        with self._lock:
            self._entries.pop(sid, None)
        if records_lost:
            log.warning("telemetry_records_lost", run=str(session.run_dir), records=records_lost,
                        why="the loop process found the telemetry ring full")
