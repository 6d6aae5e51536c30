"""The ``--report`` figures and numbers: the article's Figs. 8-11 per controller and Figs. 15-16
(our indices beside Table 1), plus the indices as CSV, JSON and Markdown.

Input is any mapping controller name ("pd", "mnn", "dhp") -> run object with

- ``.data``: ``dict[str, numpy.ndarray]`` in the telemetry layout of docs/architecture.md (first axis
  = cycle; fields ``t_s``, ``phase``, ``q``, ``q_d``, ``e``, ``e2``, and where present ``u_ctrl`` or
  ``u``, ``U_A``, ``U_PD``, ``U_S``, ``U_D``, ``weights``, ``load``);
- ``.indices``: :class:`controller.indices.QualityIndices` over the trajectory phase.

Figs. 15-16 and the tables can instead show several seeds per controller
(:class:`~daemon.report_tables.IndexSummary`: median bars, min-max error bars).  Every title says
how the runs were made (:class:`ReportContext`: nominal or realism, seed(s), plant).

Only the records with ``phase == 2`` (the trajectory) are plotted, against trajectory time (zero
at the first such record).  matplotlib is imported inside the functions (``daemon`` must stay
importable without the plot extra) and drawn on the Agg canvas directly, so no global pyplot
state or display is involved.  Legends sit outside the axes (constrained layout), 200 dpi.
"""
from __future__ import annotations

import dataclasses
import math
import os
import pickle
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from controller import kinematics
from controller.arm import Geometry
from controller.indices import INDEX_UNITS, TABLE1, QualityIndices, settings_note
from daemon.report_tables import (IndexSummary, index_rows, ordered, summaries_of, write_indices_csv,
                                  write_indices_json, write_indices_markdown)

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: The telemetry phase code of the trajectory (docs/architecture.md).
PHASE_TRAJECTORY = 2
#: Fig. 8a shows the performed path of the first motion cycle only, and marks C at its end [s].
FIRST_CYCLE_S = 15.0
#: Fields a run needs for any figure.
REQUIRED_FIELDS = ("t_s", "phase", "q", "q_d", "e", "e2")
#: The control-signal rows of Fig. 9: (telemetry field, what it is).
CONTROL_PARTS = (("U_A", "actor / network part"), ("U_PD", "PD part"), ("U_S", "supervisory part"),
                 ("U_D", "additional signal"))
PART_COLOURS = {"u": "k", "U_A": "tab:purple", "U_PD": "tab:orange", "U_S": "tab:brown", "U_D": "tab:olive"}
PLOT_EXTRA_HINT = "install the plot extra: pip install 'scorbot-dhp[plot]'"
JOINT_COLOURS = ("tab:red", "tab:green", "tab:blue")  # the article's joint 1, 2, 3 colours
CONTROLLER_COLOURS = {"pd": "tab:orange", "mnn": "tab:purple", "dhp": "tab:cyan"}
DPI = 200
LEGEND_PT = 8
#: The u scale: +-1 is about +-10 V at the DAC (docs/architecture.md, "Units").
U_UNIT = "u [-] (1 = 10 V)"
#: Window of the running mean drawn over e2 [s]: differenced encoder counts are quantised to
#: one count per period (about 0.03 rad/s here), which hides the error's course under its steps.
E2_MEAN_WINDOW_S = 0.1
#: The 3-D panel of Fig. 8a is drawn to scale unless an axis would be thinner than this fraction
#: of the longest one; then that axis is stretched to it and the title says by how much.
MIN_BOX_FRACTION = 0.25
_INDEX_TITLES = {"e_max": "maximum joint error e_max", "e_rmse": "RMSE of the joint error",
                 "s_max": "maximum filtered error s_max", "s_rmse": "RMSE of the filtered error"}
_JOINT_LABELS = ("joint 1", "joint 2", "joint 3")

__all__ = ["ReportContext", "RunData", "write_report", "index_rows", "write_indices_csv", "write_indices_json", "running_mean",
           "trajectory_records", "IndexSummary"]


