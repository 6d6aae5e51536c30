"""The stop path: stop and estop as datagrams straight to the loop process.

The loop process binds a Unix datagram socket beside the operator socket
(:func:`stop_socket_path`: ``<socket>.stop``, the same 0660 mode and group) and drains it at the
start of every cycle, at most :data:`MAX_PER_CYCLE` datagrams, so a flood costs a cycle a bounded
time and connection slots or a busy server process never stand in the way.

A request is ``b"estop <nonce>"`` or ``b"stop <nonce>"``; the loop answers the sender's address
(``scorbotctl`` binds an abstract name) with
``b"<nonce> <ok|refused> <STATE> <cycle> <taken_ns>\\n<message>"``
once the request was taken, so the client knows the state that resulted.  A client that hears
nothing sends the same datagram again until its timeout; the loop remembers the last
nonces and answers a retry with the first answer instead of acting twice.
"""
from __future__ import annotations

import os
import secrets
import socket
import stat
import time
from dataclasses import dataclass
from pathlib import Path

from daemon.ipc.socket_files import set_socket_group

#: Datagrams the loop takes per cycle (the rest wait for the next cycle, or the kernel drops them).
MAX_PER_CYCLE = 8
#: Longest datagram the loop reads [bytes]; longer ones are cut and refused.
MAX_BYTES = 128
KINDS = ("stop", "estop")


def stop_socket_path(operator_socket: str | Path) -> Path:
    """The stop socket of the daemon listening on ``operator_socket``."""
    p = Path(operator_socket)
    return p.with_name(p.name + ".stop")


def bind(path: Path, mode: int, group: str | None) -> socket.socket:
    """The loop process's stop socket at ``path`` (a stale one there is replaced: the operator
    socket, bound first, has already proved that no other daemon serves this path).

    Raises:
        OSError: the path is taken by something that is not a socket, or cannot be bound.
    """
    if path.is_symlink() or (path.exists() and not stat.S_ISSOCK(path.stat().st_mode)):
        raise OSError(f"{path} exists and is not a socket; remove it or choose another --socket")
    path.unlink(missing_ok=True)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        sock.bind(str(path))
        os.chmod(path, mode)
        set_socket_group(path, group)
    except OSError:
        sock.close()
        raise
    return sock


def parse(data: bytes) -> tuple[str, str] | None:
    """(kind, nonce) of a request datagram, None when it is not one."""
    parts = data.split(b" ")
    if len(parts) != 2 or len(parts[1]) > 64:
        return None
    try:
        kind, nonce = parts[0].decode("ascii"), parts[1].decode("ascii")
    except UnicodeDecodeError:
        return None
    return (kind, nonce) if kind in KINDS and nonce.isalnum() else None


def encode_answer(nonce: str, ok: bool, state: str, cycle: int, taken_ns: int, message: str) -> bytes:
    """``taken_ns``: CLOCK_MONOTONIC [ns] when the loop took the request (the start of that
    cycle's inputs), so a client can count the cycles between its send and the stop."""
    return f"{nonce} {'ok' if ok else 'refused'} {state} {cycle} {taken_ns}\n{message}".encode("utf-8", "replace")[:4096]


@dataclass(frozen=True)
class StopAnswer:
    """The loop's answer: taken or refused, the state after it, the cycle that took it, why."""

    ok: bool
    state: str
    cycle: int
    taken_ns: int
    message: str
    tries: int
    sent_ns: int        # CLOCK_MONOTONIC [ns] of the first datagram sent


def _decode_answer(data: bytes, nonce: str) -> tuple[bool, str, int, int, str] | None:
    head, _, message = data.decode("utf-8", "replace").partition("\n")
    parts = head.split(" ")
    if (len(parts) != 5 or parts[0] != nonce or parts[1] not in ("ok", "refused") or not parts[3].isdigit()
            or not parts[4].isdigit()):
        return None
    return parts[1] == "ok", parts[2], int(parts[3]), int(parts[4]), message


def send(path: str | Path, kind: str, *, timeout_s: float = 2.0, retry_s: float = 0.25) -> StopAnswer:
    """Send ``kind`` ("stop" or "estop") to the stop socket at ``path`` until it is answered.

    Raises:
        FileNotFoundError, ConnectionRefusedError: no daemon's stop socket there.
        PermissionError: this user may not write to it (not in the socket's group).
        TimeoutError: no answer within ``timeout_s`` [s] (the loop process is stuck or gone).
    """
    if kind not in KINDS:
        raise ValueError(f"the stop socket takes {' or '.join(KINDS)}, not {kind!r}")
    nonce = secrets.token_hex(8)
    deadline = time.monotonic() + timeout_s
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(f"\0scorbotctl-{os.getpid()}-{nonce}")
        tries = 0
        sent_ns = time.monotonic_ns()
        while True:
            tries += 1
            try:
                sock.sendto(f"{kind} {nonce}".encode("ascii"), str(path))
            except BlockingIOError:
                pass    # the socket's queue is full (a flood): try again below
            until = min(deadline, time.monotonic() + retry_s)
            while (left := until - time.monotonic()) > 0:
                sock.settimeout(left)
                try:
                    data = sock.recv(4096)
                except TimeoutError:
                    break
                answer = _decode_answer(data, nonce)
                if answer is not None:
                    return StopAnswer(*answer, tries=tries, sent_ns=sent_ns)
            if time.monotonic() >= deadline:
                raise TimeoutError(f"no answer from the control loop to {kind} within {timeout_s:g} s "
                                   f"({tries} datagrams sent to {path})")
