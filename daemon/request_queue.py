"""Operator requests on their way from other threads to the loop thread, and their answers.

A request is prepared in the caller's thread (:meth:`daemon.loop.ControlLoop.submit`) and queued
as a :class:`PendingRequest`; the loop takes the queue once a cycle (:meth:`RequestQueue.take`),
acts on each request and answers it through its future before the cycle's write.  A request the
server cancelled (its reply timed out) is skipped; a refused or skipped request's run directory
goes.
"""
from __future__ import annotations

import concurrent.futures
import queue
from collections.abc import Callable
from dataclasses import dataclass

from controller.base import TrackingController
from daemon.operator import OperatorReply, OperatorRequest
from daemon.telemetry import Session, TelemetryWriter


@dataclass
class PendingRequest:
    """A request, its future and what was prepared for it (a run's controller, its session)."""

    request: OperatorRequest
    future: concurrent.futures.Future
    controller: TrackingController | None = None
    session: Session | None = None


#: handle(pending, now_s): the reply, or None when the request is answered in a later cycle.
RequestHandler = Callable[[PendingRequest, float], "OperatorReply | None"]
Replies = list[tuple[PendingRequest, OperatorReply]]


def resolve(p: PendingRequest, reply: OperatorReply) -> None:
    """Answer ``p`` (once: a future already answered or cancelled keeps its answer)."""
    if not p.future.done():
        try:
            p.future.set_result(reply)
        except concurrent.futures.InvalidStateError:
            return   # a queued request the server cancelled between the check and the answer


class RequestQueue:
    """The thread-safe queue of prepared requests; ``writer`` discards unused run directories."""

    def __init__(self, writer: TelemetryWriter) -> None:
        self._writer = writer
        self._queue: queue.SimpleQueue[PendingRequest] = queue.SimpleQueue()

    def put(self, p: PendingRequest) -> None:
        """Queue ``p`` for the next cycle (any thread)."""
        self._queue.put(p)

    def take(self, handle: RequestHandler, now: float, replies: Replies) -> None:
        """Act on every queued request (loop thread); the replies to give go into ``replies``.
        A handler that raises answers "internal": a bug must not stop the loop."""
        if self._queue.empty():   # the usual cycle; a request queued just now is taken next cycle
            return
        while True:
            try:
                p = self._queue.get_nowait()
            except queue.Empty:
                return
            if not p.future.set_running_or_notify_cancel():
                # The server cancelled it (its reply timed out; the client was told it will not
                # run): skip it, and its run directory goes.
                if p.session is not None:
                    self._writer.discard(p.session)
                continue
            try:
                reply = handle(p, now)
            except Exception as exc:  # a bug must not stop the loop: answer and keep the arm safe
                reply = OperatorReply.internal(f"{type(exc).__name__}: {exc}")
            if reply is None:
                continue                 # answered in a later cycle (reset)
            if not reply.ok and p.session is not None:
                self._writer.discard(p.session)
            replies.append((p, reply))

    def answer_all(self, reply: OperatorReply) -> None:
        """Answer every queued request with ``reply`` without acting on it; their run directories go."""
        while True:
            try:
                p = self._queue.get_nowait()
            except queue.Empty:
                return
            if p.session is not None:
                self._writer.discard(p.session)
            resolve(p, reply)