class RunData(Protocol):
    """What :func:`write_report` reads from each run (a ScenarioResult or a loaded run)."""

    data: Mapping[str, np.ndarray]
    indices: QualityIndices


@dataclass(frozen=True)
class ReportContext:
    """How a report's runs were made, for its titles.

    Attributes:
        realism: True for ``--realism``, False for nominal, None when not known (an old run).
        seeds: the seeds of Figs. 15-16 (Figs. 8-11 show the first one).
        plant: the plant variant's name (None: the nominal plant).
        settings_changed: the controllers' settings that are not the article's
            (``controller.factory.differences_from_shipped``); every title then says so, and the
            indices and the manifest list them.
    """

    realism: bool | None = None
    seeds: tuple[int, ...] = ()
    plant: str | None = None
    settings_changed: Mapping[str, Any] = field(default_factory=dict)

    def describe(self, *, all_seeds: bool = False) -> str:
        """``"realism, plant heavy, seed 0"``; with ``all_seeds`` the seeds of the whole report."""
        parts = [] if self.realism is None else ["realism" if self.realism else "nominal"]
        if self.plant:
            parts.append(f"plant {self.plant}")
        if self.seeds:
            parts.append(seed_text(self.seeds) if all_seeds else f"seed {self.seeds[0]}")
        if self.settings_changed:
            parts.append("not the article's settings")
        return ", ".join(parts)


def seed_text(seeds: Sequence[int]) -> str:
    """``seed 3``, ``seeds 0-9`` (a run of consecutive seeds) or ``seeds 1, 4, 7``."""
    s = list(seeds)
    if len(s) == 1:
        return f"seed {s[0]}"
    if s == list(range(s[0], s[0] + len(s))):
        return f"seeds {s[0]}-{s[-1]}"
    return "seeds " + ", ".join(str(v) for v in s)


def write_report(out_dir: Path, runs: Mapping[str, RunData], *, geometry: Geometry, title: str = "",
                 context: ReportContext = ReportContext(),
                 seed_indices: Mapping[str, IndexSummary] | None = None,
                 workers: int | None = None) -> list[Path]:
    """Write the PNG figures and the indices (CSV, JSON, Markdown) into ``out_dir`` (created).

    Per controller, in the order pd, mnn, dhp: ``<name>-fig08a-path.png``,
    ``<name>-fig08b-operational-errors.png``, ``<name>-fig09-control.png``,
    ``<name>-fig10-errors.png`` and, for runs with network weights, ``<name>-fig11-weights.png``;
    then ``fig15-joint-errors.png``,
    ``fig16-filtered-errors.png``, ``indices.csv``, ``indices.json`` and ``indices.md``.
    ``seed_indices`` (controller -> indices of every seed) replaces the runs' own indices in
    Figs. 15-16 and the tables.  Files of the same names in ``out_dir`` are replaced: give each
    report its own folder (:func:`daemon.report_index.claim_report_dir`).  Returns the paths
    written, in that order.

    ``workers``: processes that draw the figures (None: one per usable CPU, at most
    :data:`MAX_FIGURE_WORKERS`; 1: this process alone).  Drawing is matplotlib's text layout, a
    few seconds a figure, and the figures are independent: on 2 CPUs two workers halve a report
    of 16 figures.  The PNG files are the same bytes either way (tests/test_report.py).

    Raises:
        ImportError: matplotlib is missing (with the install hint).
        ValueError: no runs, a run lacks a required field, has fields of inconsistent length, or
            has no trajectory-phase records (before any file is written).
    """
    if not runs:
        raise ValueError("write_report needs at least one run")
    matplotlib_classes()        # the install hint now, before any work
    out_dir = Path(out_dir)
    summaries = summaries_of(seed_indices if seed_indices is not None else {n: r.indices for n, r in runs.items()})
    jobs = _figure_jobs(runs, summaries, geometry=geometry, title=title, context=context)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = _draw_all(out_dir, jobs, workers)
    table_title = _label(title, "quality indices", context.describe(all_seeds=True))
    written.append(write_indices_csv(out_dir / "indices.csv", summaries))
    written.append(write_indices_json(out_dir / "indices.json", summaries, title=title,
                                      settings_changed=context.settings_changed))
    notes = (settings_note(context.settings_changed),) if context.settings_changed else ()
    written.append(write_indices_markdown(out_dir / "indices.md", summaries, title=table_title, notes=notes))
    return written


