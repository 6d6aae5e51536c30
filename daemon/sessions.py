"""The loop's telemetry sessions: one per activity (a homing or a run), its result, its records.

:class:`Sessions` owns the activity being recorded (trajectory and controller names), its
:class:`~daemon.telemetry.Session`, the sessions that ended this cycle (finished only after the
cycle's record: the cycle that ended an activity is in it) and the result of the last activity
for the status.  :meth:`Sessions.record` writes one cycle's row into the preallocated buffers;
nothing here waits on the disk (the writer thread does).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from controller.base import ControlOutput, Reference, TrackingController
from daemon.operator import FaultRecord, RunResult
from daemon.safety import POWERED, State
from daemon.telemetry import PHASE_HOLD, Session, TelemetryWriter
from drivers.base import Vec3

ZERO3: Vec3 = (0.0, 0.0, 0.0)
_ZERO9 = (0.0,) * 9     # e, e2, s of a cycle without a law
_ZERO18 = (0.0,) * 18   # U_A .. critic_error of a cycle without a law


class Sessions:
    """Telemetry sessions of the loop's activities.

    Args:
        writer: the telemetry writer (started and stopped by the loop).
        header: what every run's header.json holds beside the writer's own fields.
        keep: also keep every session's records in memory (``last_session``).
        block_when_full: a full buffer pool waits for the writer (simulated clock) instead of
            losing the record (real clock: the cycle never waits on the disk).

    Attributes:
        last_session: the session of the last activity started (None: none or not recorded).
    """

    def __init__(self, writer: TelemetryWriter, header: dict[str, Any], *, keep: bool, block_when_full: bool) -> None:
        self._writer = writer
        self._header = header
        self._keep = keep
        self._block_when_full = block_when_full
        self._session: Session | None = None
        self._ending: list[tuple[Session, dict[str, Any]]] = []
        self._activity: tuple[str, str] | None = None
        self._last_result: RunResult | None = None
        self._last_result_session: Session | None = None
        self.last_session: Session | None = None

    @property
    def header(self) -> dict[str, Any]:
        """What every run's header.json holds beside the writer's own fields."""
        return self._header

    def begin(self, trajectory: str, controller: str, ctrl: TrackingController) -> Session:
        """A new session for a request (caller's thread: creates the run directory).

        Raises:
            OSError: the run directory cannot be created or written.
        """
        return self._writer.begin(trajectory, controller, self._header, k=ctrl.n_networks, m=len(ctrl.weight_trace()),
                                  keep=self._keep, block_when_full=self._block_when_full)

    def start(self, session: Session | None, trajectory: str, controller: str) -> None:
        """The activity (trajectory, controller) begins, recorded into ``session``."""
        self._session = session
        self._activity = (trajectory, controller)
        self.last_session = session

    def end(self, reason: str, faults: Sequence[FaultRecord], cycle: int) -> bool:
        """The activity ended (``reason``): its result is kept and its session finished after this
        cycle's record.  False when no activity was going on.  :meth:`clear` follows."""
        if self._activity is None:
            return False
        trajectory, controller = self._activity
        session = self._session
        if session is not None:
            self._ending.append((session, {"end_reason": reason, "faults": [f.to_dict() for f in faults],
                                           "end_cycle": cycle, "trajectory": trajectory, "controller": controller}))
        self._last_result = RunResult(trajectory, controller, reason, {}, session.records if session else 0,
                                      str(session.run_dir) if session and session.run_dir else None)
        self._last_result_session = session
        return True

    def clear(self) -> None:
        """No activity any more (after :meth:`end`)."""
        self._session, self._activity = None, None

    def finish_ending(self) -> None:
        """Finish the sessions that ended (after the cycle's record)."""
        while self._ending:
            session, result = self._ending.pop(0)
            session.finish(result)

    def run_parts(self, progress: float) -> tuple[str, str, float, str | None] | None:
        """The running activity for the status as ``RunInfo``'s fields (``RunInfo(*parts)``: the
        status builds it when read); None: none."""
        if self._activity is None:
            return None
        session = self._session
        return (self._activity[0], self._activity[1], progress,
                str(session.run_dir) if session and session.run_dir else None)

    def status_key(self) -> tuple[int, int, bool]:
        """Changes whenever :meth:`run_parts` (other than the progress) or :meth:`last_result`
        would: an activity starts or ends, a result is stored, or the writer's indices for it
        arrive.  The loop publishes the status at once when it changes."""
        sess = self._last_result_session
        return id(self._activity), id(self._last_result), sess is not None and sess.result is not None

    def last_result(self) -> RunResult | None:
        """The last activity's result, with its indices once the writer has computed them."""
        res = self._last_result
        sess = self._last_result_session
        if res is not None and sess is not None and sess.result is not None and not res.indices:
            idx = sess.result.get("indices") or {}
            res = RunResult(res.trajectory, res.controller, res.end_reason, dict(idx), sess.records, res.run_dir)
            self._last_result, self._last_result_session = res, None
        return res

    def record(self, *, now: float, q: Any, qd: Any, ref: Reference | None, out: ControlOutput | None,
               u_ctrl: Vec3, u_written: Vec3, lateness_s: float, exec_s: float, cycle: int, state: State,
               phase: int, tracker: TrackingController | None, payload: bool) -> None:
        """One cycle's record into the current session (or the one that ended this cycle).

        ``q``, ``qd``: measured [rad], [rad/s]; ``u_ctrl``: the law's output, ``u_written``: what
        was written [N m]; ``tracker``: its weights are recorded (trajectory phase only).
        """
        session = self._session if self._session is not None else (self._ending[-1][0] if self._ending else None)
        if session is None:
            return
        slot = session.row()
        if slot is None:
            return
        b, i = slot
        # The float fields in ROW_FIELDS order (daemon/telemetry.py), one assignment for all.
        # Arrays go in as Python floats (ndarray.tolist): numpy converts a list of floats to
        # its row several times faster than a list of numpy scalars, to the same float64 values.
        if ref is not None:
            vecs: tuple[Any, ...] = (q, qd, ref.q, ref.qd, ref.qdd)
        else:
            vecs = (q, qd, q, ZERO3, ZERO3)
        if out is not None:
            vecs += (out.e, out.e2, out.s, u_ctrl, u_written, out.U_A, out.U_PD, out.U_S, out.U_D,
                     out.actor_error, out.critic_error)
        else:
            vecs += (_ZERO9, u_ctrl, u_written, _ZERO18)
        nd = np.ndarray
        row = [now]
        for v in vecs:
            row += v.tolist() if v.__class__ is nd else v
        row.append(lateness_s)
        row.append(exec_s)
        b.rows[i] = row
        b["cycle"][i] = cycle
        b["state"][i] = int(state)
        b["phase"][i] = phase if state in POWERED else PHASE_HOLD
        if out is not None:
            b["iterations"][i] = out.iterations
            if session.k and len(out.weight_norms) == session.k:
                b["weight_norms"][i] = out.weight_norms
        else:
            b["iterations"][i] = 0
        if session.m and tracker is not None:
            b["weights"][i] = tracker.weight_trace()
        b["load"][i] = payload
        session.commit()
