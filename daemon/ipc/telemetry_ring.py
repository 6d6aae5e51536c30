"""The telemetry ring: chunk slots in shared memory between the loop and the server process.

The loop process (producer) records each cycle's row straight into the slot its session holds
(numpy views laid out by :func:`daemon.telemetry._alloc`), so nothing is copied in the cycle; a
full chunk, or the partial one at the end of a session, is *published*.  The server process
(consumer, :mod:`daemon.server_process.telemetry_drain`) copies published slots into its
:class:`~daemon.telemetry.Session` buffers and *releases* them, in order.

Layout::

    0    i64 claimed    slots handed out by the producer so far
    8    i64 published  slots the consumer may read (the producer advances it in order)
    16   i64 released   slots the consumer has finished with
    64 + i * slot_bytes: slot i: a 32-byte header (session, chunk number, records, k, m) and the
                        chunk's arrays

Bounded: a producer that finds every slot claimed and unreleased gets no slot, and the session
counts the record as lost (never waits: the loop's cycle must not).  One producer, one consumer:
each counter has a single writer, and a slot's contents are written before the counter that
hands it over.
"""
from __future__ import annotations

import mmap
import struct
from typing import Any

import numpy as np

from daemon.telemetry import ChunkBuffer, _alloc, chunk_bytes

_CONTROL_BYTES = 64
_SLOT_HEAD = struct.Struct("<iiiii")
_SLOT_HEAD_BYTES = 32


class TelemetryRing:
    """The mapping and its layout; both ends hold one (the producer's is inherited by fork).

    Args:
        slots: number of chunk slots (at least 2).
        chunk_cycles: records per chunk.
        k_max, m_max: the largest weight-norm and weight-trace widths any controller records.
    """

    def __init__(self, slots: int, chunk_cycles: int, k_max: int, m_max: int) -> None:
        if slots < 2:
            raise ValueError(f"a telemetry ring needs at least 2 slots, got {slots}")
        self.slots, self.chunk_cycles = slots, chunk_cycles
        self.k_max, self.m_max = k_max, m_max
        self.slot_bytes = _SLOT_HEAD_BYTES + -(-chunk_bytes(chunk_cycles, k_max, m_max) // 64) * 64
        self.mapping = mmap.mmap(-1, _CONTROL_BYTES + slots * self.slot_bytes, flags=mmap.MAP_SHARED,
                                 prot=mmap.PROT_READ | mmap.PROT_WRITE)
        self._view = memoryview(self.mapping)
        self._counters = np.ndarray((3,), dtype=np.int64, buffer=self.mapping, offset=0)
        self._published_slots: set[int] = set()   # producer: published out of order, not yet handed over

    @property
    def bytes(self) -> int:
        return len(self.mapping)

    def _data(self, slot_no: int) -> memoryview:
        start = _CONTROL_BYTES + (slot_no % self.slots) * self.slot_bytes
        return self._view[start + _SLOT_HEAD_BYTES:start + self.slot_bytes]

    # ---- producer (loop process)

    def claim(self, k: int, m: int) -> tuple[int, ChunkBuffer] | None:
        """A free slot's number and its chunk arrays for a session of widths ``k``, ``m``; None
        when every slot is in use (the consumer is behind or gone)."""
        claimed, _published, released = (int(x) for x in self._counters)
        if claimed - released >= self.slots or k > self.k_max or m > self.m_max:
            return None
        self._counters[0] = claimed + 1
        return claimed, _alloc(self.chunk_cycles, k, m, into=self._data(claimed))

    def publish(self, slot_no: int, session_id: int, chunk_no: int, records: int, k: int, m: int) -> None:
        """Hand a claimed slot holding ``records`` rows over to the consumer.  Slots are handed
        over in the order they were claimed (a slot published early waits for the ones before)."""
        start = _CONTROL_BYTES + (slot_no % self.slots) * self.slot_bytes
        _SLOT_HEAD.pack_into(self._view, start, session_id, chunk_no, records, k, m)
        self._published_slots.add(slot_no)
        published = int(self._counters[1])
        while published in self._published_slots:
            self._published_slots.discard(published)
            published += 1
        self._counters[1] = published

    def empty(self) -> bool:
        """True when the consumer has released everything published (the producer's drain)."""
        return int(self._counters[2]) >= int(self._counters[1])

    # ---- consumer (server process)

    def pending(self) -> int:
        """Published slots not yet released."""
        return int(self._counters[1]) - int(self._counters[2])

    def peek(self) -> tuple[int, int, int, ChunkBuffer]:
        """The oldest published slot: (session id, chunk number, records, arrays).  Only when
        :meth:`pending` > 0; the arrays are valid until :meth:`release`."""
        slot_no = int(self._counters[2])
        start = _CONTROL_BYTES + (slot_no % self.slots) * self.slot_bytes
        session_id, chunk_no, records, k, m = _SLOT_HEAD.unpack_from(self._view, start)
        return session_id, chunk_no, records, _alloc(self.chunk_cycles, k, m, into=self._data(slot_no))

    def release(self) -> None:
        """The oldest published slot may be reused."""
        self._counters[2] = int(self._counters[2]) + 1

    def counters(self) -> dict[str, Any]:
        c = [int(x) for x in self._counters]
        return {"claimed": c[0], "published": c[1], "released": c[2], "slots": self.slots}
