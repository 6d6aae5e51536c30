"""The loop process's ends of the channels to the server process and to ``scorbotctl``.

:class:`LoopEndpoint` is built by the service before the fork and plugged into the
:class:`~daemon.loop.ControlLoop` (``telemetry``, ``status_sink``, ``cycle_inputs``); after the
fork only the child uses it.  Per cycle it does bounded work only:

- at the start of the cycle (:meth:`cycle_inputs`): at most
  :data:`~daemon.ipc.stop_datagram.MAX_PER_CYCLE` stop/estop datagrams, each queued for this very
  cycle; requests whose reply deadline passed are cancelled (they never run late); a lost server
  process latches "server_lost" (a category-1 stop) and asks for the shutdown;
- after the cycle, in the period's spare time (:meth:`after_cycle`): at most
  :data:`REQUEST_BYTES_PER_CYCLE` bytes of requests read and the complete ones decoded (a
  trajectory arrives as arrays, :meth:`controller.trajectory.Trajectory.__reduce__`), replies,
  session ends and datagram answers sent without waiting.
"""
from __future__ import annotations

import collections
import concurrent.futures
import marshal
import pickle
import select
import socket
import struct
import time
from typing import Any

from daemon.ipc import frames, stop_datagram
from daemon.ipc.status_shm import StatusWriter
from daemon.loop_process.ring_telemetry import RingTelemetry
from daemon.operator import OperatorReply, OperatorRequest

#: Request bytes read per cycle (the rest of a large payload waits for the next cycles).
REQUEST_BYTES_PER_CYCLE = 64 << 10
#: Frames waiting to go to the server process; beyond this the oldest replies are dropped (the
#: server process is not reading: it is stuck or gone).
OUTBOX_FRAMES = 4096
#: Stop-datagram nonces remembered, so that a client's retry is answered, not acted on again.
ANSWERS_KEPT = 64
_UCRED = struct.Struct("3i")


