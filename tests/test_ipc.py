"""The channels between the service's two processes, on their own: the status shared memory
(never a torn snapshot, across threads and processes), the telemetry ring's order and bounds,
the request frames, the stop datagrams, and the trajectory's compact pickle."""
from __future__ import annotations

import os
import pickle
import socket
import threading

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.arm import ArmConfig
from controller.trajectory import Segment, Trajectory, point_to_point
from daemon.ipc import frames, status_shm, stop_datagram
from daemon.ipc.telemetry_ring import TelemetryRing
from daemon.loop import Published
from daemon.operator import FaultRecord, LoopStats, RunResult
from daemon.safety import State


def published(i: int, *, faults: int = 0, run: bool = True) -> Published:
    """A cycle's values in which every number is derived from ``i`` (a torn copy would mix two)."""
    v = (float(i), float(i) + 0.5, float(i) + 0.25)
    fault_list = tuple(FaultRecord(float(i), i, "following_error", 1, f"cause {i}", 2) for _ in range(faults))
    return Published(State(i % 7), i, float(i) * 0.01, (bool(i & 1), bool(i & 2), bool(i & 4)), fault_list, v, v, v,
                     v, v, LoopStats(*(float(i),) * 6, i, i, float(i) + 0.125, float(i) + 0.375, float(i) + 0.625),
                     ("paper", "dhp", (i % 100) / 100.0, f"/runs/{i}") if run else None,
                     RunResult("paper", "dhp", "finished", {"e_max": [float(i)] * 3}, i, f"/runs/{i}"),
                     (f"why {i}", "", ""), {"joints": [{"joint": 1, "sign": -1}], "cycle": i} if i % 2 else None)


def consistent(snap) -> int:
    """The ``i`` a snapshot was written from; AssertionError when its fields disagree."""
    i = snap.cycle
    v = (float(i), float(i) + 0.5, float(i) + 0.25)
    assert snap.q == snap.qd == snap.e == snap.s == snap.u == v
    assert snap.state == State(i % 7).name and snap.loop.missed_deadlines == i
    assert (snap.loop.busy_p50_s, snap.loop.busy_p99_s, snap.loop.busy_max_s) == (i + 0.125, i + 0.375, i + 0.625)
    assert snap.run.run_dir == f"/runs/{i}" and snap.last_result.samples == i
    assert all(f.cycle == i for f in snap.faults)
    return i


@settings(max_examples=60)
@given(st.integers(0, 2**40), st.integers(0, 40), st.booleans())
def test_a_snapshot_reads_back_as_written(i: int, faults: int, run: bool) -> None:
    mm = status_shm.new_mapping()
    writer = status_shm.StatusWriter(mm, "loopback")
    writer.records_lost = i % 1000
    writer.write(published(i, faults=faults, run=run))
    reader = status_shm.StatusReader(mm)
    snap = reader.read()
    assert reader.records_lost == i % 1000
    assert snap.run is None or snap.run.progress == (i % 100) / 100.0
    assert snap is not None and snap.cycle == i and snap.driver == "loopback"
    assert len(snap.faults) == faults and (snap.run is not None) == run
    assert snap.q == (float(i), float(i) + 0.5, float(i) + 0.25)
    assert snap.loop == LoopStats(*(float(i),) * 6, i, i, float(i) + 0.125, float(i) + 0.375, float(i) + 0.625)
    assert snap.last_result.indices == {"e_max": [float(i)] * 3}
    assert snap.unhomed_why == ((f"why {i}",) if not snap.homed[0] else ())
    assert snap.commission == ({"joints": [{"joint": 1, "sign": -1}], "cycle": i} if i % 2 else None)


def test_the_reader_returns_the_same_object_until_the_next_write() -> None:
    mm = status_shm.new_mapping()
    writer, reader = status_shm.StatusWriter(mm, "x"), status_shm.StatusReader(mm)
    assert reader.read() is None
    writer.write(published(3))
    first = reader.read()
    assert reader.read() is first
    writer.write(published(4))
    assert reader.read() is not first and reader.read().cycle == 4


