"""The operator socket: a Unix stream server speaking :mod:`daemon.protocol`.

One acceptor thread, one thread per client up to ``max_clients``, plus one reserved slot that
serves a single stop / estop / status when they are all taken (more are answered "refused" and
closed).  Each client thread reads lines, checks them with :func:`protocol.decode_request` and
hands them to :class:`CommandHandler`, which talks to the control loop only through
``submit()`` (motion and state commands) and ``status()`` (a snapshot published each cycle).
Nothing here can block the loop: the loop never waits on a client, and an oversized, malformed
or silent client gets an error reply or a closed connection.  The peer uid (``SO_PEERCRED``) of
every command that changes the arm's state is logged.
"""
from __future__ import annotations

import concurrent.futures
import os
import selectors
import socket
import stat
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import structlog

from config.schema import ConfigError
from controller.arm import ArmConfig
from controller.trajectory import TrajectoryLimitError
from daemon import protocol
from daemon.ipc.socket_files import set_socket_group
from daemon.operator import OperatorReply, OperatorRequest
from daemon.protocol import Reply, Request
from daemon.thread_names import named
from daemon.run_outcome import with_final_result
from daemon.safety import Event, State, refusal_in

if TYPE_CHECKING:
    from daemon.loop import LoopConfig     # its settings only; the loop core runs in the other process

log = structlog.get_logger("scorbotd.server")


@dataclass(frozen=True)
class Peer:
    """The connected process as the kernel reports it (SO_PEERCRED)."""

    pid: int
    uid: int
    gid: int


class LoopPort(Protocol):
    """What the server needs of the control loop (daemon.loop.ControlLoop, or a test fake)."""

    def submit(self, request: OperatorRequest) -> concurrent.futures.Future[OperatorReply]: ...

    def status(self) -> Any: ...


class TelemetryPort(Protocol):
    """What the status needs of the telemetry writer (daemon.telemetry.TelemetryWriter)."""

    def health(self) -> Any: ...

    def final_result(self, run_dir: str | None) -> dict[str, Any] | None: ...


def peer_credentials(sock: socket.socket) -> Peer:
    """The peer's pid, uid and gid; -1 each if the kernel does not say."""
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
        return Peer(*struct.unpack("3i", raw))
    except OSError:
        return Peer(-1, -1, -1)


# --------------------------------------------------------------------------- commands

