"""Desired trajectories: waypoints with durations, interpolated to q_d, q'_d, q''_d at any time.

A trajectory is a list of segments, each a *hold* (rest at a point) or a *move* between two points
with the quintic rest-to-rest time scaling s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (zero velocity
and acceleration at both ends; for a straight line this is the minimum-jerk profile).  Moves run
in joint space, or, for Cartesian files with ``path: line``, along the straight line of point C
with the joints from the elbow-up inverse kinematics.  A load schedule (when the payload is
carried, the article's dp = 1) rides along.

File format (YAML, ``format: 1``), see ``config/trajectories/paper.yaml`` and docs/trajectories.md;
``config.loader.load_trajectory`` reads a file (this module does no I/O).
:func:`validate` checks every sample against the arm's limits before anything moves.
"""
from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from config.schema import ConfigError, build, spec
from controller import kinematics
from controller.arm import ArmConfig, Geometry, JointLimits

Vec3 = tuple[float, float, float]


class TrajectoryLimitError(ValueError):
    """A trajectory sample breaks a joint limit or comes too near a singular pose.

    Attributes: ``segment`` (label), ``joint`` (1-based, 0 for a pose-wide check), ``time_s``,
    ``quantity``, ``value`` and ``limit``.
    """

    def __init__(self, segment: str, joint: int, time_s: float, quantity: str, value: float, limit: str) -> None:
        self.segment, self.joint, self.time_s = segment, joint, time_s
        self.quantity, self.value, self.limit = quantity, value, limit
        who = f"joint {joint}" if joint else "pose"
        super().__init__(f"segment '{segment}', {who}, t = {time_s:.3f} s: {quantity} = {value:.4g} "
                         f"breaks the limit {limit}")

    def __reduce__(self) -> tuple:   # pickle by the constructor's arguments (a worker's error crosses processes)
        return type(self), (self.segment, self.joint, self.time_s, self.quantity, self.value, self.limit), self.__dict__


# --------------------------------------------------------------------------- time scaling

def quintic(tau: float) -> tuple[float, float, float]:
    """s, ds/dtau, d2s/dtau2 of the rest-to-rest quintic at tau in [0, 1]."""
    t2 = tau * tau
    t3 = t2 * tau
    return (t3 * (10.0 - 15.0 * tau + 6.0 * t2),
            30.0 * t2 * (1.0 - 2.0 * tau + t2),
            60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2))


# --------------------------------------------------------------------------- segments

