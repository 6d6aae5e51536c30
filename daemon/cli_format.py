"""Human-readable text for scorbotctl: status tables, run lists, progress bars, results.

Pure functions of the plain data the daemon sends (``StatusSnapshot.to_dict()`` and friends), so
they are tested without a daemon.  Angles are shown in degrees (operators think in degrees);
``--json`` output elsewhere keeps the SI values.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from daemon.run_outcome import telemetry_problem

if TYPE_CHECKING:        # imported where used: numpy stays out of `scorbotctl estop` (bench/cli_startup.py)
    from controller.indices import QualityIndices


def _deg(values: Sequence[float | None] | None) -> str:
    if not values:
        return "-"
    return "  ".join("    nan" if v is None else f"{math.degrees(v):7.2f}" for v in values)


def _num(values: Sequence[float | None] | None, fmt: str = "{:8.4f}") -> str:
    if not values:
        return "-"
    return "  ".join("     nan" if v is None else fmt.format(v) for v in values)


def format_status(status: Mapping[str, Any]) -> str:
    """A few aligned lines: state, homing, pose, errors, output, activity, faults, loop timing."""
    homed = status.get("homed") or []
    lines = [
        f"state      {status.get('state', '?')}   (cycle {status.get('cycle', 0)}, t = {status.get('time_s', 0.0):.2f} s,"
        f" driver {status.get('driver') or '?'})",
        f"homed      {' '.join('yes' if h else 'no' for h in homed) or '-'}"
        + (f"   ({'; '.join(status['unhomed_why'])}: run scorbotctl home)" if status.get("unhomed_why") else ""),
        f"q   [deg]  {_deg(status.get('q'))}",
        f"e   [deg]  {_deg(status.get('e'))}",
        f"u   [-]    {_num(status.get('u'))}",
    ]
    run = status.get("run")
    if run:
        lines.append(f"activity   {run.get('trajectory')} with {run.get('controller')}: "
                     f"{100.0 * float(run.get('progress') or 0.0):.0f}%")
    last = status.get("last_result")
    if last:
        lines.append(f"last run   {last.get('trajectory')} with {last.get('controller')}: {last.get('end_reason')}"
                     f" ({last.get('samples', 0)} samples)")
    for f in status.get("faults") or []:
        joint = f", joint {f['joint']}" if f.get("joint") else ""
        lines.append(f"FAULT      {f.get('kind')}{joint} (category {f.get('category')}, t = {f.get('time_s', 0):.2f} s):"
                     f" {f.get('cause')}")
    tel = status.get("telemetry")
    if tel:
        lines.append(f"telemetry  {format_telemetry(tel)}")
    rt = status.get("realtime")
    if rt:
        lines.append(f"realtime   {format_realtime(rt)}")
    loop = status.get("loop") or {}
    if loop:
        lines.append(f"loop       lateness p50 {1e3 * loop.get('lateness_p50_s', 0.0):.3f} ms, "
                     f"p99 {1e3 * loop.get('lateness_p99_s', 0.0):.3f} ms, "
                     f"exec p99 {1e3 * loop.get('exec_p99_s', 0.0):.3f} ms, "
                     f"busy p99 {1e3 * loop.get('busy_p99_s', 0.0):.3f} ms, missed {loop.get('missed_deadlines', 0)}")
    return "\n".join(lines)


def format_realtime(rt: Mapping[str, Any]) -> str:
    """The loop process's real-time settings (the status's ``realtime``) in one line."""
    parts = [f"SCHED_FIFO {rt['priority']}" if rt.get("priority") else "default scheduler"]
    if rt.get("lock_memory"):
        parts.append("memory locked")
    if rt.get("cpu_affinity") is not None:
        parts.append("CPUs " + ",".join(str(c) for c in rt["cpu_affinity"]))
    slack = rt.get("timer_slack_ns")
    parts.append("kernel timer slack" if slack is None else f"timer slack {slack} ns")
    if rt.get("spin_wait_s"):
        parts.append(f"spin {1e6 * float(rt['spin_wait_s']):.0f} us")
    line = ", ".join(parts)
    refused = rt.get("not_granted") or []
    return line + (f"; NOT GRANTED: {'; '.join(refused)}" if refused else "")


def format_telemetry(tel: Mapping[str, Any]) -> str:
    """The writer's health (``TelemetryHealth.to_dict()``) in one line."""
    counts = f"{tel.get('records_waiting', 0)} records waiting, {tel.get('records_dropped', 0)} dropped"
    if tel.get("degraded"):
        return f"DEGRADED, retrying: {tel.get('error')}; {counts}"
    return f"ok ({counts})" if tel.get("records_dropped") else "ok"


def format_watch_line(status: Mapping[str, Any]) -> str:
    """One line per update for ``scorbotctl watch``."""
    run = status.get("run")
    activity = f" {run['trajectory']}/{run['controller']} {100.0 * float(run.get('progress') or 0):3.0f}%" if run else ""
    faults = status.get("faults") or []
    fault = f" FAULT {faults[-1].get('kind')}" if faults else ""
    return (f"{status.get('state', '?'):<9} cycle {status.get('cycle', 0):>8} q[deg] {_deg(status.get('q'))}"
            f"  e[deg] {_deg(status.get('e'))}{activity}{fault}")


