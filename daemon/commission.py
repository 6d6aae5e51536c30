"""Commissioning: measure each joint's motor direction with small bounded open-loop pulses.

The hold law needs the motor direction (a positive u must drive a joint toward a positive
angle), so commissioning cannot use it: with the axes powered and no law, one joint at a time
gets a pulse of ``+pulse_u`` then one of ``-pulse_u`` (as u; the driver applies the configured
direction; the other joints at 0),
each at most ``pulse_s`` long and ended at once when the joint has moved ``travel_limit_rad``,
with ``settle_s`` at zero output before, between and after.  From the encoder's response:

    rate = (dq+ / t+  -  dq- / t-) / (2 pulse_u)      [rad/s per unit output]

The difference cancels what gravity does to both pulses alike (an unpowered shoulder sags
either way), so the sign of ``rate`` is the sign between the controller's u and the joint's
motion: the inferred motor direction is that sign times the configured one.  A joint whose
response is implausible (both pulses below ``min_counts``: no motion; ``|rate|`` outside
``rate_rad_s_per_u``: motion of the wrong size, e.g. a counts_per_rad off by an order of
magnitude or one dead encoder channel) ends the commissioning there: the joints after it are
not pulsed.  The joint being pulsed travelling ``runaway_rad`` from where its pulses began ends
it at once (outputs off; the other joints get 0, as when disabled), as does every fault, e-stop and operator stop, through the state
machine's COMMISSIONING state (docs/safety.md).

Pure bookkeeping on the loop's feedback (counts, switches): the loop owns time and the outputs.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from config.schema import spec
from controller.arm import ArmConfig

Vec3 = tuple[float, float, float]

#: The phases of one joint, in order: (name, output sign).
_PHASES = (("settle", 0), ("pulse+", 1), ("settle", 0), ("pulse-", -1), ("settle", 0))


@dataclass(frozen=True)
class CommissionSettings:
    """Limits of ``scorbotctl commission`` (the entry file's ``safety.commission``)."""

    pulse_u: float = spec(0.25, gt=0.0, le=0.5, doc="magnitude of each pulse, device output [-] (1 is about 10 V)")
    pulse_s: float = spec(0.3, gt=0.0, le=2.0, doc="longest pulse [s]")
    settle_s: float = spec(0.3, ge=0.0, le=5.0, doc="zero output before, between and after the pulses [s]")
    travel_limit_rad: float = spec(0.12, gt=0.0, le=0.5, doc="a pulse ends at once when its joint moved this far [rad]")
    runaway_rad: float = spec(0.35, gt=0.0, le=1.0,
                              doc="a joint this far from where commissioning found it ends it at once, outputs off [rad]")
    min_counts: int = spec(20, ge=1, le=100000, doc="both pulses moving fewer counts than this is 'no motion'")
    rate_rad_s_per_u: tuple[float, float] = spec(
        (0.05, 10.0), gt=0.0, le=1000.0,
        doc="plausible |rate| [rad/s per unit output]: scorbot-hardware.md gives about 0.4 rad/s at full output "
            "(20-26 deg/s), the simulated plant about 1.5; outside: no real motion or counts_per_rad far off")

    def __post_init__(self) -> None:
        lo, hi = self.rate_rad_s_per_u
        if not lo < hi:
            raise ValueError(f"rate_rad_s_per_u = {list(self.rate_rad_s_per_u)}: need min < max")
        if self.runaway_rad <= self.travel_limit_rad:
            raise ValueError("runaway_rad must be larger than travel_limit_rad")


@dataclass
class JointResult:
    """What one joint's pulses showed.  ``counts`` per pulse sign (+1, -1), ``seconds`` the
    pulses' actual lengths, ``switch_seen`` the home switch closed at any time."""

    joint: int
    counts: dict[int, int] = field(default_factory=dict)
    seconds: dict[int, float] = field(default_factory=dict)
    switch_seen: bool = False
    rate_rad_s_per_u: float = 0.0
    inferred_direction: int | None = None
    plausible: bool = False
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"joint": self.joint, "counts": {"+": self.counts.get(1), "-": self.counts.get(-1)},
                "seconds": {"+": self.seconds.get(1), "-": self.seconds.get(-1)},
                "switch_seen": self.switch_seen, "rate_rad_s_per_u": self.rate_rad_s_per_u,
                "inferred_direction": self.inferred_direction, "plausible": self.plausible, "reason": self.reason}


@dataclass
class CommissionReport:
    """The outcome: per joint results, the configured directions, how it ended."""

    joints: list[JointResult]
    configured_direction: tuple[int, int, int]
    end: str = "running"       # "finished", "refused: ...", "aborted: ..."
    started_s: float = 0.0     # loop time it began [s]: tells one run's report from the next

    @property
    def ok(self) -> bool:
        return self.end == "finished" and all(r.plausible for r in self.joints)

    def inferred_direction(self) -> tuple[int, int, int]:
        """The configured directions with every plausibly measured joint's inferred one."""
        d = list(self.configured_direction)
        for r in self.joints:
            if r.plausible and r.inferred_direction is not None:
                d[r.joint - 1] = r.inferred_direction
        return d[0], d[1], d[2]

    def to_dict(self) -> dict[str, Any]:
        return {"end": self.end, "ok": self.ok, "started_s": self.started_s, "configured_direction": list(self.configured_direction),
                "inferred_direction": list(self.inferred_direction()),
                "joints": [r.to_dict() for r in self.joints]}