#: At most this many processes draw one report's figures.
MAX_FIGURE_WORKERS = 4
#: The folder that holds the ``daemon`` package (the helpers import it from there).
_PROJECT_ROOT = str(Path(__file__).resolve().parents[1])

#: One figure to draw: (file name, the function that builds it, its arguments after the Figure class).
FigureJob = tuple[str, Callable[..., "Figure"], tuple[Any, ...]]


def _figure_jobs(runs: Mapping[str, RunData], summaries: Mapping[str, IndexSummary], *, geometry: Geometry,
                 title: str, context: ReportContext) -> list[FigureJob]:
    """Every figure of the report, in the order of the files (each run validated here);
    ``summaries``: the indices of Figs. 15-16."""
    jobs: list[FigureJob] = []
    for name in ordered(list(runs)):
        rec = trajectory_records(name, runs[name].data)
        # Figs. 8-11 show one controller: its own settings and the loop's mark them, not another's.
        mine = {k: v for k, v in context.settings_changed.items() if k.split(".", 1)[0] in (name, "loop")}
        label = _label(title, name.upper(), dataclasses.replace(context, settings_changed=mine).describe())
        jobs += [(f"{name}-fig08a-path.png", _fig_path, (rec, geometry, label)),
                 (f"{name}-fig08b-operational-errors.png", _fig_operational_errors, (rec, geometry, label)),
                 (f"{name}-fig09-control.png", _fig_control, (rec, label)),
                 (f"{name}-fig10-errors.png", _fig_errors, (rec, label))]
        weights = rec.get("weights")
        if weights is not None and weights.ndim == 2 and weights.shape[1] > 0:
            jobs.append((f"{name}-fig11-weights.png", _fig_weights, (rec, name, label)))
    all_context = context.describe(all_seeds=True)
    spread = any(len(s.seeds) > 1 for s in summaries.values())
    how = " (bars: median over the seeds, whiskers: min-max)" if spread else ""
    jobs += [("fig15-joint-errors.png", _fig_indices,
              (summaries, ("e_max", "e_rmse"), _label(title, "joint errors (Fig. 15)" + how, all_context))),
             ("fig16-filtered-errors.png", _fig_indices,
              (summaries, ("s_max", "s_rmse"), _label(title, "filtered errors (Fig. 16)" + how, all_context)))]
    return jobs


def _draw_all(out_dir: Path, jobs: list[FigureJob], workers: int | None) -> list[Path]:
    n = min(len(jobs), MAX_FIGURE_WORKERS, usable_cpus()) if workers is None else max(1, int(workers))
    n = min(n, len(jobs))
    if n <= 1:
        return [draw_figure(out_dir, *job) for job in jobs]
    where = out_dir.resolve()       # the helpers run in the project's folder
    # Round robin: job i goes to share i % n; share 0 is drawn here, the others by helper
    # processes (daemon/report_worker.py) started first, so all draw at once.
    shares = [jobs[k::n] for k in range(n)]
    helpers = []
    try:
        for share in shares[1:]:
            proc = subprocess.Popen([sys.executable, "-m", "daemon.report_worker"], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, cwd=_PROJECT_ROOT)
            helpers.append(proc)
            # The share goes in whole before the next helper starts; its answer is read below.
            assert proc.stdin is not None
            proc.stdin.write(pickle.dumps((where, share)))
            proc.stdin.close()
        drawn = [[draw_figure(out_dir, *job) for job in shares[0]]]
        for proc in helpers:
            assert proc.stdout is not None
            answer = proc.stdout.read()
            code = proc.wait()
            if code != 0 or not answer:
                raise RuntimeError(f"a figure-drawing helper process failed (exit code {code}); "
                                   "run with workers=1 to see the error in this process")
            kind, value = pickle.loads(answer)
            if kind == "error":
                raise value
            drawn.append(value)
    finally:
        for proc in helpers:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return [out_dir / name for name, _, _ in jobs]


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity, e.g. a container's or a unit's
    CPUAffinity=), else the machine's count."""
    getter = getattr(os, "sched_getaffinity", None)
    return len(getter(0)) if getter is not None else (os.cpu_count() or 1)


