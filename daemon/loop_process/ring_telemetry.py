"""The loop process's telemetry: sessions that record into the shared-memory ring.

:class:`RingSession` has the loop-side interface of :class:`daemon.telemetry.Session` (``row``,
``commit``, ``finish``, the counts) that :class:`daemon.sessions.Sessions` uses, over a slot of
:class:`~daemon.ipc.telemetry_ring.TelemetryRing` instead of a private buffer pool; a session's
end crosses to the server process as a SESSION_END frame naming how many chunks it published,
so the server writes result.json after the last of them.  :class:`RingTelemetry` stands where the
loop otherwise holds its :class:`~daemon.telemetry.TelemetryWriter`.
"""
from __future__ import annotations

import marshal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from daemon.ipc import frames
from daemon.ipc.telemetry_ring import TelemetryRing
from daemon.telemetry import ChunkBuffer


class RingTelemetry:
    """The writer-facing side of the loop in the loop process.

    Args:
        send: queues a frame for the server process (sent after the cycle).
        flush: sends what is queued; True when nothing is left.
        peer_alive: False once the server process is gone (nothing will drain the ring).
    """

    def __init__(self, send: Callable[[bytes], None], flush: Callable[[], bool],
                 peer_alive: Callable[[], bool]) -> None:
        self.ring: TelemetryRing | None = None    # attached by the service once the sizes are known
        self.status: Any = None                   # the StatusWriter that carries records_lost
        self._send, self._flush, self._peer_alive = send, flush, peer_alive
        self.errors: list[str] = []
        self.started = False
        #: Records no slot was free for, over every session.
        self.records_lost = 0

    def start(self) -> None:
        self.started = True

    def stop(self, timeout_s: float = 5.0) -> bool:
        """Wait (at most ``timeout_s``) until the server process has drained the ring."""
        done = self.drain(timeout_s)
        self.started = False
        return done

    def drain(self, timeout_s: float = 30.0) -> bool:
        """Wait until the ring is drained and every frame sent, or the server process is gone."""
        deadline = time.monotonic() + timeout_s
        while self._peer_alive():
            sent = self._flush()
            if sent and (self.ring is None or self.ring.empty()):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.002)
        return self.ring is None or self.ring.empty()

    def report_unwritten(self, why: str) -> None:
        if self.ring is not None and not self.ring.empty():
            self.errors.append(f"telemetry ring: {self.ring.pending()} chunk(s) not drained ({why})")

    def discard(self, session: "RingSession") -> None:
        """A refused request's session records nothing (the server process removes its
        directory when it reads the refusal)."""
        session.finished = True

    def lost_one(self) -> None:
        """A record found no slot: counted here and in the shared status."""
        self.records_lost += 1
        if self.status is not None:
            self.status.records_lost = self.records_lost

    def session(self, session_id: int, run_dir: str | None, k: int, m: int) -> "RingSession":
        return RingSession(self, session_id, Path(run_dir) if run_dir else None, k, m)

    def _claim(self, k: int, m: int) -> tuple[int, ChunkBuffer] | None:
        return None if self.ring is None else self.ring.claim(k, m)

    def _ended(self, session: "RingSession", result: dict[str, Any]) -> None:
        self._send(frames.encode(frames.SESSION_END, marshal.dumps(
            (session.session_id, session.records, session.records_lost, session.chunks, result))))


class RingSession:
    """One recording in the loop process (see the module docstring)."""

    def __init__(self, telemetry: RingTelemetry, session_id: int, run_dir: Path | None, k: int, m: int) -> None:
        self._telemetry = telemetry
        self.session_id, self.run_dir, self.k, self.m = session_id, run_dir, k, m
        self.records = 0
        self.records_lost = 0
        self.chunks = 0
        self.finished = False
        self.result: dict[str, Any] | None = None    # the server process computes it
        self._slot: tuple[int, ChunkBuffer] | None = None
        self._i = 0

    def row(self) -> tuple[ChunkBuffer, int] | None:
        """The chunk and row to fill this cycle; None when the ring is full (the record is lost)."""
        if self._slot is None:
            self._slot = self._telemetry._claim(self.k, self.m)
            if self._slot is None:
                self.records_lost += 1
                self._telemetry.lost_one()
                return None
        return self._slot[1], self._i

    def commit(self) -> None:
        self._i += 1
        self.records += 1
        if self._slot is not None and self._i >= len(self._slot[1].rows):
            self._publish()

    def finish(self, result: dict[str, Any]) -> None:
        """Publish the partial chunk and tell the server process how the session ended (once)."""
        if self.finished:
            return
        self.finished = True
        self._publish()
        self._telemetry._ended(self, result)

    def _publish(self) -> None:
        if self._slot is None:
            return
        ring = self._telemetry.ring
        assert ring is not None
        # A claimed slot is always published, empty or not: the ring hands slots over in order.
        ring.publish(self._slot[0], self.session_id, self.chunks, self._i, self.k, self.m)
        self.chunks += 1
        self._slot, self._i = None, 0
