"""The server process's view of the loop (daemon/server_process/loop_proxy.py): its reader
thread survives a frame it cannot read, and always tells the service when the channel ends."""
from __future__ import annotations

import marshal
import socket
from types import SimpleNamespace

from daemon.ipc import frames, status_shm
from daemon.server_process.loop_proxy import LoopProxy

from test_ipc import published


class _Drain:
    """The telemetry drain's part the reader uses (SESSION_END frames, discarded sessions)."""

    def __init__(self) -> None:
        self.ended: list[tuple] = []
        self.writer = SimpleNamespace(records_lost=0)

    def end(self, *args) -> None:
        self.ended.append(args)

    def discard(self, sid) -> None:
        pass


def test_an_unreadable_frame_is_logged_and_the_end_of_the_channel_still_reported() -> None:
    server_end, loop_end = socket.socketpair()
    mm = status_shm.new_mapping()
    status_shm.StatusWriter(mm, "loopback").write(published(3))
    reader = status_shm.StatusReader(mm)
    assert reader.read() is not None
    drain = _Drain()
    proxy = LoopProxy(server_end, reader, drain, template=None, pid=0, reply_timeout_s=1.0)
    proxy.start()
    try:
        loop_end.sendall(frames.encode(frames.EVENT, b"not marshal at all"))            # unreadable
        loop_end.sendall(frames.encode(frames.EVENT, marshal.dumps(("note", {"event": "clash"}))))  # a bad field
        loop_end.sendall(frames.encode(frames.SESSION_END, marshal.dumps((7, "finished"))))  # still handled
    finally:
        loop_end.close()
    assert proxy.ended.wait(30.0), "the reader must report the closed channel"
    assert drain.ended == [(7, "finished")]
    assert proxy.status().cycle == 3
