"""How a run ended, as the operator is told: the final result, telemetry trouble, cut-short runs.

Pure functions of plain data (status and result dicts), shared by the server (which joins the
loop's last result with the telemetry writer's final one), scorbotctl and the run listings.

- :func:`with_final_result`: the status's ``last_result`` with ``final`` (the writer has computed
  it: indices over every record, the sample count) and the run's ``telemetry`` outcome.
- :func:`telemetry_problem`: why a run's telemetry is not complete (None: it is).
- :func:`cut_short_note`: "cut short at t = 12.34 s" for a run closed as interrupted.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

#: end_reason of a run whose daemon died before writing its result (daemon/interrupted_runs.py).
INTERRUPTED = "interrupted"


def with_final_result(loop_result: Mapping[str, Any] | None,
                      final: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """``loop_result`` (the loop's ``RunResult.to_dict()``, published the cycle the run ended)
    completed by ``final`` (the writer's result of the same run directory, or None while it is
    not computed): ``final`` True/False, the writer's samples, indices and ``telemetry``."""
    if loop_result is None:
        return None
    out = dict(loop_result)
    if final is None:
        out["final"] = False
        return out
    out.update(final=True, samples=final.get("samples", out.get("samples")),
               indices=final.get("indices") or {}, telemetry=final.get("telemetry"))
    return out


def telemetry_problem(result: Mapping[str, Any]) -> str | None:
    """Why the run's records are not all on disk, in one sentence; None when they are (or the
    result says nothing about telemetry, as results written before this field existed)."""
    tel = result.get("telemetry")
    if not isinstance(tel, Mapping) or tel.get("complete", True):
        return None
    parts = []
    errors = tel.get("write_errors") or []
    if errors:
        parts.append("write error " + "; ".join(str(e) for e in errors[:3]))
    if tel.get("records_dropped"):
        parts.append(f"{tel['records_dropped']} records dropped")
    if tel.get("records_lost"):
        parts.append(f"{tel['records_lost']} records lost (no free buffer in the cycle)")
    if tel.get("unwritten_records"):
        parts.append(f"{tel['unwritten_records']} records still waiting to be written")
    if not tel.get("written", True):
        parts.append("result.json not written yet")
    elif errors and not (tel.get("records_dropped") or tel.get("records_lost")):
        parts.append("every record was written after the disk recovered")
    return "telemetry incomplete: " + ", ".join(parts) if parts else "telemetry incomplete"


def cut_short_note(result: Mapping[str, Any] | None) -> str | None:
    """"cut short at t = 12.34 s (1234 samples saved)" for a run closed as interrupted, else None."""
    if not result or result.get("end_reason") != INTERRUPTED:
        return None
    t = result.get("cut_short_at_s")
    saved = result.get("samples", 0)
    if t is None:
        return f"cut short before its first saved record ({saved} samples saved)"
    return f"cut short at t = {float(t):.2f} s ({saved} samples saved)"
