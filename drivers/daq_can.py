"""The ``daq-can`` driver: the dSPACE-like CAN DAQ node (protocols.md section 2, docs/protocol-can.md).

One control cycle is a SYNC with an incrementing cycle counter, answered by ENC12 and ENC3_IO
(whose ``cycle_echo`` must match; stale replies are discarded), then one DAC frame.  The encoder
zero is kept on the host (the protocol has no ZERO message).  A python-can ``Notifier`` thread
feeds a listener that never raises: it decodes frames, tracks the node's heartbeat and queues the
replies for :meth:`DaqCanDriver.read`.  A dead Notifier thread (a bus error, a listener fault) is
turned into :class:`~drivers.base.DriverIOError` by the next ``read``/``write``.

python-can is imported in :meth:`DaqCanDriver.open` only.

Timing here is wall-clock (``time.monotonic``): the node runs in real time whatever clock the
daemon injects.
"""
from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from config.schema import spec
from controller.arm import ArmConfig
from drivers import can_codec as cc
from drivers.base import Command, Driver, DriverIOError, DriverTimeout, Feedback, driver_options

#: Fault names for the status bits of ENC3_IO.
_STATUS_FAULTS = ((cc.STATUS_ESTOP_LATCHED, "estop"), (cc.STATUS_WATCHDOG, "watchdog"),
                  (cc.STATUS_ENCODER_ERROR, "encoder"))

#: How long the Notifier thread blocks in one ``bus.recv`` [s]: bounds the time ``close`` waits.
_NOTIFIER_POLL_S = 0.02


@dataclass(frozen=True)
class DaqCanOptions:
    """Options of the ``daq-can`` driver (config/drivers/daq-can.yaml), built with ``config.schema.build``."""

    interface: str = spec("socketcan", doc="python-can interface: socketcan, virtual, pcan, kvaser, ...")
    channel: str = spec("can0", doc="python-can channel (a netdev for socketcan, any name for virtual)")
    bitrate: int = spec(1_000_000, ge=10_000, le=1_000_000,
                        doc="bit rate [bit/s] (socketcan takes it from `ip link`; 500 kbit/s suffices to 500 Hz)")
    node_id: int = spec(1, ge=cc.NODE_MIN, le=cc.NODE_MAX, doc="CANopen node id N of the DAQ")
    sync_reply_timeout_s: float | None = spec(None, gt=0.0, le=1.0,
                                              doc="wait for ENC12 + ENC3_IO after one SYNC before it counts as a "
                                                  "miss [s]; null: a fraction of the loop period")
    sync_counter: bool = spec(True, doc="send SYNC with the cycle counter (v1); false: the plain CANopen SYNC "
                                        "without data (v1.1), replies matched by arrival")
    max_consecutive_misses: int = spec(3, ge=1, le=100,
                                       doc="SYNCs per read() without a reply before read() raises TimeoutError")
    heartbeat_timeout_s: float = spec(0.35, gt=cc.HEARTBEAT_PERIOD_S, le=10.0,
                                      doc="no HEARTBEAT for this long is the 'heartbeat' fault [s] (period 0.1 s)")
    open_timeout_s: float = spec(1.0, gt=cc.HEARTBEAT_PERIOD_S, le=30.0,
                                 doc="open(): wait this long for a heartbeat, then for the operational state [s]")
    mv_per_u: float = spec(10000.0, gt=0.0, le=100000.0, doc="DAC millivolts for u = 1")
    mv_limit: int = spec(10000, gt=0, le=cc.MV_FULL_SCALE, doc="largest |DAC| the driver sends [mV]")