class Commissioning:
    """One commissioning run over ``joints`` (1-based), fed each cycle by :meth:`step`.

    Args:
        arm: counts per rad (for the rate) and the configured motor direction.
        settings: the pulses' limits.
        joints: the joints to commission, in order.
        q0_rad: the measured angles when it began [rad] (the first joint's runaway origin).
        counts0: the encoder counts then.
        now_s: the loop time it began [s].
    """

    def __init__(self, arm: ArmConfig, settings: CommissionSettings, joints: Sequence[int],
                 q0_rad: Sequence[float], counts0: Sequence[int], now_s: float) -> None:
        self.arm, self.settings = arm, settings
        self.report = CommissionReport([JointResult(j) for j in joints], tuple(arm.motors.direction),
                                       started_s=now_s)
        self._q0 = [float(v) for v in q0_rad]    # where the joint being pulsed started [rad]
        self._q_now = list(self._q0)
        self._joint_index = 0
        self._phase = 0
        self._t_phase = now_s
        self._counts_phase = tuple(int(c) for c in counts0)
        self.done = False

    @property
    def joint(self) -> int | None:
        """The joint being commissioned (1-based), None when done."""
        if self.done:
            return None
        return self.report.joints[self._joint_index].joint

    def progress(self) -> float:
        n = len(self.report.joints) * len(_PHASES)
        return min(1.0, (self._joint_index * len(_PHASES) + self._phase) / n) if n else 1.0

    def step(self, now_s: float, q_rad: Sequence[float], counts: Sequence[int], switches: Sequence[bool]) -> Vec3:
        """This cycle's device output [-] per joint (0 when done).  Ends the run (``done``,
        ``report.end``) when the last phase is over, a response is implausible, or a joint ran
        away."""
        if self.done:
            return 0.0, 0.0, 0.0
        self._q_now = [float(v) for v in q_rad]
        s = self.settings
        result = self.report.joints[self._joint_index]
        jj = result.joint - 1
        if abs(float(q_rad[jj]) - self._q0[jj]) > s.runaway_rad:
            self._finish(f"aborted: joint {jj + 1} moved {abs(float(q_rad[jj]) - self._q0[jj]):.3f} rad, beyond "
                         f"runaway_rad {s.runaway_rad:g}: outputs off; check the wiring, or rest the arm on its "
                         "end stops (it sags unpowered) before commissioning")
            return 0.0, 0.0, 0.0
        result.switch_seen = result.switch_seen or bool(switches[jj])
        name, sign = _PHASES[self._phase]
        elapsed = now_s - self._t_phase
        moved = int(counts[jj]) - self._counts_phase[jj]
        travelled = abs(moved) / self.arm.encoders.counts_per_rad[jj]
        limit_s = s.pulse_s if sign else s.settle_s
        if elapsed >= limit_s - 1e-9 or (sign and travelled >= s.travel_limit_rad):
            if sign:
                result.counts[sign], result.seconds[sign] = moved, max(elapsed, 1e-9)
            self._next_phase(now_s, counts)
            if self.done:
                return 0.0, 0.0, 0.0
            name, sign = _PHASES[self._phase]
            jj = self.report.joints[self._joint_index].joint - 1
        out = [0.0, 0.0, 0.0]
        out[jj] = sign * s.pulse_u
        return out[0], out[1], out[2]

    def abort(self, why: str) -> None:
        """End it now (a fault, an e-stop, an operator stop): ``report.end`` says why."""
        if not self.done:
            self._finish(f"aborted: {why}")

    # ------------------------------------------------------------------ internals
    def _next_phase(self, now_s: float, counts: Sequence[int]) -> None:
        self._phase += 1
        self._t_phase = now_s
        self._counts_phase = tuple(int(c) for c in counts)
        if self._phase < len(_PHASES):
            return
        result = self.report.joints[self._joint_index]
        self._judge(result)
        if not result.plausible:
            self._finish(f"refused: joint {result.joint}: {result.reason}")
            return
        self._joint_index += 1
        self._phase = 0
        if self._joint_index >= len(self.report.joints):
            self._finish("finished")
        else:     # the next joint's runaway check starts where it is now
            self._q0 = list(self._q_now)

    def _judge(self, r: JointResult) -> None:
        s, jj = self.settings, r.joint - 1
        k = self.arm.encoders.counts_per_rad[jj] * self.arm.encoders.direction[jj]   # counts per rad, signed
        cp, cm = r.counts.get(1, 0), r.counts.get(-1, 0)
        rate = (cp / k / r.seconds.get(1, 1.0) - cm / k / r.seconds.get(-1, 1.0)) / (2.0 * s.pulse_u)
        r.rate_rad_s_per_u = rate
        lo, hi = s.rate_rad_s_per_u
        if abs(cp) < s.min_counts and abs(cm) < s.min_counts:
            r.reason = (f"no motion: {cp:+d} and {cm:+d} counts (fewer than min_counts {s.min_counts}); "
                        "check the motor's power and cable and the encoder, or raise pulse_u")
        elif not math.isfinite(rate) or not lo <= abs(rate) <= hi:
            r.reason = (f"|rate| {abs(rate):.3g} rad/s per u is outside the plausible {lo:g}..{hi:g} "
                        "(scorbot-hardware.md): check encoders.counts_per_rad and both encoder channels")
        else:
            r.plausible = True
            r.inferred_direction = (1 if rate > 0 else -1) * self.report.configured_direction[jj]

    def _finish(self, end: str) -> None:
        self.done = True
        self.report.end = end