def test_a_reader_thread_never_sees_a_torn_snapshot() -> None:
    mm = status_shm.new_mapping()
    writer, reader = status_shm.StatusWriter(mm, "x"), status_shm.StatusReader(mm)
    writer.write(published(1))
    assert reader.read().cycle == 1        # as the service's reader does before the fork
    done = threading.Event()

    def write_many() -> None:
        for i in range(2, 4000):
            writer.write(published(i, faults=i % 3))
        done.set()

    t = threading.Thread(target=write_many)
    t.start()
    seen = set()
    while not done.is_set():
        seen.add(consistent(reader.read()))
    t.join()
    assert consistent(reader.read()) == 3999 and len(seen) > 1


def test_a_reader_process_never_sees_a_torn_snapshot() -> None:
    """A forked writer (as the loop process) and this process reading as fast as it can: every
    snapshot accepted is one whole write, and reads that overlapped a write were retried."""
    mm = status_shm.new_mapping()
    writer, reader = status_shm.StatusWriter(mm, "x"), status_shm.StatusReader(mm)
    writer.write(published(1))
    assert reader.read().cycle == 1        # as the service's reader does before the fork
    pid = os.fork()
    if pid == 0:
        try:
            for i in range(2, 30000):
                writer.write(published(i, faults=i % 4))
        finally:
            os._exit(0)
    seen = set()
    while os.waitpid(pid, os.WNOHANG) == (0, 0):
        seen.add(consistent(reader.read()))
    assert consistent(reader.read()) == 29999 and len(seen) > 1


def test_a_writer_killed_mid_write_never_hangs_a_reader() -> None:
    """A loop process SIGKILLed inside a write leaves the sequence counter odd for good: a
    reader that had a snapshot keeps returning it after READ_TRIES tries, one that never had
    one returns None (it used to wait for it for ever: the service then hung instead of
    reporting the dead loop process and exiting 1)."""
    mm = status_shm.new_mapping()
    writer, before = status_shm.StatusWriter(mm, "x"), status_shm.StatusReader(mm)
    writer.write(published(7))
    assert before.read().cycle == 7
    word = np.ndarray((1,), dtype=np.uint64, buffer=mm, offset=0)
    word[0] = word[0] + 1                 # the writer's "begin" store, and then it died
    assert before.read().cycle == 7 and before.retries == status_shm.READ_TRIES
    after = status_shm.StatusReader(mm)
    assert after.read() is None and after.retries == status_shm.READ_TRIES


def test_a_torn_payload_is_rejected_by_its_crc() -> None:
    mm = status_shm.new_mapping()
    writer, reader = status_shm.StatusWriter(mm, "x"), status_shm.StatusReader(mm)
    writer.write(published(5))
    assert reader.read().cycle == 5
    writer.write(published(6))
    mm[40] ^= 0xFF            # a byte of q changed behind the sequence counter's back
    assert reader.read().cycle == 5 and reader.retries == status_shm.READ_TRIES


# --------------------------------------------------------------------------- telemetry ring

def test_the_ring_hands_slots_over_in_order_and_counts_none_when_full() -> None:
    ring = TelemetryRing(3, 10, 2, 4)
    a, b, c = ring.claim(2, 4), ring.claim(2, 4), ring.claim(2, 4)
    assert a and b and c and ring.claim(2, 4) is None          # bounded: the producer never waits
    b[1].rows[:2] = 7.0
    ring.publish(b[0], 2, 0, 2, 2, 4)                            # published out of order: waits for a
    assert ring.pending() == 0
    a[1]["cycle"][:5] = np.arange(5)
    ring.publish(a[0], 1, 0, 5, 2, 4)
    assert ring.pending() == 2
    sid, chunk_no, n, buf = ring.peek()
    assert (sid, chunk_no, n) == (1, 0, 5) and list(buf["cycle"][:5]) == [0, 1, 2, 3, 4]
    ring.release()
    sid, _chunk_no, n, buf = ring.peek()
    assert (sid, n) == (2, 2) and np.all(buf.rows[:2] == 7.0)
    ring.release()
    assert ring.claim(2, 4) is not None and ring.claim(2, 4) is not None and ring.claim(2, 4) is None