@dataclass(frozen=True)
class Segment:
    """One piece of a trajectory between ``t0_s`` and ``t1_s`` (absolute trajectory time).

    ``q0``/``q1`` are the joint end points [rad]; for a Cartesian line ``c0``/``c1`` hold the end
    points of C [m] and the joints come from the inverse kinematics at each sample.
    """

    label: str
    kind: Literal["hold", "move", "line"]
    t0_s: float
    t1_s: float
    q0: tuple[float, float, float]
    q1: tuple[float, float, float]
    c0: tuple[float, float, float] | None = None
    c1: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        # q0 and q1 - q0 as arrays, once: sample() runs every control cycle (the same numpy
        # operations as converting the tuples there, so the same floats).
        q0 = np.array(self.q0)
        dq = np.subtract(self.q1, self.q0)
        object.__setattr__(self, "_q0_array", q0)
        object.__setattr__(self, "_dq_array", dq)
        # A joint move is sampled on Python floats: the products and sums numpy would form
        # elementwise on these float64 arrays, one by one (three numpy operations on 3-vectors
        # cost more than the whole quintic).  Other dtypes keep the numpy path.
        dur = self.t1_s - self.t0_s
        floats = q0.dtype == np.float64 and dq.dtype == np.float64 and q0.shape == dq.shape == (3,)
        object.__setattr__(self, "_move_floats",
                            (tuple(q0.tolist()), tuple(dq.tolist()), dur * dur) if floats else None)

    def sample(self, t: float, geometry: Geometry | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.kind == "hold":
            return self._q0_array.copy(), np.zeros(3), np.zeros(3)
        dur = self.t1_s - self.t0_s
        # min(1.0, max(0.0, x)) written out (the builtins cost a call each; same result, NaN too).
        tau = (t - self.t0_s) / dur
        tau = tau if tau > 0.0 else 0.0
        tau = tau if tau < 1.0 else 1.0
        s, ds, dds = quintic(tau)
        if self.kind == "move":
            move = self._move_floats
            if move is not None:
                (a1, a2, a3), (d1, d2, d3), dur2 = move
                v, a = ds / dur, dds / dur2
                return (np.array((a1 + s * d1, a2 + s * d2, a3 + s * d3)), np.array((v * d1, v * d2, v * d3)),
                        np.array((a * d1, a * d2, a * d3)))
            dq = self._dq_array
            return self._q0_array + s * dq, (ds / dur) * dq, (dds / (dur * dur)) * dq
        assert geometry is not None and self.c0 is not None and self.c1 is not None
        dc = np.subtract(self.c1, self.c0)
        x = np.add(self.c0, s * dc)
        xd = (ds / dur) * dc
        xdd = (dds / (dur * dur)) * dc
        q = kinematics.inverse(geometry, x)
        jac = kinematics.jacobian(geometry, q)
        qd = np.linalg.solve(jac, xd)
        # J' q' by a central difference of J along q' (exact to O(delta^2)).
        delta = 1e-6
        jdot_qd = (kinematics.jacobian(geometry, q + delta * qd) - kinematics.jacobian(geometry, q - delta * qd)) \
            @ qd / (2 * delta)
        qdd = np.linalg.solve(jac, xdd - jdot_qd)
        return q, qd, qdd


@dataclass(frozen=True)
class LoadInterval:
    """The payload is carried (plant parameters switch to the load set) for from_s <= t < to_s."""

    from_s: float = spec(ge=0.0, doc="time the load is picked [s]")
    to_s: float = spec(ge=0.0, doc="time the load is released [s]")

    def __post_init__(self) -> None:
        if self.to_s <= self.from_s:
            raise ValueError(f"load interval ends ({self.to_s} s) before it starts ({self.from_s} s)")


class Trajectory:
    """A validated-shape, time-indexed sequence of :class:`Segment` objects with a load schedule."""

    def __init__(self, name: str, segments: Sequence[Segment], load: Sequence[LoadInterval] = (),
                 geometry: Geometry | None = None) -> None:
        if not segments:
            raise ValueError("a trajectory needs at least one segment")
        self.name = name
        self.segments = tuple(segments)
        self.load = tuple(load)
        self.geometry = geometry or Geometry()
        self._starts = [s.t0_s for s in self.segments]
        self._cache_lookups()

    def _cache_lookups(self) -> None:
        """What the loop asks every cycle, once: the duration, the load intervals as float pairs,
        and (for segment_at) whether the starts are sorted, with the last segment found."""
        self._duration_s = self.segments[-1].t1_s
        self._load_pairs = tuple((iv.from_s, iv.to_s) for iv in self.load)
        starts = self._starts
        self._sorted = bool(np.all(np.diff(np.asarray(starts, dtype=np.float64)) >= 0.0)) if len(starts) > 1 else True
        self._last: tuple[int, Segment] | None = None

    @property
    def duration_s(self) -> float:
        return self._duration_s

    @property
    def start_q(self) -> np.ndarray:
        return np.array(self.segments[0].q0)

    @property
    def end_q(self) -> np.ndarray:
        last = self.segments[-1]
        return np.array(last.q0 if last.kind == "hold" else last.q1)

    def segment_at(self, t: float) -> Segment:
        starts = self._starts
        last = self._last
        if last is not None and self._sorted:
            # The loop samples forward in time: mostly the last segment found again, or the next.
            # For sorted starts, starts[i] <= t < starts[i + 1] is what the bisection finds.
            i = last[0]
            if starts[i] <= t and (i + 1 == len(starts) or t < starts[i + 1]):
                return last[1]
        i = bisect.bisect_right(starts, t) - 1
        i = min(max(i, 0), len(self.segments) - 1)
        seg = self.segments[i]
        if starts[i] <= t:              # i is then the bisection's own answer, the one cached
            self._last = (i, seg)
        return seg

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q_d [rad], q'_d [rad/s], q''_d [rad/s^2] at trajectory time t (clamped to [0, duration])."""
        duration = self._duration_s
        t = 0.0 if 0.0 > t else t           # min(max(t, 0.0), duration) without the two calls
        t = duration if duration < t else t
        return self.segment_at(t).sample(t, self.geometry)

    def sample_many(self, times_s: Sequence[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The samples at many times, as three arrays of shape (n, 3)."""
        rows = [self.sample(float(t)) for t in times_s]
        return tuple(np.array([r[i] for r in rows]).reshape(-1, 3) for i in range(3))  # type: ignore[return-value]

    def load_active(self, t: float) -> bool:
        """True while the payload is carried (dp = 1)."""
        for from_s, to_s in self._load_pairs:
            if from_s <= t < to_s:
                return True
        return False

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        # Pickled as a few arrays, not one object per segment: the service hands a validated
        # trajectory to the loop process, which unpickles it between two cycles; 10,000
        # Segment objects took longer than a period to unpickle, these arrays a memcpy.
        # The segments come back one at a time when the loop samples them (_PackedSegments).
        segs = self.segments
        kinds = np.array([_KIND_CODES[s.kind] for s in segs], dtype=np.int8)
        times = np.array([(s.t0_s, s.t1_s) for s in segs], dtype=np.float64)
        points = np.array([(*s.q0, *s.q1, *(s.c0 or _NAN3), *(s.c1 or _NAN3)) for s in segs], dtype=np.float64)
        labels = "\n".join(s.label for s in segs)
        return _unpack_trajectory, (self.name, kinds, times, points, labels, self.load, self.geometry)


_KIND_CODES = {"hold": 0, "move": 1, "line": 2}
_KINDS = ("hold", "move", "line")
_NAN3 = (math.nan, math.nan, math.nan)


class _PackedSegments:
    """A trajectory's segments as arrays (see :meth:`Trajectory.__reduce__`); indexing builds the
    :class:`Segment` (the same floats as the original's) and keeps the last few."""

    def __init__(self, kinds: np.ndarray, times: np.ndarray, points: np.ndarray, labels: str) -> None:
        self._kinds, self._times, self._points = kinds, times, points
        self._labels = labels
        self._label_starts: list[int] | None = None
        self._made: dict[int, Segment] = {}

    def __len__(self) -> int:
        return len(self._kinds)

    def __getitem__(self, i: int) -> Segment:
        n = len(self._kinds)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(i)
        seg = self._made.get(i)
        if seg is None:
            seg = self._make(i)
            if len(self._made) >= 8:
                self._made.clear()
            self._made[i] = seg
        return seg

    def __iter__(self):  # type: ignore[no-untyped-def]
        return (self[i] for i in range(len(self)))

    def _label(self, i: int) -> str:
        if self._label_starts is None:   # once, when a label is first asked for
            starts, at = [0], self._labels.find("\n")
            while at >= 0:
                starts.append(at + 1)
                at = self._labels.find("\n", at + 1)
            self._label_starts = starts
        start = self._label_starts[i]
        end = self._label_starts[i + 1] - 1 if i + 1 < len(self._label_starts) else len(self._labels)
        return self._labels[start:end]

    def _make(self, i: int) -> Segment:
        p = self._points[i].tolist()
        kind = _KINDS[int(self._kinds[i])]
        c0 = None if math.isnan(p[6]) else (p[6], p[7], p[8])
        c1 = None if math.isnan(p[9]) else (p[9], p[10], p[11])
        t0, t1 = self._times[i].tolist()
        return Segment(self._label(i), kind, t0, t1, (p[0], p[1], p[2]), (p[3], p[4], p[5]), c0, c1)  # type: ignore[arg-type]


def _unpack_trajectory(name: str, kinds: np.ndarray, times: np.ndarray, points: np.ndarray, labels: str,
                       load: tuple[LoadInterval, ...], geometry: Geometry) -> Trajectory:
    traj = Trajectory.__new__(Trajectory)
    traj.name = name
    traj.segments = _PackedSegments(kinds, times, points, labels)  # type: ignore[assignment]
    traj.load = tuple(load)
    traj.geometry = geometry
    traj._starts = times[:, 0]  # type: ignore[assignment]   # bisect works on the array
    traj._cache_lookups()
    return traj


# --------------------------------------------------------------------------- planning helpers

#: Peaks of ds/dtau and d2s/dtau2 of the quintic, exactly (a rounded 5.7735 let a move exceed its limit).
_QUINTIC_PEAK_SPEED = 15.0 / 8.0
_QUINTIC_PEAK_ACCEL = 10.0 / math.sqrt(3.0)


def move_duration_s(q0: Sequence[float], q1: Sequence[float], limits: JointLimits,
                    speed_fraction: float = 0.5, minimum_s: float = 0.5) -> float:
    """Shortest quintic duration from q0 to q1 that keeps every joint within ``speed_fraction`` of
    its velocity and acceleration limits (quintic peaks: 15/8 dq/T and 10/sqrt(3) dq/T^2)."""
    t = minimum_s
    for j in range(3):
        dq = abs(q1[j] - q0[j])
        t = max(t, _QUINTIC_PEAK_SPEED * dq / (speed_fraction * limits.v_max_rad_s[j]),
                math.sqrt(_QUINTIC_PEAK_ACCEL * dq / (speed_fraction * limits.a_max_rad_s2[j])))
    return t


def point_to_point(q0: Sequence[float], q1: Sequence[float], limits: JointLimits, *,
                   name: str = "move", speed_fraction: float = 0.5, settle_s: float = 0.5) -> Trajectory:
    """A single joint-space quintic move from q0 to q1 sized by the limits, then a short hold."""
    q0t = tuple(float(v) for v in q0)
    q1t = tuple(float(v) for v in q1)
    dur = move_duration_s(q0t, q1t, limits, speed_fraction)
    segs = [Segment(f"{name}", "move", 0.0, dur, q0t, q1t)]
    if settle_s > 0:
        segs.append(Segment(f"{name} settle", "hold", dur, dur + settle_s, q1t, q1t))
    return Trajectory(name, segs)


# --------------------------------------------------------------------------- files

#: Longest motion a trajectory file may describe [s] (repeat x the cycle's holds and moves).
MAX_DURATION_S = 3600.0
#: Most segments a trajectory file may expand to (repeat x the cycle's steps).
MAX_SEGMENTS = 10_000

@dataclass(frozen=True)
class Step:
    """One entry of a file's ``cycle``: either ``hold_s`` or ``move_to`` with ``duration_s``."""

    hold_s: float | None = spec(None, gt=0.0, le=3600.0, doc="rest at the current point for this long [s]")
    move_to: str | None = spec(None, doc="name of the point to move to")
    duration_s: float | None = spec(None, gt=0.0, le=3600.0, doc="duration of the move [s]")

    def __post_init__(self) -> None:
        if (self.hold_s is None) == (self.move_to is None):
            raise ValueError("each step needs exactly one of hold_s or move_to")
        if self.move_to is not None and self.duration_s is None:
            raise ValueError(f"move_to {self.move_to!r} needs duration_s")
        if self.hold_s is not None and self.duration_s is not None:
            raise ValueError("a hold takes hold_s, not duration_s")


@dataclass(frozen=True, kw_only=True)
class TrajectoryFile:
    """The schema of a trajectory YAML file."""

    format: Literal[1] = 1
    name: str = spec(doc="short name, used in run directories and reports")
    description: str = ""
    space: Literal["joint", "cartesian"] = spec("joint", doc="points in joint angles [rad] or point C [m]")
    path: Literal["joint", "line"] = spec("joint", doc="interpolate in joint space, or a straight line of C (cartesian only)")
    points: dict[str, Vec3] = spec(doc="named waypoints")
    start: str = spec(doc="the point the trajectory starts at")
    cycle: tuple[Step, ...] = spec(doc="the steps of one cycle")
    repeat: int = spec(1, ge=1, le=1000, doc="how many times the cycle runs")
    load: tuple[LoadInterval, ...] = spec((), doc="intervals during which the payload is carried")


def from_mapping(data: object, *, source: str = "<trajectory>", geometry: Geometry | None = None) -> Trajectory:
    """Build a :class:`Trajectory` from a parsed YAML mapping.

    Raises:
        ConfigError: a schema error, an unknown point name, an unreachable Cartesian point, a
            ``path: line`` in joint space, a load interval beyond the end, or more motion than
            :data:`MAX_DURATION_S` or :data:`MAX_SEGMENTS` (key ``repeat``).
    """
    spec_ = build(TrajectoryFile, data, source=source)
    geometry = geometry or Geometry()
    if spec_.space == "joint" and spec_.path == "line":
        raise ConfigError(source, "path", "line", "'line' needs space: cartesian")
    joints: dict[str, tuple[float, float, float]] = {}
    for pname, pt in spec_.points.items():
        if spec_.space == "joint":
            joints[pname] = pt
        else:
            try:
                joints[pname] = tuple(float(v) for v in kinematics.inverse(geometry, pt))  # type: ignore[assignment]
            except kinematics.UnreachableError as exc:
                raise ConfigError(source, f"points.{pname}", list(pt), str(exc)) from exc
    if not spec_.cycle:
        raise ConfigError(source, "cycle", [], "at least one step (hold_s or move_to)")
    if spec_.start not in joints:
        raise ConfigError(source, "start", spec_.start, f"one of the points: {', '.join(sorted(joints))}")
    _check_size(spec_, source)
    segments: list[Segment] = []
    t = 0.0
    here = spec_.start
    for cycle_no in range(1, spec_.repeat + 1):
        for i, step in enumerate(spec_.cycle):
            if step.hold_s is not None:
                label = f"cycle {cycle_no} step {i + 1} hold at {here}"
                segments.append(Segment(label, "hold", t, t + step.hold_s, joints[here], joints[here]))
                t += step.hold_s
                continue
            target = step.move_to
            if target not in joints:
                raise ConfigError(source, f"cycle[{i}].move_to", target,
                                  f"one of the points: {', '.join(sorted(joints))}")
            assert step.duration_s is not None
            label = f"cycle {cycle_no} step {i + 1} move {here}->{target}"
            if spec_.path == "line":
                segments.append(Segment(label, "line", t, t + step.duration_s, joints[here], joints[target],
                                        spec_.points[here], spec_.points[target]))
            else:
                segments.append(Segment(label, "move", t, t + step.duration_s, joints[here], joints[target]))
            t += step.duration_s
            here = target
    for k, iv in enumerate(spec_.load):
        if iv.to_s > t + 1e-9:
            raise ConfigError(source, f"load[{k}].to_s", iv.to_s, f"<= the trajectory's duration {t:.3f} s")
    return Trajectory(spec_.name, segments, spec_.load, geometry)


def _check_size(spec_: TrajectoryFile, source: str) -> None:
    """Refuse, before building anything, a file whose motion lasts longer than
    :data:`MAX_DURATION_S` or has more than :data:`MAX_SEGMENTS` segments (what the per-step
    limits alone allow, 1000 repeats of 3600 s holds, would take hours to build and check)."""
    cycle_s = math.fsum(step.hold_s if step.hold_s is not None else step.duration_s or 0.0 for step in spec_.cycle)
    total_s = spec_.repeat * cycle_s
    if total_s > MAX_DURATION_S:
        raise ConfigError(source, "repeat", spec_.repeat,
                          f"at most {MAX_DURATION_S:g} s of motion in all: repeat {spec_.repeat} x {cycle_s:g} s "
                          f"per cycle (its hold_s and duration_s) is {total_s:g} s; lower repeat or the holds")
    count = spec_.repeat * len(spec_.cycle)
    if count > MAX_SEGMENTS:
        raise ConfigError(source, "repeat", spec_.repeat,
                          f"at most {MAX_SEGMENTS} steps in all: repeat {spec_.repeat} x {len(spec_.cycle)} "
                          f"steps per cycle is {count}; lower repeat or merge steps")


# --------------------------------------------------------------------------- validation

def validate(traj: Trajectory, arm: ArmConfig, dt_s: float = 0.01) -> None:
    """Check every sample (every ``dt_s`` and every segment end) against the arm's limits.

    Vectorised per segment (numpy over the samples): a hold is one sample (its pose, at rest); a
    joint-space move is sampled on the grid plus the quintic's exact speed and acceleration peaks
    (a grid can step over them); a Cartesian line on the grid, with the inverse kinematics and
    the Jacobian solved for all samples at once.  The error is the first failing sample in time,
    its joints checked in order (position, speed, acceleration), then the singularity margin.  A
    segment of the same shape as one already passed (the next cycle's) is not checked again.

    Raises:
        TrajectoryLimitError: naming the segment, the joint, the time and the limit broken.
        ValueError: the trajectory was built for another geometry than the arm's (its Cartesian
            points and singularity checks would be wrong for this arm).
    """
    if traj.geometry != arm.geometry:
        raise ValueError(f"trajectory {traj.name!r} was built for {traj.geometry}, the arm {arm.name!r} "
                         f"has {arm.geometry}: build it with the arm's geometry")
    bounds = _Bounds.of(arm.limits)
    passed: set[tuple[object, ...]] = set()
    for seg in traj.segments:
        # A later cycle repeats a segment already checked, shifted in time: the same samples.
        shape = (seg.kind, seg.q0, seg.q1, seg.c0, seg.c1, seg.t1_s - seg.t0_s)
        if shape in passed:
            continue
        if seg.kind == "hold":
            times = np.array([seg.t0_s])
        else:
            n = max(1, int(math.ceil((seg.t1_s - seg.t0_s) / dt_s)))
            times = np.linspace(seg.t0_s, seg.t1_s, n + 1)
            if seg.kind == "move":
                times = np.sort(np.concatenate([times, seg.t0_s + (seg.t1_s - seg.t0_s) * _QUINTIC_PEAKS_TAU]))
        q, qd, qdd, failure = _samples(seg, times, traj.geometry)
        margin = kinematics.singularity_margin(traj.geometry, q)
        _raise_first_breach(seg.label, times, q, qd, qdd, margin, bounds, arm.limits)
        if failure is not None:
            index, reason = failure
            raise TrajectoryLimitError(seg.label, 0, float(times[index]), "reachability", float("nan"), reason)
        passed.add(shape)


#: Where the quintic's speed (tau = 1/2) and acceleration (tau = 1/2 -+ sqrt(3)/6) peak.
_QUINTIC_PEAKS_TAU = np.array([0.5 - math.sqrt(3.0) / 6.0, 0.5, 0.5 + math.sqrt(3.0) / 6.0])


def _samples(seg: Segment, times: np.ndarray, geometry: Geometry
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, str] | None]:
    """q, q', q'' of shape (k, 3) at ``times`` (what :meth:`Segment.sample` gives at each), for
    the samples before the first one that cannot be computed; ``failure`` is that sample's index
    and the reason (an unreachable point or a singular Jacobian of a line), else None."""
    if seg.kind == "hold":
        rest = np.zeros((len(times), 3))
        return np.tile(seg.q0, (len(times), 1)), rest, rest.copy(), None
    dur = seg.t1_s - seg.t0_s
    s, ds, dds = quintic(np.clip((times - seg.t0_s) / dur, 0.0, 1.0))  # type: ignore[arg-type]
    if seg.kind == "move":
        dq = np.subtract(seg.q1, seg.q0)
        return np.add(seg.q0, s[:, None] * dq), (ds / dur)[:, None] * dq, (dds / (dur * dur))[:, None] * dq, None
    assert seg.c0 is not None and seg.c1 is not None
    dc = np.subtract(seg.c1, seg.c0)
    x = np.add(seg.c0, s[:, None] * dc)
    q, ok = kinematics.inverse_many(geometry, x)
    failure: tuple[int, str] | None = None
    if not ok.all():
        k = int(np.argmin(ok))
        try:
            kinematics.inverse(geometry, x[k])
        except kinematics.UnreachableError as exc:   # always: the mask is inverse's own test
            failure = (k, str(exc))
        q, x, s, ds, dds = q[:k], x[:k], s[:k], ds[:k], dds[:k]
    jac = kinematics.jacobian_many(geometry, q)
    xd = (ds / dur)[:, None] * dc
    xdd = (dds / (dur * dur))[:, None] * dc
    k, singular = _first_singular(jac)
    if singular is not None:
        failure = (k, singular)
        q, jac, xd, xdd = q[:k], jac[:k], xd[:k], xdd[:k]
    qd = _solve(jac, xd)
    delta = 1e-6          # J' q' by a central difference of J along q', as Segment.sample
    jdot_qd = np.matmul(kinematics.jacobian_many(geometry, q + delta * qd)
                        - kinematics.jacobian_many(geometry, q - delta * qd), qd[..., None])[..., 0] / (2 * delta)
    return q, qd, _solve(jac, xdd - jdot_qd), failure


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve a[i] x[i] = b[i] for stacks (k, 3, 3) and (k, 3)."""
    return np.linalg.solve(a, b[..., None])[..., 0] if len(a) else np.zeros((0, 3))


def _first_singular(jac: np.ndarray) -> tuple[int, str | None]:
    """The index of the first Jacobian numpy cannot invert and its error, else (len, None)."""
    try:
        np.linalg.inv(jac)
        return len(jac), None
    except np.linalg.LinAlgError:
        for k, one in enumerate(jac):           # rare: find which one, as the scalar solve would
            try:
                np.linalg.inv(one)
            except np.linalg.LinAlgError as exc:
                return k, str(exc)
    return len(jac), None


@dataclass(frozen=True)
class _Bounds:
    """The joint limits as arrays for the vectorised checks."""

    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    margin: float

    @staticmethod
    def of(lim: JointLimits) -> "_Bounds":
        return _Bounds(np.array(lim.q_min_rad), np.array(lim.q_max_rad), np.array(lim.v_max_rad_s),
                       np.array(lim.a_max_rad_s2), lim.singular_margin_rad)


def _raise_first_breach(label: str, times: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                        margin: np.ndarray, b: _Bounds, lim: JointLimits) -> None:
    """Raise for the first sample breaking a limit (in the order of :func:`_check_sample`)."""
    # Columns: joint 1 q, q', q'', joint 2 q, q', q'', joint 3 ..., then the margin.  A NaN
    # position fails (it is not within the range); NaN speeds or margins do not, as before.
    broken = np.concatenate([np.stack([~((b.q_min <= q) & (q <= b.q_max)), np.abs(qd) > b.v_max,
                                       np.abs(qdd) > b.a_max], axis=-1).reshape(len(q), 9),
                             (margin < b.margin)[:, None]], axis=1)
    rows = np.flatnonzero(broken.any(axis=1))
    if len(rows):
        i = int(rows[0])
        _check_sample(label, float(times[i]), q[i], qd[i], qdd[i], lim, margin=float(margin[i]))
        raise AssertionError(f"the vectorised check and _check_sample disagree at {label} t = {times[i]}")


def _check_sample(label: str, t: float, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
                  lim: JointLimits, margin: float) -> None:
    for j in range(3):
        if not (lim.q_min_rad[j] <= q[j] <= lim.q_max_rad[j]):
            raise TrajectoryLimitError(label, j + 1, t, "q [rad]", float(q[j]),
                                       f"[{lim.q_min_rad[j]:.4g}, {lim.q_max_rad[j]:.4g}] rad")
        if abs(qd[j]) > lim.v_max_rad_s[j]:
            raise TrajectoryLimitError(label, j + 1, t, "|q'| [rad/s]", float(abs(qd[j])),
                                       f"{lim.v_max_rad_s[j]:.4g} rad/s")
        if abs(qdd[j]) > lim.a_max_rad_s2[j]:
            raise TrajectoryLimitError(label, j + 1, t, "|q''| [rad/s^2]", float(abs(qdd[j])),
                                       f"{lim.a_max_rad_s2[j]:.4g} rad/s^2")
    if margin < lim.singular_margin_rad:
        raise TrajectoryLimitError(label, 0, t, "singularity margin", margin,
                                   f">= {lim.singular_margin_rad:.4g} (elbow or base-axis singularity)")


__all__ = [
    "Segment", "LoadInterval", "Trajectory", "TrajectoryFile", "Step", "TrajectoryLimitError",
    "quintic", "move_duration_s", "point_to_point", "from_mapping", "validate", "MAX_DURATION_S",
    "MAX_SEGMENTS",
]
