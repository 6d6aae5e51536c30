"""A raw protocol link to the firmware in simavr: frames built and parsed with the Python codec,
written to and read from the co-simulation's pty with pyserial (no driver in between)."""
from __future__ import annotations

import time

import serial

from drivers import serial_codec as wire
from drivers.emulators.firmware_box import F_CPU_HZ, FirmwareBoxHandle, start_firmware_box
from controller.arm import ArmConfig

#: Wall-clock patience for one reply: the simulation may run at a fraction of real time.
REPLY_WAIT_S = 2.0


class FirmwareLink:
    """The firmware box and a serial port on its pty.  ``close()`` ends both."""

    def __init__(self, arm: ArmConfig | None = None, **box_options) -> None:
        self.box: FirmwareBoxHandle = start_firmware_box(arm or ArmConfig(), **box_options)
        try:
            self.port = serial.Serial(self.box.device_path, timeout=0.02)
        except BaseException:
            self.box.stop()
            raise
        self.parser = wire.FrameParser()
        self._seq = 0

    @property
    def sim(self):
        return self.box.sim

    def next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def send_raw(self, data: bytes) -> None:
        self.port.write(data)

    def read_frames(self, until_seq: int | None = None, wait_s: float = REPLY_WAIT_S) -> list[bytes]:
        """Raw frames (with their 0x00) received until one carries ``until_seq`` (or ``wait_s``)."""
        frames: list[bytes] = []
        buf = b""
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            buf += self.port.read(max(1, self.port.in_waiting))
            while b"\x00" in buf:
                frame, _, buf = buf.partition(b"\x00")
                if frame:
                    frames.append(frame + b"\x00")
                    if until_seq is not None and self._seq_of(frame) == until_seq:
                        return frames
        return frames

    @staticmethod
    def _seq_of(frame: bytes) -> int | None:
        try:
            return wire.decode_frame(frame)[1]
        except wire.CodecError:
            return None

    def exchange(self, payload: bytes) -> bytes:
        """Send one payload (framed by the Python codec) and return the raw reply frame."""
        self.send_raw(wire.encode_frame(payload))
        frames = self.read_frames(until_seq=payload[1])
        assert frames, f"no reply to {payload.hex()} within {REPLY_WAIT_S} s"
        return frames[-1]

    def request(self, msg: wire.Message) -> wire.Message:
        """Send ``msg`` with a fresh seq; the decoded reply (its seq checked)."""
        import dataclasses

        msg = dataclasses.replace(msg, seq=self.next_seq())
        frame = self.exchange(msg.payload())
        reply = wire.decode(wire.decode_frame(frame[:-1]))
        assert reply.seq == msg.seq
        return reply

    def wait_avr_s(self, seconds: float) -> None:
        self.box.wait_cycles(int(seconds * F_CPU_HZ))

    def close(self) -> None:
        try:
            self.port.close()
        finally:
            self.box.stop()
