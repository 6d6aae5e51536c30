"""The loop process's channels driven cycle by cycle on the simulated clock (the same
ControlLoop and LoopEndpoint the service's loop process runs, without the fork): what a cycle
takes in, in counts of bytes, datagrams and cycles."""
from __future__ import annotations

import marshal
import pickle
import socket
import time
from pathlib import Path

import pytest

from controller.arm import ArmConfig
from controller.factory import ControllersConfig
from daemon.clock import SimClock
from daemon.ipc import frames, status_shm, stop_datagram
from daemon.loop import ControlLoop, LoopConfig
from daemon.loop_process.endpoint import REQUEST_BYTES_PER_CYCLE, LoopEndpoint
from daemon.safety import SafetyConfig, State
from daemon.service import ring_for
from drivers.loopback import LoopbackDriver, LoopbackOptions
from drivers.sim_arm import SimArmOptions
from support.daemon_rig import POSE
from test_isolation import big_trajectory


class EndpointRig:
    """A loop with the loop process's hooks; the test holds the server's end and the stop socket."""

    def __init__(self, tmp: Path) -> None:
        self.arm = ArmConfig()
        cfg = LoopConfig(gc_freeze=False, telemetry_chunk_cycles=50, telemetry_buffer_cycles=100)
        clock = SimClock(cfg.period_s)
        driver = LoopbackDriver(self.arm, LoopbackOptions(sim=SimArmOptions(initial_q_rad=POSE, absolute_encoders=True),
                                                          report_velocity=True), clock.now)
        self.server, loop_end = socket.socketpair()
        self.stop_path = tmp / "s.sock.stop"
        stop_sock = stop_datagram.bind(self.stop_path, 0o660, None)
        self.mm = status_shm.new_mapping()
        self.endpoint = LoopEndpoint(loop_end, stop_sock, status_shm.StatusWriter(self.mm, driver.name))
        self.loop = ControlLoop(arm=self.arm, driver=driver, controllers=ControllersConfig(), loop=cfg,
                                safety=SafetyConfig(), clock=clock, run_root=None,
                                telemetry=self.endpoint.telemetry, status_sink=self.endpoint.status.write,
                                cycle_inputs=self.endpoint.cycle_inputs)
        self.endpoint.loop = self.loop
        self.endpoint.telemetry.ring = ring_for(self.loop)
        self.endpoint.prepare_child()
        self.loop.open()
        self.server.setblocking(False)
        self.replies: dict[int, tuple] = {}
        self._frames = frames.FrameReader(self.server)
        self.ids = 0

    def cycle(self) -> None:
        self.loop.run_cycle()
        self.endpoint.after_cycle()
        for kind, body in self._frames.read_some(1 << 24):
            if kind == frames.REPLY:
                reply = marshal.loads(body)
                self.replies[reply[0]] = reply

    def send(self, kind: str, payload: bytes = b"", session: int | None = None, deadline_s: float = 60.0) -> int:
        self.ids += 1
        header = marshal.dumps((self.ids, kind, "test", None, time.monotonic_ns() + int(deadline_s * 1e9), session,
                                None, 0, 0, (1, 2, 3)))
        self.server.setblocking(True)
        self.server.sendall(frames.encode_request(header, payload))
        self.server.setblocking(False)
        return self.ids

    def close(self) -> None:
        self.loop.close()
        self.endpoint.close()
        self.server.close()


@pytest.fixture
def rig(tmp_path: Path):
    r = EndpointRig(tmp_path)
    yield r
    r.close()


