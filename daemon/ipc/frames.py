"""Length-prefixed frames over the socket pair between the server and the loop process.

A frame is ``u32 length, u8 kind, body``.  Bodies are :mod:`marshal` data (plain tuples, strings,
numbers) except a ``run`` request's payload, a pickle of the validated trajectory and the
controller built for it (both ends are this program; the socket pair is private to the two
processes, so nothing foreign is ever unpickled).

The loop process reads with :meth:`FrameReader.read_some`: non-blocking, at most
``budget_bytes`` per call, so a large payload (a 10,000-segment trajectory is ~1.4 MB) crosses
over several cycles' spare time and no cycle spends more than a bounded time on it.
"""
from __future__ import annotations

import socket
import struct

_HEAD = struct.Struct("<IB")
#: Largest frame body [bytes] (a trajectory at the file format's limits fits many times).
MAX_FRAME_BYTES = 64 << 20

# Frame kinds.  Server -> loop:
REQUEST = ord("R")        # marshal (id, kind, source, peer_uid, deadline_ns, session_id, run_dir, k, m, joints), payload
SHUTDOWN = ord("S")       # b"": controlled stop and exit
# Loop -> server:
HELLO = ord("H")          # marshal (pid, realtime warnings): the driver is open, the loop cycles
OPEN_FAILED = ord("F")    # marshal (message,): the driver did not open; the loop process exits
REPLY = ord("A")          # marshal (id, ok, code, message, data)
SESSION_END = ord("E")    # marshal (session_id, records, records_lost, chunks, result)
EVENT = ord("L")          # marshal (event, fields): a line for the service's log


class FrameError(ValueError):
    """A frame that cannot be right (too long): the channel is broken."""


def encode(kind: int, body: bytes) -> bytes:
    if len(body) > MAX_FRAME_BYTES:
        raise FrameError(f"a frame of {len(body)} bytes is more than the limit of {MAX_FRAME_BYTES}")
    return _HEAD.pack(len(body), kind) + body


def encode_request(header: bytes, payload: bytes = b"") -> bytes:
    """A REQUEST frame: the marshalled header, then the payload (its length is in the header's
    frame: ``u32 header length`` first)."""
    return encode(REQUEST, struct.pack("<I", len(header)) + header + payload)


def split_request(body: bytes) -> tuple[bytes, bytes]:
    """(header, payload) of a REQUEST frame's body."""
    (n,) = struct.unpack_from("<I", body, 0)
    return body[4:4 + n], body[4 + n:]


class FrameReader:
    """Frames from a non-blocking stream socket; ``eof`` once the peer has closed it."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._buf = bytearray()
        self.eof = False

    def read_some(self, budget_bytes: int) -> list[tuple[int, bytes]]:
        """Receive at most ``budget_bytes`` without waiting; return the frames now complete.

        Raises:
            FrameError: a frame longer than :data:`MAX_FRAME_BYTES` (a broken channel).
        """
        got = 0
        while got < budget_bytes and not self.eof:
            try:
                chunk = self.sock.recv(min(65536, budget_bytes - got))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.eof = True
                break
            if not chunk:
                self.eof = True
                break
            got += len(chunk)
            self._buf += chunk
        return self._frames()

    def read_blocking(self) -> list[tuple[int, bytes]]:
        """Wait for data (a blocking socket, or one with a timeout: the server process's reader
        thread; a timeout returns no frames)."""
        try:
            chunk = self.sock.recv(1 << 20)
        except TimeoutError:
            return []
        except OSError:
            chunk = b""
        if not chunk:
            self.eof = True
        self._buf += chunk
        return self._frames()

    def _frames(self) -> list[tuple[int, bytes]]:
        out = []
        buf = self._buf
        at = 0
        while len(buf) - at >= _HEAD.size:
            n, kind = _HEAD.unpack_from(buf, at)
            if n > MAX_FRAME_BYTES:
                raise FrameError(f"a frame announces {n} bytes, more than the limit of {MAX_FRAME_BYTES}")
            if len(buf) - at - _HEAD.size < n:
                break
            start = at + _HEAD.size
            out.append((kind, bytes(buf[start:start + n])))
            at = start + n
        if at:
            del buf[:at]
        return out
