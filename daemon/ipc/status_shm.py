"""The status in shared memory: one writer (the loop process), any number of readers.

Layout of the mapping (little endian)::

    0   u64  seq        odd while the writer is inside a write, even between writes
    8   u32  crc32      of the payload
    12  u32  length     of the payload [bytes]
    16  payload         the numbers of _NUMBERS, then the "slow" part (marshal of the faults, the
                        activity's names, the last result, why joints are unhomed, the driver,
                        the last commissioning's report)

The writer bumps ``seq`` to odd, writes the payload and its crc, and bumps ``seq`` to even.  A
reader copies the payload between two reads of ``seq`` and accepts it only when both reads are
equal and even *and* the crc matches: the crc keeps a copy torn by reordered stores (a weakly
ordered CPU, where Python cannot place a barrier) from being accepted too.  The slow part is
re-encoded only when it changes (faults, a run starting or ending), so a cycle spends a few
microseconds here.  Readers never block the writer; a reader that keeps losing the race returns
the last snapshot it accepted (its first one it waits for: the writer publishes once a cycle).
"""
from __future__ import annotations

import marshal
import mmap
import struct
import time
import zlib
from typing import Any

import numpy as np

from daemon.operator import FaultRecord, LoopStats, RunResult, StatusSnapshot
from daemon.protocol import plain_json
from daemon.safety import State

#: Bytes of the mapping: the header and the payload (the slow part is cut to fit, faults first).
SIZE = 1 << 16
_HEAD = struct.Struct("<QII")
#: cycle, time_s, state, homed x3, q, qd, e, s, u (15), loop stats (6 floats, 2 counts, 3 floats),
#: progress, telemetry records lost, slow part's length.
_NUMBERS = struct.Struct("<qdb3?15d6d2q3ddqI")
_MAX_SLOW = SIZE - _HEAD.size - _NUMBERS.size
#: A reader's tries before it returns the last snapshot it accepted.
READ_TRIES = 1000


def new_mapping() -> mmap.mmap:
    """An anonymous shared mapping (shared with a child forked after this call)."""
    return mmap.mmap(-1, SIZE, flags=mmap.MAP_SHARED, prot=mmap.PROT_READ | mmap.PROT_WRITE)


class StatusWriter:
    """The loop process's end: :meth:`write` once per cycle (``ControlLoop(status_sink=...)``)."""

    def __init__(self, mapping: mmap.mmap, driver: str) -> None:
        self._mm = mapping
        self._view = memoryview(mapping)
        self._seq_word = _seq_word(mapping)
        self._driver = driver
        self._seq = int(self._seq_word[0]) & ~1
        self._slow_key: Any = None
        self._slow = b""
        #: Telemetry records the loop process could not put into the ring (it was full).
        self.records_lost = 0

    def write(self, pub: Any) -> None:
        """Publish one cycle's :class:`daemon.loop.Published` values."""
        run = pub.run
        key = (pub.faults, None if run is None else (run[0], run[1], run[3]), pub.last_result, pub.unhomed_why,
               id(pub.commission))
        if key != self._slow_key:
            self._slow_key = key
            self._slow = _encode_slow(pub, self._driver)
        loop = pub.loop
        numbers = (pub.cycle, pub.time_s, int(pub.state), *pub.homed, *pub.q, *pub.qd, *pub.e, *pub.s, *pub.u,
                   loop.lateness_p50_s, loop.lateness_p99_s, loop.lateness_max_s, loop.exec_p50_s, loop.exec_p99_s,
                   loop.exec_max_s, loop.missed_deadlines, loop.overruns, loop.busy_p50_s, loop.busy_p99_s,
                   loop.busy_max_s, 0.0 if run is None else run[2],
                   self.records_lost, len(self._slow))
        view, seq, word = self._view, self._seq, self._seq_word
        word[0] = seq + 1
        start = _HEAD.size
        _NUMBERS.pack_into(view, start, *numbers)
        end = start + _NUMBERS.size + len(self._slow)
        view[start + _NUMBERS.size:end] = self._slow
        struct.pack_into("<II", view, 8, zlib.crc32(view[start:end]), end - start)
        self._seq = seq + 2
        word[0] = seq + 2


def _seq_word(mapping: mmap.mmap) -> np.ndarray:
    """The sequence counter as one aligned 64-bit word: numpy loads and stores it whole (a
    byte-wise copy of it could be torn, e.g. read as 0 between 0x00ff and 0x0100)."""
    return np.ndarray((1,), dtype=np.uint64, buffer=mapping, offset=0)