def draw_figure(out_dir: Path, name: str, build: Callable[..., "Figure"], args: tuple[Any, ...]) -> Path:
    """Build one figure with ``build(Figure, *args)`` and save it as ``out_dir/name`` (PNG, :data:`DPI`)."""
    figure_cls, canvas_cls = matplotlib_classes()
    fig = build(figure_cls, *args)
    canvas_cls(fig)
    path = Path(out_dir) / name
    fig.savefig(path, dpi=DPI)
    return path


def _label(title: str, what: str, context: str) -> str:
    head = f"{title}: {what}" if title else what
    return f"{head} [{context}]" if context else head


# ------------------------------------------------------------------------------ data

def trajectory_records(name: str, data: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The records with ``phase == 2``, every per-cycle field, plus ``time`` (trajectory time [s]).

    Raises:
        ValueError: naming the run and what is wrong with its data.
    """
    missing = [f for f in REQUIRED_FIELDS if f not in data]
    if missing:
        raise ValueError(f"run {name!r}: telemetry lacks the field(s) {', '.join(missing)}")
    arrays = {k: np.asarray(v) for k, v in data.items()}
    n = arrays["t_s"].shape[0]
    bad = sorted(k for k, v in arrays.items() if v.ndim == 0 or v.shape[0] != n)
    if bad:
        raise ValueError(f"run {name!r}: field(s) {', '.join(bad)} do not have one row per cycle ({n})")
    mask = arrays["phase"] == PHASE_TRAJECTORY
    if not mask.any():
        raise ValueError(f"run {name!r}: no records with phase == {PHASE_TRAJECTORY} (the trajectory)")
    rec = {k: v[mask] for k, v in arrays.items()}
    rec["time"] = rec["t_s"] - rec["t_s"][0]
    return rec


def _load_spans(rec: Mapping[str, np.ndarray]) -> list[tuple[float, float]]:
    """(start, end) trajectory times of the intervals with the load carried."""
    load = rec.get("load")
    if load is None:
        return []
    flags = np.asarray(load, dtype=bool).astype(np.int8)
    edges = np.diff(np.concatenate([[0], flags, [0]]))
    t = rec["time"]
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, ends)]


def running_mean(values: np.ndarray, window: int) -> np.ndarray:
    """Centred running mean over ``window`` samples along axis 0 (shorter windows at the ends)."""
    v = np.asarray(values, dtype=float)
    if window <= 1 or v.shape[0] < 2:
        return v.copy()
    kernel = np.ones(window)
    counts = np.convolve(np.ones(v.shape[0]), kernel, mode="same")
    if v.ndim == 1:
        return np.convolve(v, kernel, mode="same") / counts
    return np.stack([np.convolve(v[:, j], kernel, mode="same") / counts for j in range(v.shape[1])], axis=1)


# ------------------------------------------------------------------------------ figures

def matplotlib_classes() -> tuple[type, type]:
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise ImportError(f"the report figures need matplotlib: {PLOT_EXTRA_HINT}") from exc
    return Figure, FigureCanvasAgg


def _new_figure(figure_cls: type, size: tuple[float, float], title: str) -> "Figure":
    fig = figure_cls(figsize=size, layout="constrained")
    fig.suptitle(title, fontsize=10)
    return fig


def _shade_load(ax: "Axes", rec: Mapping[str, np.ndarray]) -> None:
    for k, (a, b) in enumerate(_load_spans(rec)):
        ax.axvspan(a, b, color="0.88", zorder=0, label="load carried" if k == 0 else None)


def figure_legend(fig: "Figure", *, ncols: int = 6, loc: str = "outside lower center", **kw: Any) -> None:
    """One legend for the whole figure, outside the axes (never over the data): every labelled
    line of every panel, each label once."""
    seen: dict[str, Any] = {}
    for ax in fig.axes:
        for handle, text in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(text, handle)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc=loc, ncols=min(ncols, len(seen)), fontsize=LEGEND_PT,
                   frameon=False, **kw)


def _time_axes(ax: "Axes", rec: Mapping[str, np.ndarray], title: str, ylabel: str, *, xlabel: bool) -> None:
    _shade_load(ax, rec)
    ax.set_title(title, fontsize=9)
    ax.set_ylabel(ylabel, fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, lw=0.3)
    ax.set_xlim(float(rec["time"][0]), float(rec["time"][-1]))
    if xlabel:
        ax.set_xlabel("trajectory time t [s]", fontsize=8)


def _fig_path(figure_cls: type, rec: Mapping[str, np.ndarray], geometry: Geometry, label: str) -> "Figure":
    """Fig. 8a: the 3-D path (to scale, or the stretch named), its three projections, and two
    magnified views around the largest deviation of the first cycle."""
    desired = kinematics.forward(geometry, rec["q_d"])
    performed = kinematics.forward(geometry, rec["q"])
    first = rec["time"] <= FIRST_CYCLE_S + 1e-9
    mark = int(np.argmin(np.abs(rec["time"] - FIRST_CYCLE_S)))
    dev = np.linalg.norm(performed[first] - desired[first], axis=1)
    worst = int(np.argmax(dev))
    fig = _new_figure(figure_cls, (13, 8.5), f"{label}: path of point C, desired and performed in the first "
                                             f"cycle (Fig. 8a)")
    fig.get_layout_engine().set(wspace=0.06)     # the 3-D panel's z label needs the room
    ax3 = fig.add_subplot(2, 3, 1, projection="3d")
    ax3.plot(*desired.T, color="tab:blue", lw=1.2, label="desired")
    ax3.plot(*performed[first].T, color="tab:red", lw=0.9, ls="--", label="performed (first cycle)")
    ax3.scatter(*desired[0], marker="^", color="k", s=30, label="S (start)")
    ax3.scatter(*performed[mark], marker="x", color="tab:red", s=40, label=f"C at t = {rec['time'][mark]:.1f} s")
    spans = np.ptp(np.concatenate([desired, performed[first]]), axis=0)
    box = np.maximum(spans, MIN_BOX_FRACTION * spans.max()) if spans.max() > 0 else np.ones(3)
    ax3.set_box_aspect(tuple(box), zoom=0.78)   # room for the z label inside the panel
    stretched = [f"{'xyz'[i]} x{box[i] / spans[i]:.0f}" for i in range(3) if spans[i] > 0 and box[i] > 1.05 * spans[i]]
    ax3.set_title("3-D, " + (f"stretched: {', '.join(stretched)}" if stretched else "to scale"), fontsize=9)
    for axis, name, pad in ((ax3.xaxis, "x", 6), (ax3.yaxis, "y", 6), (ax3.zaxis, "z", 2)):
        axis.set_label_text(f"{name} [m]", fontsize=8)
        axis.labelpad = pad
    ax3.tick_params(labelsize=6, pad=1)
    ax3.zaxis.set_major_locator(_max_n_locator(4))
    for pos, (i, k) in zip((2, 4, 5), ((0, 1), (0, 2), (1, 2))):
        ax = fig.add_subplot(2, 3, pos)
        ax.plot(desired[:, i], desired[:, k], color="tab:blue", lw=1.2)
        ax.plot(performed[first, i], performed[first, k], color="tab:red", lw=0.9, ls="--")
        ax.plot(desired[0, i], desired[0, k], "k^")
        ax.plot(performed[mark, i], performed[mark, k], "x", color="tab:red")
        ax.set_xlabel("xyz"[i] + " [m]", fontsize=8)
        ax.set_ylabel("xyz"[k] + " [m]", fontsize=8)
        ax.set_title(f"{'xyz'[i]}-{'xyz'[k]} plane, to scale", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3)
    for pos, (i, k) in zip((3, 6), ((0, 1), (0, 2))):
        _magnified(fig.add_subplot(2, 3, pos), desired, performed, first, worst, dev[worst], i, k)
    figure_legend(fig, ncols=4)
    return fig


def _max_n_locator(n: int) -> Any:
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(n)


def _magnified(ax: "Axes", desired: np.ndarray, performed: np.ndarray, first: np.ndarray, worst: int,
               deviation_m: float, i: int, k: int) -> None:
    """A window of a few deviations around the worst point, in millimetres from it."""
    centre = desired[worst]
    half_mm = max(4.0 * deviation_m * 1000.0, 0.5)
    d_mm = 1000.0 * (desired - centre)
    p_mm = 1000.0 * (performed[first] - centre)
    ax.plot(d_mm[:, i], d_mm[:, k], color="tab:blue", lw=1.4)
    ax.plot(p_mm[:, i], p_mm[:, k], color="tab:red", lw=1.0, ls="--")
    ax.plot(p_mm[worst, i], p_mm[worst, k], "o", mfc="none", color="tab:red")
    ax.set_xlim(-half_mm, half_mm)
    ax.set_ylim(-half_mm, half_mm)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{'xyz'[i]} - {1000 * centre[i]:.1f} mm [mm]", fontsize=8)
    ax.set_ylabel(f"{'xyz'[k]} - {1000 * centre[k]:.1f} mm [mm]", fontsize=8)
    ax.set_title(f"magnified {'xyz'[i]}-{'xyz'[k]}: largest deviation {1000 * deviation_m:.2f} mm (o)", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.grid(True, lw=0.3)


def _fig_operational_errors(figure_cls: type, rec: Mapping[str, np.ndarray], geometry: Geometry,
                            label: str) -> "Figure":
    err_mm = 1000.0 * (kinematics.forward(geometry, rec["q"]) - kinematics.forward(geometry, rec["q_d"]))
    fig = _new_figure(figure_cls, (11, 4.5), f"{label}: errors of point C in the operational space (Fig. 8b)")
    ax = fig.add_subplot(1, 1, 1)
    for j, name in enumerate(("e_x", "e_y", "e_z")):
        ax.plot(rec["time"], err_mm[:, j], color=JOINT_COLOURS[j], lw=1.0, label=name)
    _time_axes(ax, rec, "FK(q) - FK(q_d)", "error of C [mm]", xlabel=True)
    figure_legend(fig)
    return fig


def _fig_control(figure_cls: type, rec: Mapping[str, np.ndarray], label: str) -> "Figure":
    """Fig. 9: one column per joint (each on its own scale), the overall signal then its parts."""
    total = "u_ctrl" if "u_ctrl" in rec else "u" if "u" in rec else None
    rows = ([(total, "overall control signal", "u")] if total else []) + \
        [(f, what, f) for f, what in CONTROL_PARTS if f in rec]
    if not rows:
        raise ValueError(f"{label}: telemetry has no control signal (u_ctrl, u or its parts) to plot")
    fig = _new_figure(figure_cls, (13, 1.9 * len(rows) + 1.2), f"{label}: control signal and its parts (Fig. 9); "
                      f"{U_UNIT}, each joint on its own scale")
    first = None
    for r, (field, what, key) in enumerate(rows):
        for j in range(3):
            ax = fig.add_subplot(len(rows), 3, 3 * r + j + 1, sharex=first)
            first = first or ax
            name = "u" if key == "u" else key
            ax.plot(rec["time"], rec[field][:, j], color=PART_COLOURS[key], lw=0.9,
                    label=f"{name}: {what}" if j == 0 else None)
            _time_axes(ax, rec, f"joint {j + 1}: {name}" if r == 0 else name, f"{name}_{j + 1} [-]",
                       xlabel=r == len(rows) - 1)
    figure_legend(fig)
    return fig


def _fig_errors(figure_cls: type, rec: Mapping[str, np.ndarray], label: str) -> "Figure":
    """Fig. 10: e and e2 per joint; e2 raw (light) with its running mean (dark), y limits from
    the 0.5-99.5 percentiles so that single quantisation spikes do not flatten the rest."""
    fig = _new_figure(figure_cls, (13, 6), f"{label}: tracking errors (Fig. 10)")
    period = float(np.median(np.diff(rec["time"]))) if rec["time"].shape[0] > 1 else 0.01
    window = max(1, int(round(E2_MEAN_WINDOW_S / period))) if period > 0 else 1
    e2_mean = running_mean(rec["e2"], window)
    for j in range(3):
        ax = fig.add_subplot(2, 3, j + 1)
        ax.plot(rec["time"], rec["e"][:, j], color=JOINT_COLOURS[j], lw=1.0, label="e = q - q_d" if j == 0 else None)
        _time_axes(ax, rec, f"joint {j + 1}: angle error", f"e_{j + 1} [rad]", xlabel=False)
        ax2 = fig.add_subplot(2, 3, j + 4, sharex=ax)
        ax2.plot(rec["time"], rec["e2"][:, j], color=JOINT_COLOURS[j], lw=0.5, alpha=0.35,
                 label="e2 = q' - q'_d, per sample" if j == 0 else None)
        ax2.plot(rec["time"], e2_mean[:, j], color=JOINT_COLOURS[j], lw=1.1,
                 label=f"e2, {window}-sample ({E2_MEAN_WINDOW_S:g} s) running mean" if j == 0 else None)
        lo, hi = np.percentile(rec["e2"][:, j], (0.5, 99.5))
        pad = 0.1 * (hi - lo) if hi > lo else 1e-6
        ax2.set_ylim(lo - pad, hi + pad)
        _time_axes(ax2, rec, f"joint {j + 1}: velocity error", f"e2_{j + 1} [rad/s]", xlabel=True)
    figure_legend(fig, ncols=4)
    return fig


def _weight_groups(name: str, m: int) -> tuple[list[tuple[str, np.ndarray]], int, int]:
    """(panel title, column indices) per panel, rows, columns.  DHP: 3 actor then 3 critic vectors
    of equal length (actor left, critic right, as in Fig. 11).  MNN: W is (n_hidden + 1) x 3 row-
    major, one panel per output (joint).  Anything else: one panel."""
    if name == "dhp" and m % 6 == 0:
        n = m // 6
        groups = []
        for joint in range(3):
            for kind, g in (("actor", joint), ("critic", joint + 3)):
                groups.append((f"{kind} joint {joint + 1}: W_{'A' if kind == 'actor' else 'C'}{joint + 1}",
                               np.arange(g * n, (g + 1) * n)))
        return groups, 3, 2
    if name == "mnn" and m % 3 == 0:
        return [(f"output layer W, joint {j + 1} ({m // 3} weights)", np.arange(j, m, 3)) for j in range(3)], 3, 1
    return [(f"output weights ({m})", np.arange(m))], 1, 1


def _fig_weights(figure_cls: type, rec: Mapping[str, np.ndarray], name: str, label: str) -> "Figure":
    """Fig. 11: the output weights, a panel per net; within a panel each weight has its own colour
    and line style (the 20 colours of tab20 cycled with 3 styles: 60 distinct lines)."""
    w = np.asarray(rec["weights"], dtype=float)
    groups, rows, cols = _weight_groups(name, w.shape[1])
    fig = _new_figure(figure_cls, (13, 2.5 * rows + 1.2), f"{label}: network output weights (Fig. 11)")
    styles = ("-", "--", ":")
    most = max(len(idx) for _, idx in groups)
    for pos, (title, idx) in enumerate(groups):
        ax = fig.add_subplot(rows, cols, pos + 1)
        for k, col in enumerate(idx):
            colour = _tab20(k)
            ax.plot(rec["time"], w[:, col], color=colour, ls=styles[(k // 20) % 3], lw=0.9,
                    label=f"weight {k + 1}" if pos == 0 else None)
        _time_axes(ax, rec, title, "output weight [-]", xlabel=pos >= len(groups) - cols)
    figure_legend(fig, ncols=1 if most <= 12 else 2, loc="outside right center", title="in every panel",
                   title_fontsize=LEGEND_PT - 1)
    return fig


def _tab20(k: int) -> Any:
    from matplotlib import colormaps

    return colormaps["tab20"](k % 20)


def _fig_indices(figure_cls: type, summaries: Mapping[str, IndexSummary], names: Sequence[str],
                 title: str) -> "Figure":
    """Grouped bars per joint: each controller's median (solid, whiskers min-max over the seeds)
    beside its Table 1 value (hatched); every bar carries its value."""
    series: list[tuple[str, np.ndarray, np.ndarray | None, str, str]] = []
    for ctrl, s in summaries.items():
        stack = s.stack()
        series.append((f"{ctrl.upper()} ours" + (f" ({len(s.seeds)} seeds)" if len(s.seeds) > 1 else ""),
                       np.median(stack, axis=0), stack if len(s.seeds) > 1 else None, ctrl, ""))
        if ctrl in TABLE1:
            series.append((f"{ctrl.upper()} Table 1", TABLE1[ctrl].values(), None, ctrl, "///"))
    fig = _new_figure(figure_cls, (13, 5.5), title)
    width = 0.84 / len(series)
    row_of = {"e_max": 0, "e_rmse": 1, "s_max": 2, "s_rmse": 3}
    for i, index in enumerate(names):
        ax = fig.add_subplot(1, len(names), i + 1)
        r = row_of[index]
        values = []
        for k, (lab, med, stack, ctrl, hatch) in enumerate(series):
            x = np.arange(3) + (k - (len(series) - 1) / 2) * width
            heights = med[r]
            err = None
            if stack is not None:
                err = np.vstack([heights - stack[:, r, :].min(axis=0), stack[:, r, :].max(axis=0) - heights])
            bars = ax.bar(x, heights, width, yerr=err, capsize=2, error_kw={"lw": 0.8}, label=lab,
                          color=CONTROLLER_COLOURS.get(ctrl, "0.5"), hatch=hatch, edgecolor="k", lw=0.4,
                          alpha=0.55 if hatch else 1.0)
            tops = heights if err is None else heights + err[1]
            for bar, v, top in zip(bars, heights, tops):
                ax.annotate(f"{v:.3g}", (bar.get_x() + bar.get_width() / 2, top), xytext=(0, 2),
                            textcoords="offset points", ha="center", va="bottom", rotation=90, fontsize=6)
            values += [float(v) for v in heights if v > 0 and math.isfinite(v)]
        ax.set_xticks(range(3), list(_JOINT_LABELS))
        ax.set_title(f"({'ab'[i]}) {_INDEX_TITLES[index]}", fontsize=9)
        ax.set_ylabel(f"{index} [{INDEX_UNITS[index]}]", fontsize=8)
        ax.tick_params(labelsize=7)
        if values and max(values) / min(values) > 50:  # DHP beside PD spans two decades
            ax.set_yscale("log")
            ax.set_ylim(min(values) / 2, max(values) * 6)   # room for the rotated values above the bars
        elif values:
            ax.set_ylim(0, max(values) * 1.35)
        ax.grid(True, axis="y", lw=0.3)
    figure_legend(fig)
    return fig