class CommandHandler:
    """Serves one decoded request: status and runs directly, the rest through the loop.

    ``run`` parses and validates the trajectory here, in the client's thread, so the loop only
    swaps references; it takes a shipped trajectory's name or an inline mapping, never a path
    (a client could otherwise make the daemon read any file it can, FIFOs and devices included).
    A command the loop does not take within ``reply_timeout_s`` is cancelled (it never runs
    later) and gets an ``internal`` reply saying so; the daemon keeps serving.  ``status_period_s``
    (how often the loop publishes a quiet status: the period, or a few periods at periods under
    ``loop.status_interval_s``) paces a client that polls status faster than the loop publishes it.
    ``telemetry`` (the writer) adds the status's ``telemetry`` health and completes its
    ``last_result`` with the writer's final result (daemon/run_outcome.py).  ``loop_config``
    adds the status's ``realtime``: the real-time settings the loop process asked for and the
    ones the system refused (the loop's ``realtime_warnings``), so an operator sees whether the
    isolation the deployment relies on is in force.
    """

    def __init__(self, loop: LoopPort, *, arm: ArmConfig, run_root: Path | None,
                 reply_timeout_s: float = 5.0, status_period_s: float = 0.0,
                 telemetry: TelemetryPort | None = None, loop_config: LoopConfig | None = None) -> None:
        self.loop, self.arm, self.run_root, self.reply_timeout_s = loop, arm, run_root, reply_timeout_s
        self.status_period_s = status_period_s
        self.telemetry = telemetry
        self.loop_config = loop_config
        self._status_cache: tuple[Any, dict[str, Any]] | None = None

    def __call__(self, request: Request, peer: Peer) -> Reply:
        if request.cmd == "ping":
            return Reply(True, protocol.OK, "pong", {"pid": os.getpid()}, request.id)
        if request.cmd == "status":
            return Reply(True, protocol.OK, "", self._status_dict(), request.id)
        if request.cmd == "runs":
            return Reply(True, protocol.OK, "", {"runs": self._runs(request.args.get("limit", 50))}, request.id)
        if request.cmd == "prune":
            return self._prune(request, peer)
        if request.cmd == "run":
            return self._run(request, peer)
        if request.cmd == "commission":
            joint = request.args.get("joint")
            op = OperatorRequest("commission", peer_uid=peer.uid, source="socket",
                                 joints=(joint,) if joint is not None else (1, 2, 3))
            return self._submit(op, request, peer)
        return self._submit(OperatorRequest(request.cmd, peer_uid=peer.uid, source="socket"), request, peer)

    def _realtime(self) -> dict[str, Any]:
        cfg = self.loop_config
        return {"priority": cfg.realtime_priority, "lock_memory": cfg.lock_memory,
                "cpu_affinity": None if cfg.cpu_affinity is None else list(cfg.cpu_affinity),
                "timer_slack_ns": cfg.timer_slack_ns, "spin_wait_s": cfg.spin_wait_s,
                # The loop process reports its refusals after its first cycle (LoopProxy).
                "not_granted": [str(w) for w in getattr(self.loop, "realtime_warnings", [])]}

    def _status_dict(self) -> dict[str, Any]:
        # A client asking again before the loop has published a new snapshot waits one period
        # (sleeping, without the GIL) instead of spinning: polling "as fast as it can" then costs
        # the loop nothing (bench/status_polling.py), and the dict is built once per snapshot.
        snap = self.loop.status()
        cached = self._status_cache
        if cached is not None and cached[0] is snap and self.status_period_s > 0:
            time.sleep(self.status_period_s)
            snap = self.loop.status()
        if cached is None or cached[0] is not snap:
            cached = (snap, protocol.plain_json(snap.to_dict()))
            self._status_cache = cached
        if self.telemetry is None and self.loop_config is None:
            return cached[1]
        data = dict(cached[1])
        if self.loop_config is not None:
            data["realtime"] = self._realtime()
        if self.telemetry is None:
            return data
        # The writer's view changes without the loop (a retry succeeds): joined on every read.
        data["telemetry"] = protocol.plain_json(self.telemetry.health().to_dict())
        last = data.get("last_result")
        if last is not None:
            data["last_result"] = protocol.plain_json(
                with_final_result(last, self.telemetry.final_result(last.get("run_dir"))))
        return data

    def _runs(self, limit: int) -> list[dict[str, Any]]:
        if self.run_root is None:
            return []
        from daemon.telemetry import list_runs

        return [_run_entry(r) for r in list_runs(self.run_root)][-limit:]

    def _prune(self, request: Request, peer: Peer) -> Reply:
        from daemon.run_retention import prune_runs

        keep = request.args["keep"]
        if self.run_root is None:
            return Reply(True, protocol.OK, "no run directory: nothing to prune", {"removed": [], "kept": 0,
                                                                                  "keep": keep, "failed": []},
                         request.id)
        run = self.loop.status().run
        result = prune_runs(self.run_root, keep, active=run.run_dir if run is not None else None)
        log.info("runs_pruned", peer_uid=peer.uid, removed=len(result.removed), kept=result.kept,
                 failed=list(result.failed))
        data = result.to_dict(keep)
        if result.failed:
            return Reply(False, protocol.INTERNAL, f"could not remove {len(result.failed)} run(s): "
                         f"{'; '.join(result.failed)}", data, request.id)
        return Reply(True, protocol.OK, f"removed {len(result.removed)} run(s), kept {result.kept}", data, request.id)

    def _run(self, request: Request, peer: Peer) -> Reply:
        from config.loader import load_trajectory, shipped_trajectory_path, trajectory_from_mapping

        refusal = self._refusal_now(Event.RUN)
        if refusal is not None:        # before any parsing or validation: the state cannot take it
            log.info("command_refused", cmd=request.cmd, peer_uid=peer.uid, code=protocol.REFUSED, reason=refusal)
            return Reply.error(protocol.REFUSED, refusal, request.id, {"state": self.loop.status().state})
        spec_ = request.args["trajectory"]
        try:
            if isinstance(spec_, str):      # a name only: the daemon never opens a file a client names
                traj = load_trajectory(shipped_trajectory_path(spec_, otherwise=_MAPPING_HINT), arm=self.arm)
            else:
                traj = trajectory_from_mapping(spec_, source="run request", arm=self.arm)
        except TrajectoryLimitError as exc:
            return Reply.error(protocol.REFUSED, f"the trajectory breaks the arm's limits: {exc}; "
                               "edit the trajectory file and try again", request.id)
        except ConfigError as exc:        # the key path lets scorbotctl name the line in its file
            return Reply.error(protocol.BAD_REQUEST, f"bad trajectory: {exc}", request.id,
                               data={"error": {"key": exc.key, "value": exc.value, "allowed": exc.allowed}})
        except ValueError as exc:
            return Reply.error(protocol.BAD_REQUEST, f"bad trajectory: {exc}", request.id)
        controller = request.args.get("controller") or "dhp"
        op = OperatorRequest("run", trajectory=traj, controller=controller, peer_uid=peer.uid, source="socket")
        return self._submit(op, request, peer)

    def _refusal_now(self, event: Event) -> str | None:
        """Why the published state refuses ``event`` (None: it may; the loop decides again)."""
        snap = self.loop.status()
        try:
            state = State[snap.state]
        except KeyError:
            return None
        refusal = refusal_in(state, tuple(snap.faults), event, tuple(snap.homed))
        if refusal is not None and event is Event.RUN and state is State.ENABLED:
            refusal += "".join(f" ({w})" for w in snap.unhomed_why)     # as the loop says it
        return refusal

    def _submit(self, op: OperatorRequest, request: Request, peer: Peer) -> Reply:
        event = "motion_command" if request.cmd in protocol.MOTION_COMMANDS else "operator_command"
        log.info(event, cmd=request.cmd, peer_uid=peer.uid, peer_pid=peer.pid,
                 trajectory=op.trajectory.name if op.trajectory else None, controller=op.controller)
        fut = self.loop.submit(op)
        try:
            answer = fut.result(timeout=self.reply_timeout_s)
        except concurrent.futures.TimeoutError:
            answer = self._after_timeout(fut, request, peer)
            if isinstance(answer, Reply):
                return answer
        if not answer.ok:
            log.info("command_refused", cmd=request.cmd, peer_uid=peer.uid, code=answer.code, reason=answer.message)
        return Reply(answer.ok, answer.code, answer.message, dict(answer.data), request.id)

    def _after_timeout(self, fut: concurrent.futures.Future[OperatorReply], request: Request,
                       peer: Peer) -> OperatorReply | Reply:
        """Cancel a request the loop has not taken, so that a command the client was told had
        failed never runs later; if the loop took it just now, its answer (waited for once more)."""
        if fut.cancel():
            log.warning("command_cancelled", cmd=request.cmd, peer_uid=peer.uid, waited_s=self.reply_timeout_s)
            return Reply.error(protocol.INTERNAL, f"'{request.cmd}' was cancelled and will not run: the control "
                               f"loop was busy for {self.reply_timeout_s:g} s (stuck or gone); check the "
                               "daemon's log and scorbotctl status", request.id)
        try:
            return fut.result(timeout=self.reply_timeout_s)
        except concurrent.futures.TimeoutError:
            return Reply.error(protocol.INTERNAL, f"the control loop took '{request.cmd}' late and has not "
                               "answered; its outcome is unknown: check scorbotctl status and the daemon's log",
                               request.id)