def _encode_slow(pub: Any, driver: str) -> bytes:
    faults = [(f.time_s, f.cycle, f.kind, f.category, f.cause, f.joint) for f in pub.faults]
    res = pub.last_result
    result = None if res is None else (res.trajectory, res.controller, res.end_reason,
                                       {k: list(v) for k, v in res.indices.items()}, res.samples, res.run_dir)
    run = None if pub.run is None else (pub.run[0], pub.run[1], pub.run[3])
    commission = None if pub.commission is None else plain_json(pub.commission)   # marshal takes plain data only
    while True:
        blob = marshal.dumps((tuple(faults), run, result, tuple(pub.unhomed_why), driver, commission))
        if len(blob) <= _MAX_SLOW or not faults:
            return blob[:_MAX_SLOW]
        faults = faults[len(faults) // 2 + 1:] if len(faults) > 1 else []   # keep the latest


class StatusReader:
    """The server process's end (and a test's): :meth:`read` the latest snapshot.  The same
    object comes back until the writer publishes again.  Not thread-safe: one per thread, or
    a lock around it (:class:`daemon.server_process.loop_proxy.LoopProxy` holds one)."""

    def __init__(self, mapping: mmap.mmap) -> None:
        self._mm = mapping
        self._seq_word = _seq_word(mapping)
        self._seq = -1
        self._snap: StatusSnapshot | None = None
        self._slow_blob = b""
        self._slow: tuple[Any, ...] = ((), None, None, (), "", None)
        #: Copies rejected (torn by a concurrent write) so far.
        self.retries = 0
        #: Telemetry records the loop process lost (its ring was full), as of the last read.
        self.records_lost = 0

    def read(self) -> StatusSnapshot | None:
        """The latest consistent snapshot: after :data:`READ_TRIES` torn copies the last one
        accepted, or None when none ever was (before the first write, or a writer that died in
        the middle of its first write since this reader began).  Never waits without bound: a
        writer killed mid-write leaves the sequence counter odd for good (the service's reader
        reads once before the fork, so it always has one to fall back on)."""
        mm = self._mm
        attempt = 0
        while attempt < READ_TRIES:
            attempt += 1
            seq = int(self._seq_word[0])
            if seq == self._seq:
                return self._snap
            if seq == 0:
                return None
            _seq, crc, length = _HEAD.unpack_from(mm, 0)
            if seq & 1 or not _NUMBERS.size <= length <= SIZE - _HEAD.size:
                self._lost_race(attempt)
                continue
            payload = mm[_HEAD.size:_HEAD.size + length]
            if int(self._seq_word[0]) != seq or zlib.crc32(payload) != crc:
                self._lost_race(attempt)
                continue
            self._snap = self._decode(payload)
            self._seq = seq
            return self._snap
        return self._snap

    def _lost_race(self, attempt: int) -> None:
        self.retries += 1
        if attempt % 50 == 0:
            time.sleep(0)      # let the writer finish (it may share this CPU)

    def _decode(self, payload: bytes) -> StatusSnapshot:
        n = _NUMBERS.unpack_from(payload, 0)
        slow = payload[_NUMBERS.size:]
        if slow != self._slow_blob:
            self._slow_blob, self._slow = slow, marshal.loads(slow)
        faults, run, result, unhomed_why, driver, commission = self._slow
        homed = (n[3], n[4], n[5])
        v = n[6:21]
        self.records_lost = n[33]
        return StatusSnapshot(
            state=State(n[2]).name, cycle=n[0], time_s=n[1], homed=homed,
            faults=tuple(FaultRecord(*f) for f in faults),
            q=v[0:3], qd=v[3:6], e=v[6:9], s=v[9:12], u=v[12:15], loop=LoopStats(*n[21:32]),
            run=None if run is None else _run_info(run, n[32]),
            last_result=None if result is None else RunResult(*result), driver=driver,
            unhomed_why=tuple(_unhomed(unhomed_why, homed)), commission=commission)


def _run_info(run: tuple[str, str, str | None], progress: float) -> Any:
    from daemon.operator import RunInfo

    return RunInfo(run[0], run[1], progress, run[2])


def _unhomed(why: tuple[str, ...], homed: tuple[bool, bool, bool]) -> list[str]:
    from daemon.measurement import unhomed_reasons

    return unhomed_reasons(why, homed)