class LoopEndpoint:
    """Channels of the loop process.

    Args:
        channel: the loop's end of the socket pair to the server process.
        stop_socket: the bound stop datagram socket (:mod:`daemon.ipc.stop_datagram`).
        status: the status shared memory's writer.
    """

    def __init__(self, channel: socket.socket, stop_socket: socket.socket | None, status: StatusWriter) -> None:
        self.channel, self.stop_socket, self.status = channel, stop_socket, status
        self.loop: Any = None                   # the ControlLoop, set by the service
        self._reader = frames.FrameReader(channel)
        self._outbox: collections.deque[memoryview] = collections.deque()
        self._answers: list[tuple[bytes, Any]] = []        # (datagram answer, address)
        self._waiting: list[tuple[int, concurrent.futures.Future]] = []    # (deadline ns, future) not yet taken
        self.telemetry = RingTelemetry(self._queue, self.flush, self.peer_alive)
        self.telemetry.status = status
        self.server_lost = ""                    # why, once the server process is gone
        self._lost_latched = False
        self._warned = False
        self.stop_datagrams = 0                  # datagrams read (statistics, tests)
        self._inputs_ns = 0                      # CLOCK_MONOTONIC [ns] of this cycle's inputs
        self._answered: dict[str, bytes | None] = {}   # nonce -> answer of the last stop datagrams
        # Whether there is anything to read, asked with one poll(0) per socket: a read that finds
        # nothing raises BlockingIOError, which cost ~25 us a cycle each on a slow host (two of
        # them were ~8 % of a 1 kHz DHP cycle), where the poll costs ~2 us.  A poll object is a
        # list of fds in this process, so one built before the fork works in the child.  The
        # service binds the stop socket after building the endpoint: its poll object follows
        # whatever socket ``stop_socket`` holds (built again when that changes).
        self._channel_poll = _poller(channel)
        self._stop_poll: select.poll | None = None
        self._stop_polled: socket.socket | None = None

    # ---- before the fork / in the child

    def prepare_child(self) -> None:
        """Non-blocking sockets (the child's first step after the fork)."""
        self.channel.setblocking(False)
        if self.stop_socket is not None:
            self.stop_socket.setblocking(False)
            self.stop_socket.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)

    def send_now(self, kind: int, body: bytes) -> None:
        """A frame sent at once, waiting if need be (before the loop cycles: hello, open failure)."""
        self.channel.setblocking(True)
        try:
            self.channel.sendall(frames.encode(kind, body))
        except OSError:
            self.server_lost = "the server process closed the channel"
        finally:
            self.channel.setblocking(False)

    def peer_alive(self) -> bool:
        return not self.server_lost

    # ---- in the cycle

    def cycle_inputs(self, now: float) -> None:
        """Start of a cycle (see the module docstring)."""
        loop = self.loop
        self._inputs_ns = time.monotonic_ns()
        if self.server_lost and not self._lost_latched:
            self._lost_latched = True
            loop.latch_fault("server_lost", f"server process lost: {self.server_lost}")
            loop.request_shutdown()
        if self._waiting:
            self._expire()
        sock = self.stop_socket
        if sock is not None:
            if sock is not self._stop_polled:
                self._stop_poll, self._stop_polled = _poller(sock), sock
            assert self._stop_poll is not None
            if self._stop_poll.poll(0):
                self._stop_datagrams()

    def _expire(self) -> None:
        now_ns = time.monotonic_ns()
        keep = []
        for deadline, fut in self._waiting:
            if fut.done() or fut.running():
                continue
            if now_ns > deadline:
                fut.cancel()        # RequestQueue skips it; the done callback says so
            else:
                keep.append((deadline, fut))
        self._waiting = keep

    def _stop_datagrams(self) -> None:
        sock = self.stop_socket
        assert sock is not None
        for _ in range(stop_datagram.MAX_PER_CYCLE):
            try:
                data, anc, _flags, addr = sock.recvmsg(stop_datagram.MAX_BYTES, socket.CMSG_SPACE(_UCRED.size))
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self.stop_datagrams += 1
            uid = next((_UCRED.unpack(d[:_UCRED.size])[1] for lvl, typ, d in anc
                        if lvl == socket.SOL_SOCKET and typ == socket.SCM_CREDENTIALS), None)
            parsed = stop_datagram.parse(data)
            if parsed is None:
                continue            # not a stop request: ignored (no answer to a stranger's noise)
            kind, nonce = parsed
            if nonce in self._answered:         # a retry of one already taken: the same answer, not again
                if addr and self._answered[nonce] is not None:
                    self._answers.append((self._answered[nonce], addr))
                continue
            self._answered[nonce] = None        # taken; its answer follows
            while len(self._answered) > ANSWERS_KEPT:
                self._answered.pop(next(iter(self._answered)))
            fut = self.loop.submit_prepared(OperatorRequest(kind, peer_uid=uid, source="stop socket"))
            fut.add_done_callback(lambda f, n=nonce, a=addr, k=kind, u=uid: self._answer_datagram(f, n, a, k, u))

    def _answer_datagram(self, fut: concurrent.futures.Future, nonce: str, addr: Any, kind: str,
                         uid: int | None) -> None:
        reply: OperatorReply = fut.result()
        state = reply.data.get("state") or self.loop.state.name
        answer = stop_datagram.encode_answer(nonce, reply.ok, state, self.loop.cycle_count, self._inputs_ns,
                                             reply.message)
        if nonce in self._answered:
            self._answered[nonce] = answer
        if addr:
            self._answers.append((answer, addr))
        self._event("operator_command", cmd=kind, peer_uid=uid, via="stop socket", ok=reply.ok, state=state)

    # ---- after the cycle

    def after_cycle(self) -> bool:
        """The period's spare time after a cycle (``ControlLoop.run(until=...)``); never True."""
        if not self._warned:
            self._warned = True
            for warning in self.loop.realtime_warnings:
                self._event("realtime_not_granted", detail=warning)
        if not self.server_lost and self._channel_poll.poll(0):    # data, end of file or an error
            try:
                got = self._reader.read_some(REQUEST_BYTES_PER_CYCLE)
            except frames.FrameError as exc:
                got, self.server_lost = [], f"broken channel: {exc}"
            for kind, body in got:
                self._frame(kind, body)
            if self._reader.eof and not self.server_lost:
                self.server_lost = "the server process closed the channel (it ended)"
        self.flush()
        if self._answers:
            self._send_answers()
        return False

    def _frame(self, kind: int, body: bytes) -> None:
        if kind == frames.SHUTDOWN:
            self.loop.request_shutdown()
        elif kind == frames.REQUEST:
            self._request(body)

    def _request(self, body: bytes) -> None:
        header, payload = frames.split_request(body)
        rid, kind, source, uid, deadline, session_id, run_dir, k, m, joints = marshal.loads(header)
        loop = self.loop
        trajectory = controller = session = None
        try:
            if kind == "run":
                trajectory, controller = pickle.loads(payload)
            if session_id is not None:
                if kind == "home":
                    holder = loop.activity.holder
                    k, m = holder.n_networks, len(holder.weight_trace())
                session = self.telemetry.session(session_id, run_dir, k, m)
        except Exception as exc:  # noqa: BLE001 - a request that cannot be read is refused, never fatal
            self._reply(rid, OperatorReply.internal(f"the loop process could not read the request: "
                                                    f"{type(exc).__name__}: {exc}"))
            return
        request = OperatorRequest(kind, trajectory=trajectory, controller=getattr(controller, "name", None),
                                  peer_uid=uid, source=source, joints=tuple(joints))
        fut = loop.submit_prepared(request, controller=controller, session=session)
        self._waiting.append((deadline, fut))
        fut.add_done_callback(lambda f, r=rid, c=kind: self._reply_future(r, c, f))

    def _reply_future(self, rid: int, kind: str, fut: concurrent.futures.Future) -> None:
        if fut.cancelled():
            self._reply(rid, OperatorReply.internal(f"'{kind}' was cancelled and will not run: the control loop did "
                                                    "not take it before its reply deadline (stuck or overloaded); "
                                                    "check the daemon's log and scorbotctl status"))
        else:
            self._reply(rid, fut.result())

    def _reply(self, rid: int, reply: OperatorReply) -> None:
        self._queue(frames.encode(frames.REPLY, marshal.dumps(
            (rid, reply.ok, reply.code, reply.message, dict(reply.data)))))

    def _event(self, event: str, **fields: Any) -> None:
        self._queue(frames.encode(frames.EVENT, marshal.dumps((event, fields))))

    def _queue(self, frame: bytes) -> None:
        if len(self._outbox) >= OUTBOX_FRAMES:
            self._outbox.popleft()
        self._outbox.append(memoryview(frame))

    def flush(self) -> bool:
        """Send what the socket takes now; True when the outbox is empty."""
        box = self._outbox
        while box and not self.server_lost:
            try:
                n = self.channel.send(box[0])
            except (BlockingIOError, InterruptedError):
                return False
            except OSError as exc:
                self.server_lost = f"the channel failed: {exc}"
                return False
            if n < len(box[0]):
                box[0] = box[0][n:]
                return False
            box.popleft()
        return not box

    def _send_answers(self) -> None:
        sock = self.stop_socket
        assert sock is not None
        for data, addr in self._answers:
            try:
                sock.sendto(data, addr)
            except OSError:
                continue    # the client is gone or its queue is full: it asks again or reads the status
        self._answers.clear()

    def close(self) -> None:
        self.flush()
        for s in (self.channel, self.stop_socket):
            if s is not None:
                s.close()


def _poller(sock: socket.socket) -> select.poll:
    """A poll object for ``sock``: it reports readable data, the peer's end (POLLHUP) and errors
    (POLLERR, POLLNVAL: the read that follows turns them into end of file)."""
    poller = select.poll()
    poller.register(sock, select.POLLIN)
    return poller