class _FrameRouter:
    """The Notifier's listener.  Never raises: an unexpected error is kept in ``error`` and the
    driver reports it from the next read/write as a DriverIOError."""

    def __init__(self, node_id: int) -> None:
        self.node_id = node_id
        self.replies: queue.SimpleQueue[cc.Enc12 | cc.Enc3Io] = queue.SimpleQueue()
        #: (state, monotonic receive time) of the last heartbeat, or None before the first.
        self.heartbeat: tuple[int, float] | None = None
        self.heartbeat_event = threading.Event()
        self.bad_frames = 0
        self.last_bad: str = ""          # why the last rejected frame was rejected
        self.ignored = 0                 # frames whose undefined bits / reserved byte were ignored
        self.last_ignored: str = ""
        self.error: BaseException | None = None

    def __call__(self, msg: Any) -> None:
        try:
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                return
            try:
                frame, ignored = cc.decode_lenient(msg.arbitration_id, msg.data)
            except cc.CanFrameError as exc:
                self.bad_frames += 1
                self.last_bad = f"id 0x{msg.arbitration_id:03X}: {exc}"
                return
            if getattr(frame, "node", None) != self.node_id:
                return
            if ignored:
                self.ignored += 1
                self.last_ignored = ignored
            if isinstance(frame, cc.Heartbeat):
                self.heartbeat = (frame.state, time.monotonic())
                self.heartbeat_event.set()
            elif isinstance(frame, (cc.Enc12, cc.Enc3Io)):
                self.replies.put(frame)
        except Exception as exc:  # a listener must never raise (it would kill the Notifier)
            self.error = exc