def test_a_large_request_crosses_in_bounded_reads_over_several_cycles(rig: EndpointRig) -> None:
    from config.loader import trajectory_from_mapping

    rid = rig.send("start")
    rig.cycle()
    rig.cycle()
    assert rig.replies[rid][1] and rig.loop.state is State.ENABLED
    traj = trajectory_from_mapping(big_trajectory(2000), arm=rig.arm)
    payload = pickle.dumps((traj, rig.loop.new_tracker("pd")), protocol=pickle.HIGHEST_PROTOCOL)
    rig.server.setblocking(True)
    rig.ids += 1
    header = marshal.dumps((rig.ids, "run", "test", None, time.monotonic_ns() + 60 * 10**9, 1, None, 0, 0, (1, 2, 3)))
    frame = frames.encode_request(header, payload)
    import threading

    t = threading.Thread(target=rig.server.sendall, args=(frame,))
    t.start()
    cycles = 0

    def one_cycle(read_replies: bool) -> None:
        nonlocal cycles
        before = len(rig.endpoint._reader._buf)
        if read_replies:
            rig.cycle()
        else:                  # the test's end is blocking while the sender thread writes
            rig.loop.run_cycle()
            rig.endpoint.after_cycle()
        cycles += 1
        assert len(rig.endpoint._reader._buf) - before <= REQUEST_BYTES_PER_CYCLE
        assert cycles < 10_000

    while t.is_alive():
        one_cycle(False)
    t.join()
    rig.server.setblocking(False)
    while rig.ids not in rig.replies:
        one_cycle(True)
    assert cycles >= len(frame) // REQUEST_BYTES_PER_CYCLE     # spread over the cycles, bounded in each
    assert rig.replies[rig.ids][1], rig.replies[rig.ids]
    assert rig.loop.state is State.RUNNING


def test_estop_by_datagram_is_taken_in_the_next_cycle_and_answered_with_the_state(rig: EndpointRig) -> None:
    rig.send("start")
    rig.cycle()
    rig.cycle()
    assert rig.loop.state is State.ENABLED
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as c:
        c.bind("\0scorbot-test-estop-" + str(time.monotonic_ns()))
        c.sendto(b"estop n1", str(rig.stop_path))
        cycle_before = rig.loop.cycle_count
        rig.cycle()
        assert rig.loop.state is State.ESTOP and rig.loop.cycle_count == cycle_before + 1
        answer = stop_datagram._decode_answer(c.recv(4096), "n1")
        assert answer is not None and answer[0] and answer[1] == "ESTOP" and answer[2] == cycle_before + 1
        c.sendto(b"estop n1", str(rig.stop_path))          # a retry: the same answer, not a second estop
        rig.cycle()
        assert stop_datagram._decode_answer(c.recv(4096), "n1") == answer
        assert len(rig.loop.status().faults) == 1


def test_a_flood_of_datagrams_is_drained_a_bounded_number_per_cycle(rig: EndpointRig) -> None:
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as c:
        c.setblocking(False)
        sent = 0
        for _ in range(200):
            try:
                c.sendto(b"junk", str(rig.stop_path))
                sent += 1
            except BlockingIOError:
                break
        assert sent > stop_datagram.MAX_PER_CYCLE
        while sent:
            before = rig.endpoint.stop_datagrams
            rig.cycle()
            taken = rig.endpoint.stop_datagrams - before
            assert taken == min(stop_datagram.MAX_PER_CYCLE, sent)
            sent -= taken
    assert rig.loop.state is State.DISABLED        # noise changes nothing


def test_a_request_past_its_deadline_is_cancelled_and_never_runs(rig: EndpointRig) -> None:
    rid = rig.send("start", deadline_s=-1.0)
    rig.cycle()
    rig.cycle()
    assert rig.loop.state is State.DISABLED
    ok, code, message = rig.replies[rid][1:4]
    assert not ok and code == "internal" and "cancelled and will not run" in message


def test_a_lost_server_process_makes_a_category_1_stop_then_power_off_and_the_loop_ends(rig: EndpointRig) -> None:
    from config.loader import load_trajectory

    rig.send("start")
    rig.cycle()
    rig.cycle()
    traj = load_trajectory("paper", arm=rig.arm)
    rig.send("run", pickle.dumps((traj, rig.loop.new_tracker("pd"))), session=7)
    for _ in range(200):
        rig.cycle()
    assert rig.loop.state is State.RUNNING
    rig.server.close()
    states = []
    for _ in range(2000):
        rig.loop.run_cycle()
        rig.endpoint.after_cycle()
        states.append(rig.loop.state)
        if rig.loop.finished:
            break
    assert rig.loop.finished and rig.endpoint.server_lost
    assert State.STOPPING in states and states[-1] is State.FAULT            # braked, then powered off
    assert [f.kind for f in rig.loop.status().faults] == ["server_lost"]
    assert rig.loop.status().u == (0.0, 0.0, 0.0) and tuple(rig.loop.driver.sim.applied) == (0.0, 0.0, 0.0)
