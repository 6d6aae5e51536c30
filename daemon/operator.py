"""What other threads hand the control loop and what it hands back.

- :class:`OperatorRequest`: a command from the socket server, a signal handler or a test, taken
  by the loop at the start of the next cycle (``ControlLoop.submit``).
- :class:`OperatorReply`: the loop's answer (the future's result).  A refusal says why *and*
  what to do, e.g. ``"state FAULT (following error, joint 2): run scorbotctl reset"``.
- :class:`StatusSnapshot`: frozen, published by the loop once per cycle by a single reference
  assignment; readers never lock.  ``to_dict()`` gives JSON-ready plain data.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

from controller.trajectory import Trajectory

RequestKind = Literal["start", "stop", "home", "run", "reset", "estop", "commission"]
REQUEST_KINDS: tuple[str, ...] = ("start", "stop", "home", "run", "reset", "estop", "commission")

ReplyCode = Literal["ok", "refused", "bad_request", "internal"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class OperatorRequest:
    """One operator command.

    Attributes:
        kind: "start" (power on, hold the measured pose), "stop" (controlled stop, keep holding;
            from ENABLED: power off), "home", "run", "reset" (FAULT/ESTOP -> DISABLED), "estop".
        trajectory: for "run": already parsed and validated against the arm by the caller.
        controller: for "run": "pd", "dhp" or "mnn".
        joints: for "commission" (from DISABLED: bounded pulses measure the motor directions).
        peer_uid: the socket peer's uid (for the log), None for in-process callers.
        source: who asked ("socket", "signal", "simulate", "test", ...).
    """

    kind: RequestKind
    trajectory: Trajectory | None = None
    controller: str | None = None
    peer_uid: int | None = None
    source: str = "api"
    joints: tuple[int, ...] = (1, 2, 3)     # for "commission": the joints to pulse, in order


@dataclass(frozen=True)
class OperatorReply:
    """The loop's answer.  ``code`` is "ok", "refused", "bad_request" or "internal"."""

    ok: bool
    code: ReplyCode
    message: str = ""
    data: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def success(message: str = "", **data: Any) -> "OperatorReply":
        return OperatorReply(True, "ok", message, dict(data))

    @staticmethod
    def refused(message: str, **data: Any) -> "OperatorReply":
        return OperatorReply(False, "refused", message, dict(data))

    @staticmethod
    def bad_request(message: str) -> "OperatorReply":
        return OperatorReply(False, "bad_request", message)

    @staticmethod
    def internal(message: str) -> "OperatorReply":
        return OperatorReply(False, "internal", message)


@dataclass(frozen=True)
class FaultRecord:
    """A latched fault: loop time [s], cycle, kind, IEC 60204-1 stop category, joint (1-based or None)."""

    time_s: float
    cycle: int
    kind: str
    category: int
    cause: str
    joint: int | None = None

    def describe(self) -> str:
        where = f", joint {self.joint}" if self.joint else ""
        return f"{self.kind.replace('_', ' ')}{where}"

    def to_dict(self) -> dict[str, Any]:
        return {"time_s": self.time_s, "cycle": self.cycle, "kind": self.kind, "category": self.category,
                "cause": self.cause, "joint": self.joint}


@dataclass(frozen=True)
class LoopStats:
    """Timing of recent cycles [s]: wake-up lateness and execution time (p50, p99, max over the
    ring of recent values), deadlines missed in total, overrun cycles (execution > period), and
    the busy time.

    Execution is from the wake-up to the command written (the latency that matters to the arm);
    busy is from the wake-up to the next wait, so it adds what a cycle does after the write (the
    status, the telemetry record, the loop process's requests and replies).  A deadline is missed
    when lateness + busy exceeds the period."""

    lateness_p50_s: float = 0.0
    lateness_p99_s: float = 0.0
    lateness_max_s: float = 0.0
    exec_p50_s: float = 0.0
    exec_p99_s: float = 0.0
    exec_max_s: float = 0.0
    missed_deadlines: int = 0
    overruns: int = 0
    busy_p50_s: float = 0.0
    busy_p99_s: float = 0.0
    busy_max_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class RunInfo:
    """The activity in progress: trajectory name ("homing" while homing), controller, progress 0..1."""

    trajectory: str
    controller: str
    progress: float
    run_dir: str | None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class RunResult:
    """How the last activity ended: "finished", "operator_stop", "fault: <kind>", "shutdown", ...
    ``indices`` holds the quality indices over the trajectory phase (empty if there were none)."""

    trajectory: str
    controller: str
    end_reason: str
    indices: dict[str, list[float]]
    samples: int
    run_dir: str | None

    def to_dict(self) -> dict[str, Any]:
        return {"trajectory": self.trajectory, "controller": self.controller, "end_reason": self.end_reason,
                "indices": {k: list(v) for k, v in self.indices.items()}, "samples": self.samples,
                "run_dir": self.run_dir}


@dataclass(frozen=True)
class StatusSnapshot:
    """The loop's state after one cycle.  Arrays are float tuples (immutable, JSON-ready)."""

    state: str
    cycle: int
    time_s: float
    homed: tuple[bool, bool, bool]
    faults: tuple[FaultRecord, ...]
    q: Vec3
    qd: Vec3
    e: Vec3
    s: Vec3
    u: Vec3
    loop: LoopStats
    run: RunInfo | None = None
    last_result: RunResult | None = None
    driver: str = ""
    unhomed_why: tuple[str, ...] = ()   # why joints lost their zero (outage, device reboot, a fault)
    commission: dict[str, Any] | None = None   # the last commissioning's report (daemon/commission.py)

    def to_dict(self) -> dict[str, Any]:
        def clean(v: Vec3) -> list[float | None]:
            return [float(x) if math.isfinite(x) else None for x in v]

        return {
            "state": self.state, "cycle": self.cycle, "time_s": self.time_s, "homed": list(self.homed),
            "faults": [f.to_dict() for f in self.faults],
            "q": clean(self.q), "qd": clean(self.qd), "e": clean(self.e), "s": clean(self.s),
            "u": clean(self.u), "loop": self.loop.to_dict(),
            "run": self.run.to_dict() if self.run else None,
            "last_result": self.last_result.to_dict() if self.last_result else None,
            "driver": self.driver, "unhomed_why": list(self.unhomed_why), "commission": self.commission,
        }