class DaqCanDriver(Driver):
    """Driver of the CAN DAQ node.  See the module docstring and docs/protocol-can.md.

    Args:
        arm: counts per rad and directions of the encoders.
        options: :class:`DaqCanOptions` fields as a mapping (unknown keys -> ValueError naming them).
        clock: accepted for the driver contract; the bus runs on wall-clock time.

    Feedback: ``enabled`` is status bit 0 for all three axes; ``faults`` holds "estop",
    "watchdog", "encoder" from the status bits and "heartbeat" when no heartbeat came within
    ``heartbeat_timeout_s`` or the node is not operational (a heartbeat older than the driver's
    last NMT start does not count against a node that answers SYNC: it sends PDOs only while
    operational); ``output`` is the last DAC value sent,
    in the u scale, while the outputs are enabled (the protocol does not echo outputs);
    ``device_time_s`` is the host's monotonic time at which the ENC3_IO reply arrived.
    """

    name = "daq-can"

    def __init__(self, arm: ArmConfig, options: Mapping[str, Any] | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        super().__init__(arm, options, clock)
        self.options: DaqCanOptions = driver_options(DaqCanOptions, options, "daq-can")
        self._bus: Any = None
        self._notifier: Any = None
        self._router: _FrameRouter | None = None
        self._cycle = 0
        self._seq = 0
        self._offset = [0, 0, 0]
        self._last_dac_mv = (0, 0, 0)
        self._start_sent_s: float | None = None   # monotonic time of the last NMT start sent
        self._answered = False      # the last SYNC exchange got its reply pair (the node is in state 5)
        self._bad_at_answer = 0     # the router's rejected-frame count at the last answered SYNC

    def timeout_settings(self) -> str:
        o = self.options
        return self.describe_deadline("sync_reply_timeout_s", o.sync_reply_timeout_s, o.max_consecutive_misses)

    @property
    def sync_reply_timeout_s(self) -> float:
        """The wait for one reply pair [s]: the option, or a fraction of the loop period."""
        return self.reply_deadline_s(self.options.sync_reply_timeout_s)

    # -- lifecycle ------------------------------------------------------------------------------
    @property
    def bus(self) -> Any:
        """The python-can bus while open (for diagnostics and fault-injection tests), else None."""
        return self._bus

    @property
    def notifier(self) -> Any:
        """The python-can Notifier feeding the listener while open, else None."""
        return self._notifier

    def open(self) -> None:
        """Connect, wait for the node's heartbeat, start it (NMT start), wait until it is
        operational, then send a zero DAC frame with the outputs disabled.

        Raises:
            ValueError: ``interface`` is not a python-can interface.
            DriverIOError: the bus cannot be created (interface unavailable, no such channel).
            TimeoutError: no heartbeat, or the node did not become operational, within
                ``open_timeout_s`` (the message says what was seen).
        """
        if self._open:
            return
        import can

        o = self.options
        if o.interface not in can.VALID_INTERFACES:
            raise ValueError(f"driver daq-can options: interface = {o.interface!r}: not a python-can interface; "
                             f"known: {', '.join(sorted(can.VALID_INTERFACES))}")
        try:
            bus = can.Bus(interface=o.interface, channel=o.channel, bitrate=o.bitrate)
        except (can.CanError, OSError, ImportError, ValueError) as exc:
            raise DriverIOError(f"daq-can: cannot open CAN interface {o.interface!r} channel {o.channel!r}: {exc}") from exc
        router = _FrameRouter(o.node_id)
        try:
            notifier = can.Notifier(bus, [router], timeout=_NOTIFIER_POLL_S)
        except BaseException:
            bus.shutdown()
            raise
        self._bus, self._notifier, self._router = bus, notifier, router
        self._open = True
        try:
            self._start_node()
            self._send_dac((0, 0, 0), 0)
        except BaseException:
            self.close()
            raise

    def _start_node(self) -> None:
        o, router = self.options, self._router
        assert router is not None
        where = f"node {o.node_id} on {o.interface}:{o.channel}"
        if not router.heartbeat_event.wait(o.open_timeout_s):
            raise DriverTimeout(f"daq-can: no HEARTBEAT (id 0x{cc.HEARTBEAT_BASE + o.node_id:03X}) from {where} "
                                f"within {o.open_timeout_s} s; bad frames seen: {router.bad_frames}")
        self._check_link()
        self._send_start()
        deadline = time.monotonic() + o.open_timeout_s
        while True:
            hb = router.heartbeat
            if hb is not None and hb[0] == cc.STATE_OPERATIONAL:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                seen = cc.STATE_NAMES.get(hb[0], hex(hb[0])) if hb else "nothing"
                raise DriverTimeout(f"daq-can: {where} did not become operational within {o.open_timeout_s} s "
                                    f"after NMT start; last heartbeat state: {seen}")
            router.heartbeat_event.clear()
            router.heartbeat_event.wait(min(left, cc.HEARTBEAT_PERIOD_S))

    def close(self) -> None:
        """Zero the outputs with enable off, stop the node (NMT stop), release the bus.  Idempotent;
        the goodbye frames are best effort (a dead link is not an error here)."""
        bus, notifier = self._bus, self._notifier
        if bus is None:
            self._open = False
            return
        import can

        # Sending does not need the receive thread: zero the outputs even when it has died.
        for frame in (self._dac_frame((0, 0, 0), 0), cc.Nmt(cc.NMT_STOP, self.options.node_id)):
            try:
                self._send(frame)
            except DriverIOError:
                break
        if notifier is not None:
            notifier.stop(timeout=1.0)
        try:
            bus.shutdown()
        except (can.CanError, OSError):
            pass  # the link is already gone; nothing is left to release
        self._bus = self._notifier = self._router = None
        self._open = False

    # -- the cycle --------------------------------------------------------------------------------
    def read(self) -> Feedback:
        """One SYNC exchange (retried up to ``max_consecutive_misses`` times).

        Raises:
            DriverTimeout: no matching ENC12 + ENC3_IO after ``max_consecutive_misses`` SYNCs.
            DriverIOError: the driver is not open, or the bus / Notifier thread failed.
        """
        raw, io, t_rx = self._sample()
        counts = tuple(raw[j] - self._offset[j] for j in range(3))
        enabled = bool(io.status & cc.STATUS_ENABLED)
        faults = {name for bit, name in _STATUS_FAULTS if io.status & bit}
        if not self._heartbeat_ok():
            faults.add("heartbeat")
        output = self.from_device_u(cc.mv_to_u(self._last_dac_mv, self.options.mv_per_u)) if enabled else (0.0, 0.0, 0.0)
        self.stats.cycles += 1
        return Feedback(
            q_rad=self.counts_to_rad(counts),
            counts=counts,  # type: ignore[arg-type]
            home_switch=tuple(bool(io.din & bit) for bit in cc.DIN_HOME),  # type: ignore[arg-type]
            estop_input=bool(io.din & cc.DIN_ESTOP_INPUT),
            enabled=(enabled, enabled, enabled),
            faults=frozenset(faults),
            device_time_s=t_rx,
            output=output,
        )

    def write(self, command: Command) -> None:
        """Send one DAC frame: clamp(u) * mv_per_u limited to mv_limit, ctrl enable / e-stop bits.
        A command without ``enable`` (or with ``estop``) sends 0 mV, and sends it even when the
        receive thread has failed (the error is raised after the frame went out).

        Raises:
            DriverIOError: the driver is not open, or the bus / Notifier thread failed.
        """
        ctrl = 0
        mv = (0, 0, 0)
        if command.estop:
            ctrl |= cc.CTRL_ESTOP
        elif command.enable:
            ctrl |= cc.CTRL_ENABLE
            mv = cc.u_to_mv(self.to_device_u(command.u), self.options.mv_per_u, self.options.mv_limit)
        self._send_dac(mv, ctrl, zeroing=not ctrl & cc.CTRL_ENABLE)

    def clear_faults(self) -> None:
        """Start (NMT start) a node that is not known to be operational, then send a DAC frame
        with ctrl bit 2 (clear latched faults), 0 mV and enable off.  Known operational means:
        the last SYNC was answered (a node answers only in state 5) and its heartbeat says so; a
        node that rebooted, or went to stopped without announcing it yet, gets the start.
        Neither frame enables the outputs: a clear never starts motion (a node enters
        operational with its outputs off).

        Raises:
            DriverIOError: the driver is not open, or the bus / Notifier thread failed.
        """
        self._check_link()
        if not (self._answered and self._heartbeat_ok()):
            self._send_start()
        self._send_dac((0, 0, 0), cc.CTRL_CLEAR)

    def zero_encoders(self, joints: Sequence[int]) -> None:
        """Host-side zero: sample the node now and keep the counts of ``joints`` (1-based) as offsets.

        Raises:
            ValueError: a joint is not 1, 2 or 3.
            DriverTimeout, DriverIOError: as :meth:`read`.
        """
        idx = []
        for j in joints:
            if isinstance(j, bool) or not isinstance(j, int) or not 1 <= j <= 3:
                raise ValueError(f"zero_encoders: joint must be 1, 2 or 3, got {j!r}")
            idx.append(j - 1)
        raw, _, _ = self._sample()
        for j in idx:
            self._offset[j] = raw[j]

    # -- internals ----------------------------------------------------------------------------------
    def _check_link(self) -> None:
        if not self._open or self._router is None:
            raise DriverIOError("daq-can: the driver is not open")
        exc = self._notifier.exception or self._router.error
        if exc is not None:
            raise DriverIOError(f"daq-can: the CAN receive thread failed: {type(exc).__name__}: {exc}") from exc

    def _send(self, frame: cc.Message) -> None:
        import can

        arbitration_id, data = frame.encode()
        try:
            self._bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
        except (can.CanError, OSError) as exc:
            raise DriverIOError(f"daq-can: sending {type(frame).__name__.upper()} failed: {exc}") from exc

    def _dac_frame(self, mv: tuple[int, int, int], ctrl: int) -> cc.Dac:
        self._seq = (self._seq + 1) & 0xFF
        return cc.Dac(self.options.node_id, mv, ctrl, self._seq)

    def _send_dac(self, mv: tuple[int, int, int], ctrl: int, *, zeroing: bool = False) -> None:
        """Send a DAC frame on a healthy link.  A ``zeroing`` frame (outputs off) goes out before
        the receive thread is checked: sending does not need it, and a node left at its last DAC
        value until its own watchdog is what a failed safe write must never cause."""
        if not zeroing:
            self._check_link()
        elif not self._open:
            raise DriverIOError("daq-can: the driver is not open")
        self._send(self._dac_frame(mv, ctrl))
        self._last_dac_mv = mv
        if zeroing:
            self._check_link()

    def _send_start(self) -> None:
        # The time before the frame goes out: a heartbeat received after it is never taken for
        # one sent before the start.
        self._start_sent_s = time.monotonic()
        self._send(cc.Nmt(cc.NMT_START, self.options.node_id))

    def _heartbeat_recent(self, hb: tuple[int, float]) -> bool:
        return time.monotonic() - hb[1] <= self.options.heartbeat_timeout_s

    def _heartbeat_ok(self) -> bool:
        """A recent heartbeat saying operational, judged right after the node answered a SYNC
        (:meth:`read`): a non-operational heartbeat received before our last NMT start is out of
        date then (a real node need not announce the change at once; its next periodic
        heartbeat will)."""
        hb = self._router.heartbeat if self._router else None
        if hb is None or not self._heartbeat_recent(hb):
            return False
        return hb[0] == cc.STATE_OPERATIONAL or (self._start_sent_s is not None and hb[1] <= self._start_sent_s)

    def _sample(self) -> tuple[tuple[int, int, int], cc.Enc3Io, float]:
        """SYNC until a matching ENC12 + ENC3_IO pair arrives: (raw counts, ENC3_IO, receive time)."""
        o = self.options
        self._check_link()
        router = self._router
        assert router is not None    # _check_link raised otherwise
        wait_s = self.sync_reply_timeout_s
        for attempt in range(o.max_consecutive_misses):
            self._check_link()
            replies = router.replies
            while not replies.empty():  # leftovers of earlier cycles are stale by definition
                replies.get_nowait()
                self.stats.dropped_frames += 1
            self._cycle = (self._cycle + 1) & 0xFF
            cycle = self._cycle if o.sync_counter else None
            self._send(cc.Sync(cycle))
            pair = self._await_pair(cycle, time.monotonic() + wait_s)
            self._update_frame_stats()
            if pair is not None:
                self._answered = True
                self._bad_at_answer = router.bad_frames
                return pair
            self.stats.timeouts += 1
            if attempt + 1 < o.max_consecutive_misses:
                self.stats.retries += 1
        self._answered = False
        self._check_link()  # a dead receive thread is an I/O error, not a timeout
        rejected = router.bad_frames - self._bad_at_answer
        why = f"; {rejected} frame(s) from the bus were rejected since the last answer" if rejected else ""
        if rejected and router.last_bad:
            why += f", the last: {router.last_bad}"
        raise DriverTimeout(f"daq-can: node {o.node_id} did not answer {o.max_consecutive_misses} SYNCs in a row "
                            f"(waited {wait_s:g} s each){why}")

    def _update_frame_stats(self) -> None:
        r = self._router
        if r is not None:
            self.stats.extra.update(bad_frames=r.bad_frames, ignored_bits=r.ignored)

    def _await_pair(self, cycle: int | None, deadline: float) -> tuple[tuple[int, int, int], cc.Enc3Io, float] | None:
        """The ENC12 + ENC3_IO answering SYNC ``cycle`` (None: a v1.1 SYNC without counter, whose
        reply echoes 0 and is the first pair to arrive after it), or None at the deadline."""
        enc12: cc.Enc12 | None = None
        replies = self._router.replies
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                frame = replies.get(timeout=left)
            except queue.Empty:
                return None
            if isinstance(frame, cc.Enc12):
                enc12 = frame  # ENC12 precedes its ENC3_IO; a newer one replaces an unanswered one
            elif enc12 is not None and (cycle is None or frame.cycle_echo == cycle):
                return (enc12.enc1, enc12.enc2, frame.enc3), frame, time.monotonic()
            else:
                self.stats.dropped_frames += 1 + (enc12 is not None)
                enc12 = None