def test_a_session_wider_than_the_ring_gets_no_slot() -> None:
    assert TelemetryRing(2, 10, 2, 4).claim(3, 4) is None


# --------------------------------------------------------------------------- frames

def test_frames_arrive_whole_through_a_small_budget_per_read() -> None:
    a, b = socket.socketpair()
    b.setblocking(False)
    big = bytes(range(256)) * 2000
    data = frames.encode(frames.EVENT, b"one") + frames.encode_request(b"head", big) + frames.encode(frames.SHUTDOWN, b"")
    sender = threading.Thread(target=a.sendall, args=(data,))      # more than the socket buffers
    sender.start()
    reader = frames.FrameReader(b)
    got: list = []
    reads = 0
    while len(got) < 3:
        got += reader.read_some(4096)
        reads += 1
    assert got[0] == (frames.EVENT, b"one") and got[2] == (frames.SHUTDOWN, b"")
    assert got[1][0] == frames.REQUEST and frames.split_request(got[1][1]) == (b"head", big)
    assert reads >= len(big) // 4096           # no read took more than its budget
    sender.join()
    a.close()
    reader.read_some(4096)
    assert reader.eof


# --------------------------------------------------------------------------- stop datagrams

@given(st.binary(max_size=80))
def test_only_well_formed_stop_datagrams_parse(data: bytes) -> None:
    parsed = stop_datagram.parse(data)
    if parsed is not None:
        assert parsed[0] in stop_datagram.KINDS and f"{parsed[0]} {parsed[1]}".encode() == data


def test_stop_datagrams_parse_and_answers_round_trip() -> None:
    assert stop_datagram.parse(b"estop ab12") == ("estop", "ab12")
    assert stop_datagram.parse(b"run ab12") is None and stop_datagram.parse(b"estop a b") is None
    answer = stop_datagram.encode_answer("ab12", True, "ESTOP", 42, 123456789, "latched")
    assert stop_datagram._decode_answer(answer, "ab12") == (True, "ESTOP", 42, 123456789, "latched")
    assert stop_datagram._decode_answer(answer, "other") is None


# --------------------------------------------------------------------------- trajectory pickle

def _many_segments(n: int) -> Trajectory:
    segs, t = [], 0.0
    a, b = (0.0, 0.4, -0.9), (0.1, 0.45, -0.95)
    for i in range(n):
        q0, q1 = (a, b) if i % 2 == 0 else (b, a)
        segs.append(Segment(f"step {i}", "move" if i % 3 else "hold", t, t + 0.5, q0, q1 if i % 3 else q0))
        t += 0.5
    return Trajectory("many", segs)


@settings(max_examples=30)
@given(st.lists(st.floats(-1.0, 700.0), min_size=1, max_size=40))
def test_a_pickled_trajectory_samples_bit_for_bit_like_the_original(times: list[float]) -> None:
    traj = _many_segments(1200)
    back = pickle.loads(pickle.dumps(traj, protocol=pickle.HIGHEST_PROTOCOL))
    assert back.name == traj.name and back.duration_s == traj.duration_s and len(back.segments) == 1200
    for t in times:
        assert all(np.array_equal(x, y) for x, y in zip(traj.sample(t), back.sample(t)))
        assert back.segment_at(t).label == traj.segment_at(t).label


def test_a_pickled_trajectory_keeps_lines_and_loads() -> None:
    arm = ArmConfig()
    traj = point_to_point((0.0, 0.4, -0.9), (0.2, 0.5, -1.0), arm.limits, name="p2p")
    back = pickle.loads(pickle.dumps(traj))
    assert [s.label for s in back.segments] == [s.label for s in traj.segments]
    assert back.segments[-1] == traj.segments[-1] and np.array_equal(back.end_q, traj.end_q)