#: What else ``run`` accepts besides a shipped name (the error for a path says so).
_MAPPING_HINT = ("a trajectory mapping; the daemon reads no file a client names: "
                 "scorbotctl run FILE reads the file and sends its content")


def _run_entry(summary: Any) -> dict[str, Any]:
    """A daemon.telemetry.RunSummary as plain data with the directory's ``name``."""
    data = protocol.plain_json(summary.to_dict())
    data["name"] = Path(data["path"]).name
    return data


# --------------------------------------------------------------------------- the socket

Handler = Callable[[Request, Peer], Reply]

#: What a client on the reserved slot may ask (one request per connection): the operator's way
#: to stop the arm when idle or hostile clients hold every ordinary slot.
RESERVED_COMMANDS = frozenset({"stop", "estop", "status", "ping"})
#: A client on the reserved slot must send its request within this long [s] (it cannot camp there).
RESERVED_WAIT_S = 2.0
#: Longest request line on the reserved slot [bytes] (its commands take no arguments).
RESERVED_LINE_BYTES = 4096
#: How often the acceptor checks that its socket file still exists [s] (re-created if not).
SOCKET_CHECK_S = 0.5


class OperatorServer:
    """Listens on ``path``; call :meth:`start` once and :meth:`close` once (idempotent).

    Up to ``max_clients`` clients are served, each closed after ``idle_timeout_s`` of silence.
    When they are all taken, one more client gets the reserved slot: it is served a single
    request if that is one of :data:`RESERVED_COMMANDS` sent within :data:`RESERVED_WAIT_S`
    (anything else is refused "too many clients"), then closed, so stop and estop always get
    through.  Clients beyond that are refused at once.  The acceptor checks every
    :data:`SOCKET_CHECK_S` that the socket file is still there and re-creates it (with a
    warning in the log) when it has disappeared.

    Raises (from :meth:`start`):
        OSError: the path is taken by a live server or by something that is not a socket, or the
            folder cannot be created.
    """

    def __init__(self, path: str | Path, handler: Handler, *, mode: int = 0o660, group: str | None = None,
                 max_clients: int = 16, idle_timeout_s: float = 300.0,
                 max_line_bytes: int = protocol.MAX_LINE_BYTES) -> None:
        self.path = Path(path)
        self.handler, self.mode, self.group = handler, mode, group
        self.max_clients, self.idle_timeout_s, self.max_line_bytes = max_clients, idle_timeout_s, max_line_bytes
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._clients: set[socket.socket] = set()
        self._reserved: socket.socket | None = None     # the one client on the reserved slot
        self._lock = threading.Lock()
        self.served = 0            # requests answered (for statistics)
        self.recreated = 0         # times the socket file was re-created after it disappeared
        self._identity: tuple[int, int] | None = None    # (st_dev, st_ino) of our socket file
        self._taken_warned = self._recreate_failed_warned = False

    # ---- lifecycle

    def start(self) -> None:
        """:meth:`bind`, then :meth:`serve`."""
        self.bind()
        self.serve()

    def bind(self) -> None:
        """Create and bind the listening socket (no thread yet: the service forks after this)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._remove_stale()
        self._listener = self._bind()

    def serve(self) -> None:
        """Start accepting clients (after :meth:`bind`)."""
        self._thread = threading.Thread(target=named(self._accept_loop, "socket-accept"), name="scorbotd-socket",
                                        daemon=True)
        self._thread.start()
        log.info("socket_listening", path=str(self.path), mode=oct(self.mode), group=self.group)

    def _bind(self) -> socket.socket:
        """A listening socket at :attr:`path` with its mode and group (remembers its inode)."""
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.bind(str(self.path))
            os.chmod(self.path, self.mode)
            set_socket_group(self.path, self.group)
            sock.listen(64)
            st = os.lstat(self.path)
        except OSError:
            sock.close()
            raise
        self._identity = (st.st_dev, st.st_ino)
        return sock

    def _socket_file_check(self) -> socket.socket | None:
        """Called by the acceptor every :data:`SOCKET_CHECK_S`: if the socket file has gone
        (deleted by hand, a tmp cleaner), a new listener on a re-created one (the caller swaps
        it in); a path taken by something else is only warned about, once (never deleted)."""
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            st = None
        except OSError:
            return None
        if st is not None:
            if (st.st_dev, st.st_ino) != self._identity and not self._taken_warned:
                self._taken_warned = True
                log.warning("socket_path_taken", path=str(self.path),
                            detail="something else replaced the socket file; clients cannot reach this daemon")
            return None
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sock = self._bind()
        except OSError as exc:
            if not self._recreate_failed_warned:
                self._recreate_failed_warned = True
                log.error("socket_recreate_failed", path=str(self.path), error=str(exc))
            return None
        self._taken_warned = self._recreate_failed_warned = False
        self.recreated += 1
        log.warning("socket_recreated", path=str(self.path),
                    detail="the socket file had disappeared; listening on a new one")
        return sock

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._listener is not None:
            self._listener.close()
            self._listener = None
            try:
                st = os.lstat(self.path)
                if (st.st_dev, st.st_ino) == self._identity:    # never another's file
                    self.path.unlink()
            except FileNotFoundError:
                pass
        with self._lock:
            clients = [*self._clients, *([self._reserved] if self._reserved is not None else [])]
        for c in clients:
            _shutdown(c)

    def forget_listener(self) -> None:
        """Close the listening socket without removing its path (the forked loop process's copy)."""
        if self._listener is not None:
            self._listener.close()
            self._listener = None

    def __enter__(self) -> "OperatorServer":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def client_count(self) -> int:
        with self._lock:
            return len(self._clients) + (self._reserved is not None)

    def _remove_stale(self) -> None:
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise OSError(f"{self.path} exists and is not a socket; remove it or choose another --socket")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.settimeout(0.5)
            probe.connect(str(self.path))
        except OSError:
            self.path.unlink()              # nobody listens: a socket left by a crashed daemon
            return
        finally:
            probe.close()
        raise OSError(f"another daemon is listening on {self.path}; stop it first or choose another --socket")

    # ---- accepting

    def _accept_loop(self) -> None:
        assert self._listener is not None
        self._listener.setblocking(False)
        next_check = time.monotonic() + SOCKET_CHECK_S
        with selectors.DefaultSelector() as sel:
            sel.register(self._listener, selectors.EVENT_READ)
            while not self._stop.is_set():
                if time.monotonic() >= next_check:
                    next_check = time.monotonic() + SOCKET_CHECK_S
                    fresh = self._socket_file_check()
                    if fresh is not None:
                        sel.unregister(self._listener)
                        old, self._listener = self._listener, fresh
                        old.close()
                        fresh.setblocking(False)
                        sel.register(fresh, selectors.EVENT_READ)
                if not sel.select(timeout=0.2):
                    continue
                try:
                    conn, _ = self._listener.accept()
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError as exc:
                    log.error("socket_accept_failed", error=str(exc))
                    continue
                self._admit(conn)

    def _admit(self, conn: socket.socket) -> None:
        conn.setblocking(True)
        serve: Callable[[socket.socket], None] | None = None
        with self._lock:
            if len(self._clients) < self.max_clients:
                self._clients.add(conn)
                serve = self._serve
            elif self._reserved is None:
                self._reserved = conn
                serve = self._serve_reserved
        if serve is None:
            try:
                conn.settimeout(0.5)
                conn.sendall(protocol.encode_reply(self._full_reply()))
            except OSError:
                pass
            _shutdown(conn)
            return
        os_name = "socket-client" if serve == self._serve else "socket-reserved"
        threading.Thread(target=named(serve, os_name), args=(conn,), name="scorbotd-client", daemon=True).start()

    def _full_reply(self, request_id: Any = None) -> Reply:
        return Reply.error(protocol.REFUSED, f"too many clients ({self.max_clients}); while full only "
                           f"{', '.join(sorted(RESERVED_COMMANDS))} are served, one per connection; "
                           "try again later", request_id)

    def _serve_reserved(self, conn: socket.socket) -> None:
        """One request of :data:`RESERVED_COMMANDS` (else the "too many clients" refusal), then close."""
        peer = peer_credentials(conn)
        reply: Reply | None = None
        try:
            line = _read_line(conn, RESERVED_LINE_BYTES, time.monotonic() + RESERVED_WAIT_S)
            reply = self._answer_reserved(line, peer)
        except OSError:
            pass
        finally:
            with self._lock:        # free before replying: the client's next connection finds it free
                self._reserved = None
        try:
            if reply is not None:
                self._send(conn, reply)
        except OSError:
            pass
        finally:
            _shutdown(conn)

    def _answer_reserved(self, line: bytes | None, peer: Peer) -> Reply:
        if line is None:
            return self._full_reply()
        try:
            request = protocol.decode_request(line)
        except protocol.ProtocolError as exc:
            return Reply.error(exc.code, exc.message, exc.request_id)
        if request.cmd not in RESERVED_COMMANDS:
            return self._full_reply(request.id)
        log.info("reserved_slot_used", cmd=request.cmd, peer_uid=peer.uid, peer_pid=peer.pid)
        return self._answer(line, peer)

    # ---- one client

    def _serve(self, conn: socket.socket) -> None:
        peer = peer_credentials(conn)
        conn.settimeout(self.idle_timeout_s)
        buf = bytearray()
        try:
            while not self._stop.is_set():
                chunk = conn.recv(65536)
                if not chunk:
                    return
                buf += chunk
                if not self._drain_lines(conn, buf, peer):
                    return
        except (OSError, TimeoutError):
            return
        finally:
            with self._lock:
                self._clients.discard(conn)
            _shutdown(conn)

    def _drain_lines(self, conn: socket.socket, buf: bytearray, peer: Peer) -> bool:
        """Answer every complete line in ``buf``; False when the connection must close."""
        while True:
            nl = buf.find(b"\n")
            if nl < 0:
                if len(buf) > self.max_line_bytes:
                    self._send(conn, Reply.error(protocol.TOO_LARGE, f"a request line is limited to "
                                                 f"{self.max_line_bytes} bytes; closing the connection"))
                    return False
                return True
            line = bytes(buf[:nl])
            del buf[:nl + 1]
            if len(line) + 1 > self.max_line_bytes:
                self._send(conn, Reply.error(protocol.TOO_LARGE, f"a request line is limited to "
                                             f"{self.max_line_bytes} bytes"))
                continue
            if line.strip():
                self._send(conn, self._answer(line, peer))

    def _answer(self, line: bytes, peer: Peer) -> Reply:
        try:
            request = protocol.decode_request(line)
        except protocol.ProtocolError as exc:
            return Reply.error(exc.code, exc.message, exc.request_id)
        try:
            return self.handler(request, peer)
        except Exception as exc:  # noqa: BLE001 - one bad request must never take the server down
            log.exception("command_failed", cmd=request.cmd, peer_uid=peer.uid)
            return Reply.error(protocol.INTERNAL, f"{request.cmd} failed in the daemon: "
                               f"{type(exc).__name__}: {exc}", request.id)

    def _send(self, conn: socket.socket, reply: Reply) -> None:
        conn.sendall(protocol.encode_reply(reply))
        self.served += 1


def _read_line(conn: socket.socket, limit: int, deadline: float) -> bytes | None:
    """The first line from ``conn`` (without its newline), or None when the peer closes, stays
    silent or dribbles bytes past ``deadline`` (monotonic), or sends more than ``limit`` bytes."""
    buf = b""
    while b"\n" not in buf:
        left = deadline - time.monotonic()
        if left <= 0 or len(buf) > limit:
            return None
        conn.settimeout(left)
        try:
            chunk = conn.recv(limit + 1)
        except TimeoutError:
            return None
        if not chunk:
            return None
        buf += chunk
    line = buf.split(b"\n", 1)[0]
    return line if len(line) < limit else None


def _shutdown(conn: socket.socket) -> None:
    try:
        conn.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    conn.close()
