"""The control loop as the server process sees it: requests over the channel, status from shm.

:class:`LoopProxy` has the loop's operator interface (``submit``, ``status``, ``cycle_count``,
``request_shutdown``), so the command handler and the monitor do not care which process the
loop runs in.  ``submit`` does the expensive preparation here (the tracking controller, the run
directory and header.json), then sends the request, with the trajectory as a pickle of arrays,
and a reply deadline; a reader thread resolves the futures from the loop's REPLY frames, hands
SESSION_END frames to the telemetry drain and logs EVENT frames.  When the channel closes the
loop process has ended: pending requests are answered "internal", the status turns FAULT
("loop_process_died") and :attr:`ended` is set for the service.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import itertools
import marshal
import os
import pickle
import signal
import socket
import threading
import time
from typing import Any

import structlog

from daemon.ipc import frames
from daemon.ipc.status_shm import StatusReader
from daemon.operator import REQUEST_KINDS, FaultRecord, OperatorReply, OperatorRequest, StatusSnapshot
from daemon.server_process.telemetry_drain import TelemetryDrain
from daemon.thread_names import named

log = structlog.get_logger("scorbotd")

#: How long sending one request may wait for the loop process to read it [s].
SEND_TIMEOUT_S = 5.0


class LoopProxy:
    """See the module docstring.

    Args:
        channel: the server's end of the socket pair (blocking).
        status: the status shared memory's reader.
        drain: the telemetry drain (sessions for run and home requests).
        template: the service's copy of the loop from before the fork: it builds trackers and
            knows the hold law's sizes exactly as the loop process's copy does; it never cycles.
        pid: the loop process.
        reply_timeout_s: a request the loop has not taken by then is cancelled there.
    """

    def __init__(self, channel: socket.socket, status: StatusReader, drain: TelemetryDrain, template: Any,
                 pid: int, reply_timeout_s: float) -> None:
        self.channel, self._reader_status, self.drain = channel, status, drain
        self.template, self.pid, self.reply_timeout_s = template, pid, reply_timeout_s
        channel.settimeout(SEND_TIMEOUT_S)     # sendall's bound; the reader thread just reads again
        self._frames = frames.FrameReader(channel)
        self._ids = itertools.count(1)
        self._pending: dict[int, tuple[concurrent.futures.Future, int | None, str]] = {}
        self._lock = threading.Lock()           # pending requests
        self._send_lock = threading.Lock()
        self._status_lock = threading.Lock()
        self._status_cache: tuple[Any, ...] | None = None
        self._thread: threading.Thread | None = None
        self.ended = threading.Event()
        self.died = ""                           # why the status says FAULT after the loop ended
        self.realtime_warnings: list[str] = []

    # ---- start-up

    def wait_hello(self) -> str | None:
        """Wait for the loop process to open its driver: None when it cycles, else why not."""
        while True:
            got = self._frames.read_blocking()
            for kind, body in got:
                if kind == frames.HELLO:
                    return None
                if kind == frames.OPEN_FAILED:
                    return marshal.loads(body)[0]
            if self._frames.eof:
                return "the loop process ended before it opened the driver"

    def start(self) -> None:
        self._thread = threading.Thread(target=named(self._read, "loop-channel"), name="scorbotd-loop-channel",
                                        daemon=True)
        self._thread.start()

    # ---- the loop's operator interface

    @property
    def cycle_count(self) -> int:
        return self.status().cycle

    def status(self) -> StatusSnapshot:
        """The loop's last published snapshot (FAULT once the loop process has died); the same
        object until the loop publishes again.  The run's final result is joined by the command
        handler from the telemetry writer (daemon/run_outcome.py)."""
        with self._status_lock:
            snap = self._reader_status.read()
            assert snap is not None, "the loop publishes its first status before the fork"
            # The loop process's records that found no ring slot count as dropped in the
            # writer's health (they never reach it).
            self.drain.writer.records_lost = self._reader_status.records_lost
            cached = self._status_cache
            if cached is not None and cached[0] is snap and cached[1] == self.died:
                return cached[2]
            out = snap
            if self.died:
                out = dataclasses.replace(out, state="FAULT", faults=(*out.faults, FaultRecord(
                    out.time_s, out.cycle, "loop_process_died", 0, self.died)))
            self._status_cache = (snap, self.died, out)
            return out

    def submit(self, request: OperatorRequest) -> concurrent.futures.Future:
        """Prepare ``request`` here and send it to the loop process (any thread).  The future is
        answered by the loop's reply; it cannot be cancelled from this side (the loop cancels a
        request it did not take by the deadline, and says so)."""
        fut: concurrent.futures.Future = concurrent.futures.Future()
        fut.set_running_or_notify_cancel()
        kind = request.kind
        if kind not in REQUEST_KINDS:
            fut.set_result(OperatorReply.bad_request(f"unknown request kind {kind!r}; one of {', '.join(REQUEST_KINDS)}"))
            return fut
        if self.ended.is_set():
            fut.set_result(OperatorReply.refused(f"the control loop process has ended ({self.died or 'shutdown'})"))
            return fut
        sid, run_dir, k, m, payload = None, None, 0, 0, b""
        try:
            if kind == "run":
                if request.trajectory is None:
                    fut.set_result(OperatorReply.bad_request("run needs a trajectory"))
                    return fut
                name = request.controller or "dhp"
                try:
                    controller = self.template.new_tracker(name)
                except ValueError as exc:
                    fut.set_result(OperatorReply.bad_request(str(exc)))
                    return fut
                k, m = controller.n_networks, len(controller.weight_trace())
                sid, session = self.drain.begin(request.trajectory.name, name, k, m)
                payload = pickle.dumps((request.trajectory, controller), protocol=pickle.HIGHEST_PROTOCOL)
            elif kind == "home":
                holder = self.template.activity.holder
                k, m = holder.n_networks, len(holder.weight_trace())
                sid, session = self.drain.begin("homing", "hold", k, m)
            if sid is not None:
                run_dir = str(session.run_dir) if session.run_dir else None
        except OSError as exc:
            fut.set_result(OperatorReply.internal(f"cannot create the run directory: {exc}"))
            return fut
        rid = next(self._ids)
        deadline_ns = time.monotonic_ns() + int(self.reply_timeout_s * 1e9)
        header = marshal.dumps((rid, kind, request.source, request.peer_uid, deadline_ns, sid, run_dir, k, m,
                                tuple(request.joints)))
        with self._lock:
            self._pending[rid] = (fut, sid, kind)
        try:
            with self._send_lock:
                self.channel.sendall(frames.encode_request(header, payload))
        except (OSError, frames.FrameError) as exc:
            self._answer(rid, OperatorReply.internal(f"the request could not reach the control loop process: {exc}"))
        return fut

    def request_shutdown(self) -> None:
        """The loop process's controlled stop (SIGTERM: it works even when the channel is full)."""
        try:
            os.kill(self.pid, signal.SIGTERM)
        except ProcessLookupError:
            return

    # ---- the reader thread

    def _read(self) -> None:
        try:
            while not self._frames.eof:
                try:
                    got = self._frames.read_blocking()
                except frames.FrameError as exc:
                    log.error("loop_channel_broken", error=str(exc))
                    break
                for kind, body in got:
                    try:
                        self._frame(kind, body)
                    except Exception as exc:  # noqa: BLE001 - one bad frame must not end the reader
                        log.error("loop_frame_unreadable", kind=chr(kind) if 32 <= kind < 127 else kind,
                                  bytes=len(body), error=f"{type(exc).__name__}: {exc}")
        finally:
            # Whatever ends the reader, the service must learn that the loop is gone (it waits for
            # ``ended`` to report loop_process_died and exit); a reader that died silently hung it.
            self._ended()

    def _frame(self, kind: int, body: bytes) -> None:
        if kind == frames.REPLY:
            rid, ok, code, message, data = marshal.loads(body)
            self._answer(rid, OperatorReply(ok, code, message, data))
        elif kind == frames.SESSION_END:
            self.drain.end(*marshal.loads(body))
        elif kind == frames.EVENT:
            event, fields = marshal.loads(body)
            if event == "realtime_not_granted":
                self.realtime_warnings.append(fields.get("detail", ""))    # the monitor logs them
            else:
                log.info(event, **fields)

    def _answer(self, rid: int, reply: OperatorReply) -> None:
        with self._lock:
            entry = self._pending.pop(rid, None)
        if entry is None:
            return
        fut, sid, _kind = entry
        if not reply.ok and sid is not None:
            self.drain.discard(sid)
        if not fut.done():
            fut.set_result(reply)

    def _ended(self) -> None:
        with self._lock:
            pending, self._pending = list(self._pending.items()), {}
        for _rid, (fut, sid, kind) in pending:
            if sid is not None:
                self.drain.discard(sid)
            if not fut.done():
                fut.set_result(OperatorReply.internal(f"'{kind}' has no answer: the control loop process ended"))
        self.ended.set()

    def mark_died(self, why: str) -> None:
        """The loop process ended unasked: the status says FAULT from now on."""
        with self._status_lock:
            self.died = why