def progress_bar(fraction: float, label: str = "", width: int = 30) -> str:
    """``label [#########.........]  30%`` (fraction clamped to [0, 1])."""
    f = min(1.0, max(0.0, float(fraction) if math.isfinite(fraction) else 0.0))
    filled = int(round(f * width))
    return f"{label} [{'#' * filled}{'.' * (width - filled)}] {100.0 * f:3.0f}%"


def format_runs(runs: Sequence[Mapping[str, Any]]) -> str:
    """One row per run directory (``RunSummary.to_dict()`` plus ``name``), oldest first.  A
    homing's record (trajectory "homing") is labelled as such: it is where each switch was found,
    kept to diagnose homing, not a tracking run."""
    if not runs:
        return "no runs recorded yet"
    rows = [f"{'run':<44} {'kind':<8} {'trajectory':<12} {'ctrl':<5} {'end':<16} {'samples':>8}"]
    for r in runs:
        samples = r.get("samples")
        homing = r.get("trajectory") == "homing"
        rows.append(f"{str(r.get('name')):<44} {'homing' if homing else 'tracking':<8} "
                    f"{'-' if homing else str(r.get('trajectory')):<12} {'-' if homing else str(r.get('controller')):<5} "
                    f"{str(r.get('end_reason') or 'unfinished'):<16} {'-' if samples is None else samples:>8}"
                    + (f"  {r['note']}" if r.get("note") else ""))
    return "\n".join(rows)


def format_prune(data: Mapping[str, Any]) -> str:
    """What ``scorbotctl runs --prune`` removed and kept."""
    removed = list(data.get("removed") or [])
    text = f"removed {len(removed)} run(s), kept {data.get('kept', 0)} (the newest {data.get('keep')})"
    return text + "".join(f"\n  removed {name}" for name in removed)


#: What "ours" is in the comparison with Table 1, by driver: the loopback driver is a simulation.
_MEASURED_BY = {"loopback": "a simulation (the loopback driver's plant model, in real time)",
                "scorbot-serial": "a measurement on this arm (serial box)",
                "daq-can": "a measurement on this arm (CAN DAQ)"}


def ours_from(driver: str | None = None, *, offline: bool = False, realism: bool = False) -> str:
    """Where the "ours" column of a comparison comes from, in words (see format_comparison)."""
    if offline:
        text = "an offline simulation on the simulated clock (no daemon)"
    else:
        text = _MEASURED_BY.get(str(driver), "this run")
    return text + (", with realism (noise, estimated velocity, delay, wrong model)" if realism else "")


def format_result(result: Mapping[str, Any], driver: str | None = None,
                  settings_changed: Mapping[str, Any] | None = None) -> str:
    """How a run ended and, if it tracked, the 12 indices beside the article's Table 1
    (``driver``: the daemon's, to say whether "ours" is a simulation or a measurement;
    ``settings_changed``: the controller's settings that are not the article's)."""
    head = (f"run {result.get('trajectory')} with {result.get('controller')}: {result.get('end_reason')} "
            f"({result.get('samples', 0)} samples)")
    if result.get("run_dir"):
        head += f"\nrun directory {result['run_dir']}"
    problem = telemetry_problem(result)
    if problem:
        head += f"\n{problem}"
    indices = result.get("indices")
    if not indices:
        return head + "\n(no trajectory samples: no quality indices)"
    from controller.indices import QualityIndices, format_comparison

    return head + "\n" + format_comparison(QualityIndices.from_dict(indices), str(result.get("controller")),
                                            ours_from=ours_from(driver), settings_changed=settings_changed)


def metrics_json(indices: "QualityIndices") -> dict[str, list[float]]:
    """The ``metrics`` object of ``scorbotctl simulate --json``."""
    return {name: [float(v) for v in values] for name, values in indices.as_dict().items()}


def format_commission(report: dict[str, Any]) -> str:
    """The commissioning report as a table: one row per joint and pulse sign."""
    lines = [f"{'joint':>5} {'sign':>4} {'counts':>8} {'direction':>9} {'rad/s per u':>12} "
             f"{'switch':>6}  plausible"]
    for r in report.get("joints", []):
        inferred = r.get("inferred_direction")
        rate = r.get("rate_rad_s_per_u")
        for sign in ("+", "-"):
            counts = (r.get("counts") or {}).get(sign)
            shown = "-" if counts is None else f"{counts:+d}"
            first = sign == "+"
            lines.append(f"{r['joint'] if first else '':>5} {sign:>4} {shown:>8} "
                         f"{(f'{inferred:+d}' if inferred is not None else '?') if first else '':>9} "
                         f"{(f'{rate:+.3g}' if rate else '-') if first else '':>12} "
                         f"{('closed' if r.get('switch_seen') else 'open') if first else '':>6}  "
                         f"{('yes' if r.get('plausible') else 'NO ' + (r.get('reason') or 'not measured')) if first else ''}")
    lines.append(f"configured motor_direction {report.get('configured_direction')}, inferred "
                 f"{report.get('inferred_direction')}: {report.get('end')}")
    return "\n".join(lines)
