"""The CAN DAQ node emulated over the simulated arm (protocols.md section 2, docs/protocol-can.md).

:class:`CanDaqNode` is the node's logic, free of buses and clocks: it takes decoded frames and the
device time and returns the frames to send.  :func:`start_emulator_thread` runs it on a python-can
bus in a thread (tests use the in-process ``virtual`` interface with a unique channel), and the
console script ``scorbot-daq-emulator`` (:func:`main`) runs it on any python-can interface.

The node's rules:

- HEARTBEAT every 100 ms from boot: first state 0 (boot-up), then 0x7F (pre-operational); after
  NMT start 5 (operational), after NMT stop 4 (stopped); NMT reset boots again.  Every state
  change is announced with a heartbeat at once (so a host need not wait a whole period).
- Only in state 5 does the node answer SYNC (ENC12, then ENC3_IO with ``cycle_echo``) and drive
  outputs; leaving state 5 powers the outputs off.
- DAC (state 5): ``ctrl`` bit 2 clears the latches whose cause is gone and enables nothing in that
  frame; bit 1 latches the e-stop; otherwise bit 0 enables (refused while latched) or disables.
  The millivolts are clamped to +-10000 and applied as u = mV / ``mv_per_u``.
- The output watchdog is SimArm's (``SimArmOptions.watchdog_timeout_s``, 50 ms by default as the
  protocol says): every DAC frame feeds it; when it trips the outputs go to 0 V, disabled, and
  status bit 2 latches until a clear.
- Faults: ``sim.faults.drop_replies`` drops SYNC replies, ``sim.faults.heartbeat_stopped`` silences
  the heartbeat (a dead node); :class:`NodeFaults` adds a stale reply pair before each real one;
  :meth:`CanDaqNode.reboot` (:meth:`EmulatorHandle.reboot` on a running thread) is a power cycle
  of the node: counters at 0, latches gone, outputs off, boot-up heartbeat, pre-operational.
  SimArm's "amplifier" and "overcurrent" latches have no status bit in protocol version 1: the host
  sees them only as outputs disabled (status bit 0 clear).
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from config.schema import ConfigError, build, spec
from controller.arm import ArmConfig
from drivers import can_codec as cc
from drivers.sim_arm import SimArm, SimArmOptions

#: Longest the emulator thread blocks in ``bus.recv`` [s]: keeps the arm's time moving so the
#: watchdog and the heartbeat fire on time without traffic.
_POLL_S = 0.005

_LATCH_STATUS = (("estop", cc.STATUS_ESTOP_LATCHED), ("watchdog", cc.STATUS_WATCHDOG),
                 ("encoder", cc.STATUS_ENCODER_ERROR))


@dataclass
class NodeFaults:
    """Faults of the network node itself (the arm's faults live in ``SimArm.faults``).

    Attributes:
        stale_reply_first: before each real reply, send an ENC12 with ``stale_counts`` and an
            ENC3_IO whose ``cycle_echo`` is the previous cycle (a late reply of the last SYNC).
        stale_counts: the counts of that stale ENC12.
    """

    stale_reply_first: bool = False
    stale_counts: tuple[int, int] = (123456, -123456)


@dataclass(frozen=True)
class NodePeer:
    """How an independently written node may read protocols.md differently (docs/protocol-can.md):

    Attributes:
        reserved_byte: sent as ENC3_IO's reserved byte (v1 says 0; a later node may use it).
        undefined_status_bits: ORed into ENC3_IO's status (bits 4-7, undefined in v1).
        announce_state_changes: a heartbeat at once on every state change (else only the periodic one).
        heartbeat_period_s: the heartbeat period [s] (100 ms in the protocol).
    """

    reserved_byte: int = spec(0, ge=0, le=0xFF, doc="ENC3_IO reserved byte")
    undefined_status_bits: int = spec(0, ge=0, le=0xFF, doc="status bits 4-7 to set (others are ignored)")
    announce_state_changes: bool = spec(True, doc="heartbeat at once on a state change")
    heartbeat_period_s: float = spec(cc.HEARTBEAT_PERIOD_S, gt=0.0, le=60.0, doc="heartbeat period [s]")

    def __post_init__(self) -> None:
        if self.undefined_status_bits & cc.STATUS_DEFINED:
            raise ValueError(f"undefined_status_bits = 0x{self.undefined_status_bits:02X}: only bits 4-7 "
                             f"(0xF0) are undefined in protocol v1")


@dataclass(frozen=True)
class _RawFrame:
    """A frame as bytes: the codec's frame with a peer's quirks patched in."""

    arbitration_id: int
    data: bytes

    def encode(self) -> tuple[int, bytes]:
        return self.arbitration_id, self.data


class CanDaqNode:
    """The DAQ node's protocol logic over a :class:`SimArm`.

    Args:
        sim: the simulated arm (physics, sensors, device rules, fault injection).
        node_id: N in 1..127.
        mv_per_u: DAC millivolts for u = 1.
        t0_s: device time at boot [s] (the first heartbeat is due then).
    """

    def __init__(self, sim: SimArm, node_id: int = 1, mv_per_u: float = 10000.0, t0_s: float = 0.0,
                 peer: NodePeer = NodePeer()) -> None:
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not cc.NODE_MIN <= node_id <= cc.NODE_MAX:
            raise ValueError(f"node_id = {node_id!r}: expected {cc.NODE_MIN}..{cc.NODE_MAX}")
        if not mv_per_u > 0:
            raise ValueError(f"mv_per_u = {mv_per_u!r}: expected a positive number of millivolts")
        self.sim = sim
        self.node_id = node_id
        self.mv_per_u = float(mv_per_u)
        self.faults = NodeFaults()
        self.peer = peer
        self.state = cc.STATE_BOOT_UP
        self.bad_frames = 0
        self.dac_frames = 0
        self._next_heartbeat_s = t0_s

    def tick(self, now_s: float) -> list[cc.Message]:
        """Advance the arm to ``now_s`` and return the heartbeat if one is due."""
        self.sim.advance_to(now_s)
        if now_s < self._next_heartbeat_s:
            return []
        return self._heartbeat(now_s)

    def next_due_s(self) -> float:
        """Device time of the next heartbeat [s]."""
        return self._next_heartbeat_s

    def receive(self, arbitration_id: int, data: bytes, now_s: float) -> list[cc.Message]:
        """Handle one received frame at device time ``now_s``; returns the frames to send."""
        self.sim.advance_to(now_s)
        try:
            frame = cc.decode(arbitration_id, data)
        except cc.CanFrameError:
            self.bad_frames += 1
            return []
        if isinstance(frame, cc.Nmt):
            return self._nmt(frame, now_s) if frame.addresses(self.node_id) else []
        if self.state != cc.STATE_OPERATIONAL:
            return []
        if isinstance(frame, cc.Sync):
            return self._sync(frame)
        if isinstance(frame, cc.Dac) and frame.node == self.node_id:
            self._dac(frame)
        return []

    def reboot(self, now_s: float) -> list[cc.Message]:
        """The node restarts (a power glitch, its own watchdog): outputs off, every counter back
        to 0, its latches gone, state boot-up.  Returns the boot-up heartbeat (after which the
        node is pre-operational and answers no SYNC until an NMT start)."""
        self.sim.advance_to(now_s)
        self.sim.set_enabled(False)
        self.sim.command((0.0, 0.0, 0.0))
        self.sim.zero([1, 2, 3])
        self.sim.clear()
        self.state = cc.STATE_BOOT_UP
        return self._heartbeat(now_s)

    def stop_silently(self, now_s: float) -> None:
        """The node goes to stopped (a fault of its own, a stray NMT stop) without a heartbeat
        now: outputs off, no SYNC answered; its next periodic heartbeat, a full period later,
        says stopped."""
        self.sim.advance_to(now_s)
        self.sim.set_enabled(False)
        self.sim.command((0.0, 0.0, 0.0))
        self.state = cc.STATE_STOPPED
        self._next_heartbeat_s = now_s + self.peer.heartbeat_period_s

    # -- internals ----------------------------------------------------------------------------------
    def _heartbeat(self, now_s: float) -> list[cc.Message]:
        self._next_heartbeat_s = now_s + self.peer.heartbeat_period_s
        out: list[cc.Message] = []
        if not self.sim.faults.heartbeat_stopped:
            out.append(cc.Heartbeat(self.node_id, self.state))
        if self.state == cc.STATE_BOOT_UP:  # the boot-up message is sent once
            self.state = cc.STATE_PRE_OPERATIONAL
        return out

    def _nmt(self, frame: cc.Nmt, now_s: float) -> list[cc.Message]:
        new = {cc.NMT_START: cc.STATE_OPERATIONAL, cc.NMT_STOP: cc.STATE_STOPPED,
               cc.NMT_RESET: cc.STATE_BOOT_UP}[frame.command]
        if new != cc.STATE_OPERATIONAL:
            self.sim.set_enabled(False)
            self.sim.command((0.0, 0.0, 0.0))
        self.state = new
        if not self.peer.announce_state_changes and new != cc.STATE_BOOT_UP:
            return []
        return self._heartbeat(now_s)

    def _sync(self, frame: cc.Sync) -> list[cc.Message]:
        if self.sim.faults.take_drop():
            return []
        c = self.sim.counts()
        din = sum(bit for bit, closed in zip(cc.DIN_HOME, self.sim.switches()) if closed)
        if self.sim.estop_input:
            din |= cc.DIN_ESTOP_INPUT
        latched = self.sim.latched
        status = cc.STATUS_ENABLED if self.sim.enabled[0] else 0
        status |= sum(bit for name, bit in _LATCH_STATUS if name in latched)
        out: list[cc.Message] = []
        if self.faults.stale_reply_first:
            s1, s2 = self.faults.stale_counts
            out += [cc.Enc12(self.node_id, s1, s2),
                    cc.Enc3Io(self.node_id, 0, 0, 0, ((frame.cycle or 0) - 1) & 0xFF)]
        echo = 0 if frame.cycle is None else frame.cycle    # v1.1: a SYNC without counter is echoed as 0
        out += [cc.Enc12(self.node_id, c[0], c[1]), self._quirks(cc.Enc3Io(self.node_id, c[2], din, status, echo))]
        return out

    def _quirks(self, frame: cc.Enc3Io) -> cc.Message:
        """The codec's ENC3_IO with this peer's reserved byte and undefined status bits."""
        p = self.peer
        if not (p.reserved_byte or p.undefined_status_bits):
            return frame
        arbitration_id, data = frame.encode()
        raw = bytearray(data)
        raw[5] |= p.undefined_status_bits
        raw[7] = p.reserved_byte
        return _RawFrame(arbitration_id, bytes(raw))  # type: ignore[return-value]

    def _dac(self, frame: cc.Dac) -> None:
        self.dac_frames += 1
        sim = self.sim
        if frame.ctrl & cc.CTRL_CLEAR:
            sim.clear()
            sim.set_enabled(False)  # a clear never starts motion
        elif frame.ctrl & cc.CTRL_ESTOP:
            sim.estop()
        elif frame.ctrl & cc.CTRL_ENABLE:
            if not sim.enabled[0]:
                sim.set_enabled(True)
        else:
            sim.set_enabled(False)
        sim.command(cc.mv_to_u([cc.clamp_mv(v) for v in frame.dac_mv], self.mv_per_u))


class EmulatorHandle:
    """A running emulator thread.  ``sim`` is the arm (fault injection), ``node`` the protocol
    logic (``node.faults``, ``node.state``), ``channel`` the bus channel; ``error`` holds the
    exception that ended the thread early, if any.  :meth:`stop` is idempotent."""

    def __init__(self, node: CanDaqNode, bus: Any, channel: str) -> None:
        self.node = node
        self.sim = node.sim
        self.channel = channel
        self.error: BaseException | None = None
        self._bus = bus
        self._stop = threading.Event()
        self._reboot = threading.Event()
        self._silent_stop = threading.Event()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"can-daq-emulator-{channel}", daemon=True)
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def reboot(self) -> None:
        """Ask the emulator thread to reboot the node (:meth:`CanDaqNode.reboot`) at its next
        turn, within ``_POLL_S`` (thread-safe: the node's state belongs to that thread)."""
        self._reboot.set()

    def stop_silently(self) -> None:
        """Ask the emulator thread to put the node in stopped without a heartbeat
        (:meth:`CanDaqNode.stop_silently`) at its next turn (thread-safe)."""
        self._silent_stop.set()

    def stop(self) -> None:
        """Stop the thread and release the bus (safe to call twice)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        if self._bus is not None:
            bus, self._bus = self._bus, None
            bus.shutdown()

    def _run(self) -> None:
        import can

        node, bus = self.node, self._bus
        try:
            while not self._stop.is_set():
                now = time.monotonic() - self._t0
                if self._reboot.is_set():
                    self._reboot.clear()
                    self._send(can, bus, node.reboot(now))
                if self._silent_stop.is_set():
                    self._silent_stop.clear()
                    node.stop_silently(now)
                self._send(can, bus, node.tick(now))
                msg = bus.recv(timeout=max(0.0, min(_POLL_S, node.next_due_s() - now)))
                if msg is None or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                    continue
                self._send(can, bus, node.receive(msg.arbitration_id, bytes(msg.data), time.monotonic() - self._t0))
        except Exception as exc:  # kept for the owner to see; the thread ends, the node goes silent
            if not self._stop.is_set():
                self.error = exc

    @staticmethod
    def _send(can: Any, bus: Any, frames: Sequence[cc.Message]) -> None:
        for frame in frames:
            arbitration_id, data = frame.encode()
            bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))


def start_emulator_thread(arm: ArmConfig, interface: str = "virtual", channel: str | None = None,
                          node_id: int = 1, sim_options: SimArmOptions | None = None,
                          mv_per_u: float = 10000.0, bitrate: int = 1_000_000,
                          peer: NodePeer = NodePeer()) -> EmulatorHandle:
    """Start the DAQ node over a fresh :class:`SimArm` on a python-can bus, in a daemon thread.

    ``channel`` None picks a unique virtual channel name (``handle.channel``).

    Raises:
        ValueError: a bad ``node_id`` or ``mv_per_u``.
        OSError: the bus cannot be created.
    """
    import can

    node = CanDaqNode(SimArm(arm, sim_options or SimArmOptions()), node_id, mv_per_u, peer=peer)
    channel = channel or f"scorbot-daq-{uuid.uuid4().hex[:12]}"
    try:
        bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
    except can.CanError as exc:
        raise OSError(f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}") from exc
    return EmulatorHandle(node, bus, channel)


# -- console script ---------------------------------------------------------------------------------
def _node_id(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not cc.NODE_MIN <= value <= cc.NODE_MAX:
        raise argparse.ArgumentTypeError(f"{value} is outside {cc.NODE_MIN}..{cc.NODE_MAX}")
    return value


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{value} must be a positive finite number")
    return value


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="scorbot-daq-emulator",
        description="Emulate the Scorbot CAN DAQ node (protocol v1) over the simulated arm on a python-can bus.")
    p.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    p.add_argument("--channel", default="vcan0", help="python-can channel (default vcan0)")
    p.add_argument("--bitrate", type=int, default=1_000_000, help="bit rate [bit/s] (default 1000000)")
    p.add_argument("--node-id", type=_node_id, default=1, help="node id N, 1..127 (default 1)")
    p.add_argument("--mv-per-u", type=_positive, default=10000.0, help="DAC millivolts for u = 1 (default 10000)")
    p.add_argument("--arm", help="arm config YAML (default: the shipped scorbot-er4pc.yaml)")
    p.add_argument("--sim", help="YAML with SimArmOptions (initial pose, noise, watchdog, motor_direction, ...)")
    p.add_argument("--peer", help="YAML with NodePeer options (reserved_byte, undefined_status_bits, "
                                  "announce_state_changes, heartbeat_period_s)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the emulator until SIGINT or SIGTERM.  Exit 0 on a clean stop, 2 on bad arguments or
    config, 1 when the bus cannot be opened or the node fails."""
    import can

    from config.files import read_yaml, shipped

    parser = _parser()
    args = parser.parse_args(argv)
    if args.interface not in can.VALID_INTERFACES:
        parser.error(f"--interface {args.interface!r}: not a python-can interface; "
                     f"known: {', '.join(sorted(can.VALID_INTERFACES))}")
    try:
        arm_path = args.arm or str(shipped("arm/scorbot-er4pc.yaml"))
        arm = build(ArmConfig, read_yaml(arm_path), source=arm_path)
        sim_options = build(SimArmOptions, read_yaml(args.sim), source=args.sim) if args.sim else SimArmOptions()
        peer = build(NodePeer, read_yaml(args.peer), source=args.peer) if args.peer else NodePeer()
    except ConfigError as exc:
        print(f"scorbot-daq-emulator: {exc}", file=sys.stderr)
        return 2
    try:
        handle = start_emulator_thread(arm, args.interface, args.channel, args.node_id, sim_options,
                                       args.mv_per_u, args.bitrate, peer)
    except OSError as exc:
        print(f"scorbot-daq-emulator: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    print(f"scorbot-daq-emulator: node {args.node_id} on {args.interface}:{args.channel}", file=sys.stderr)
    while handle.running:
        if stop.wait(0.2):
            break
    handle.stop()
    if handle.error is not None:
        print(f"scorbot-daq-emulator: the node failed: {handle.error!r}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
