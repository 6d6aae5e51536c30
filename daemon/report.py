"""The ``--report`` figures and numbers: the article's Figs. 8-11 per controller and Figs. 15-16
(our indices beside Table 1), plus the indices as CSV and JSON.

Input is any mapping controller name ("pd", "mnn", "dhp") -> run object with

- ``.data``: ``dict[str, numpy.ndarray]`` in the telemetry layout of docs/architecture.md (first axis
  = cycle; fields ``t_s``, ``phase``, ``q``, ``q_d``, ``e``, ``e2``, and where present ``u_ctrl`` or
  ``u``, ``U_A``, ``U_PD``, ``U_S``, ``U_D``, ``weights``, ``load``);
- ``.indices``: :class:`controller.indices.QualityIndices` over the trajectory phase.

Only the records with ``phase == 2`` (the trajectory) are plotted, against trajectory time (zero
at the first such record).  matplotlib is imported inside the functions (``daemon`` must stay
importable without the plot extra) and drawn on the Agg canvas directly, so no global pyplot
state or display is involved.
"""
from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from controller import kinematics
from controller.arm import Geometry
from controller.indices import INDEX_NAMES, INDEX_UNITS, TABLE1, QualityIndices

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: The telemetry phase code of the trajectory (docs/architecture.md).
PHASE_TRAJECTORY = 2
#: Fig. 8a shows the performed path of the first motion cycle only, and marks C at its end [s].
FIRST_CYCLE_S = 15.0
#: Fields a run needs for any figure.
REQUIRED_FIELDS = ("t_s", "phase", "q", "q_d", "e", "e2")
#: The control-signal panels of Fig. 9: (telemetry field, panel title).
CONTROL_PARTS = (("U_A", "actor / network part U_A"), ("U_PD", "PD part U_PD"), ("U_S", "supervisory part U_S"),
                 ("U_D", "additional signal U_D"))
PLOT_EXTRA_HINT = "install the plot extra: pip install 'scorbot-dhp[plot]'"
JOINT_COLOURS = ("tab:red", "tab:green", "tab:blue")  # the article's joint 1, 2, 3 colours
CONTROLLER_ORDER = ("pd", "mnn", "dhp")
_INDEX_TITLES = {"e_max": "maximum joint error e_max", "e_rmse": "RMSE of the joint error",
                 "s_max": "maximum filtered error s_max", "s_rmse": "RMSE of the filtered error"}


class RunData(Protocol):
    """What :func:`write_report` reads from each run (a ScenarioResult or a loaded run)."""

    data: Mapping[str, np.ndarray]
    indices: QualityIndices


def write_report(out_dir: Path, runs: Mapping[str, RunData], *, geometry: Geometry,
                 title: str = "") -> list[Path]:
    """Write the PNG figures, ``indices.csv`` and ``indices.json`` into ``out_dir`` (created).

    Per run ``<name>-fig08a-path.png``, ``<name>-fig08b-operational-errors.png``,
    ``<name>-fig09-control.png``, ``<name>-fig10-errors.png`` and, for runs that record weights,
    ``<name>-fig11-weights.png``; for all runs together ``fig15-joint-errors.png`` and
    ``fig16-filtered-errors.png``.  Returns the paths written, in that order.

    Raises:
        ImportError: matplotlib is missing (with the install hint).
        ValueError: no runs, a run lacks a required field, has fields of inconsistent length, or
            has no trajectory-phase records.
    """
    if not runs:
        raise ValueError("write_report needs at least one run")
    figure_cls, canvas_cls = _matplotlib()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    prefix = f"{title}: " if title else ""
    written: list[Path] = []

    def save(fig: "Figure", name: str) -> None:
        canvas_cls(fig)
        path = out_dir / name
        fig.savefig(path, dpi=100)
        written.append(path)

    for name, run in runs.items():
        rec = trajectory_records(name, run.data)
        label = f"{prefix}{name.upper()}"
        save(_fig_path(figure_cls, rec, geometry, label), f"{name}-fig08a-path.png")
        save(_fig_operational_errors(figure_cls, rec, geometry, label), f"{name}-fig08b-operational-errors.png")
        save(_fig_control(figure_cls, rec, label), f"{name}-fig09-control.png")
        save(_fig_errors(figure_cls, rec, label), f"{name}-fig10-errors.png")
        weights = rec.get("weights")
        if weights is not None and weights.ndim == 2 and weights.shape[1] > 0:
            save(_fig_weights(figure_cls, rec, name, label), f"{name}-fig11-weights.png")
    indices = {name: run.indices for name, run in _ordered(runs)}
    save(_fig_indices(figure_cls, indices, ("e_max", "e_rmse"), f"{prefix}joint errors (Fig. 15)"),
         "fig15-joint-errors.png")
    save(_fig_indices(figure_cls, indices, ("s_max", "s_rmse"), f"{prefix}filtered errors (Fig. 16)"),
         "fig16-filtered-errors.png")
    written.append(write_indices_csv(out_dir / "indices.csv", indices))
    written.append(write_indices_json(out_dir / "indices.json", indices, title=title))
    return written


# ------------------------------------------------------------------------------ numbers

def index_rows(indices: Mapping[str, QualityIndices]) -> list[dict[str, Any]]:
    """One row per controller, index and joint: ours, the article's Table 1 value (None if the
    controller is not in Table 1) and their ratio."""
    rows = []
    for name, ours in indices.items():
        paper = TABLE1.get(name)
        for index in INDEX_NAMES:
            for j in range(3):
                mine = float(getattr(ours, index)[j])
                ref = float(getattr(paper, index)[j]) if paper else None
                rows.append({"controller": name, "index": index, "unit": INDEX_UNITS[index], "joint": j + 1,
                             "ours": mine, "table1": ref, "ratio": mine / ref if ref else None})
    return rows


def write_indices_csv(path: Path, indices: Mapping[str, QualityIndices]) -> Path:
    """The rows of :func:`index_rows` as CSV (empty cells where Table 1 has no value); floats in repr
    form so that they read back exactly."""
    fields = ("controller", "index", "unit", "joint", "ours", "table1", "ratio")
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields)
        writer.writeheader()
        for row in index_rows(indices):
            writer.writerow({k: ("" if row[k] is None else repr(row[k]) if isinstance(row[k], float) else row[k])
                             for k in fields})
    return Path(path)


def write_indices_json(path: Path, indices: Mapping[str, QualityIndices], *, title: str = "") -> Path:
    """``{"title", "units", "controllers": {name: {"ours": {...}, "table1": {...} or null}}}``."""
    doc = {
        "title": title,
        "units": dict(INDEX_UNITS),
        "controllers": {name: {"ours": qi.as_dict(),
                               "table1": TABLE1[name].as_dict() if name in TABLE1 else None}
                        for name, qi in indices.items()},
    }
    Path(path).write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return Path(path)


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


def _ordered(runs: Mapping[str, RunData]) -> list[tuple[str, RunData]]:
    """PD, MNN, DHP first (the article's order), then any other name as given."""
    rank = {n: i for i, n in enumerate(CONTROLLER_ORDER)}
    return sorted(runs.items(), key=lambda kv: rank.get(kv[0], len(rank)))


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


# ------------------------------------------------------------------------------ figures

def _matplotlib() -> tuple[type, type]:
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise ImportError(f"the report figures need matplotlib: {PLOT_EXTRA_HINT}") from exc
    return Figure, FigureCanvasAgg


def _time_panel(ax: "Axes", rec: Mapping[str, np.ndarray], values: np.ndarray, title: str, unit: str,
                labels: Sequence[str]) -> None:
    """Three joint (or coordinate) curves over trajectory time, load intervals shaded."""
    for j in range(values.shape[1]):
        ax.plot(rec["time"], values[:, j], color=JOINT_COLOURS[j % 3], lw=1.0, label=labels[j])
    for k, (a, b) in enumerate(_load_spans(rec)):
        ax.axvspan(a, b, color="0.85", zorder=0, label="load" if k == 0 else None)
    ax.set_title(title, fontsize=9)
    ax.set_ylabel(unit)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7, loc="upper right", ncol=4)


_JOINT_LABELS = ("joint 1", "joint 2", "joint 3")


def _fig_path(figure_cls: type, rec: Mapping[str, np.ndarray], geometry: Geometry, label: str) -> "Figure":
    desired = kinematics.forward(geometry, rec["q_d"])
    performed = kinematics.forward(geometry, rec["q"])
    first = rec["time"] <= FIRST_CYCLE_S + 1e-9
    mark = int(np.argmin(np.abs(rec["time"] - FIRST_CYCLE_S)))
    fig = figure_cls(figsize=(10, 8.5))
    fig.suptitle(f"{label}: path of point C, desired (blue) and performed in the first cycle (red) (Fig. 8a)")
    ax3 = fig.add_subplot(2, 2, 1, projection="3d")
    ax3.plot(*desired.T, color="tab:blue", lw=1.2, label="desired")
    ax3.plot(*performed[first].T, color="tab:red", lw=0.9, ls="--", label="performed")
    ax3.scatter(*desired[0], marker="^", color="k", s=30, label="S")
    ax3.scatter(*performed[mark], marker="x", color="tab:red", s=40, label=f"C at t = {rec['time'][mark]:.1f} s")
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.legend(fontsize=7)
    for pos, (i, k) in zip((2, 3, 4), ((0, 1), (0, 2), (1, 2))):
        ax = fig.add_subplot(2, 2, pos)
        ax.plot(desired[:, i], desired[:, k], color="tab:blue", lw=1.2)
        ax.plot(performed[first, i], performed[first, k], color="tab:red", lw=0.9, ls="--")
        ax.plot(desired[0, i], desired[0, k], "k^")
        ax.plot(performed[mark, i], performed[mark, k], "x", color="tab:red")
        ax.set_xlabel("xyz"[i] + " [m]")
        ax.set_ylabel("xyz"[k] + " [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)
    fig.tight_layout()
    return fig


def _fig_operational_errors(figure_cls: type, rec: Mapping[str, np.ndarray], geometry: Geometry,
                            label: str) -> "Figure":
    err_mm = 1000.0 * (kinematics.forward(geometry, rec["q"]) - kinematics.forward(geometry, rec["q_d"]))
    fig = figure_cls(figsize=(10, 4))
    ax = fig.add_subplot(1, 1, 1)
    _time_panel(ax, rec, err_mm, f"{label}: errors of point C in the operational space (Fig. 8b)", "[mm]",
                ("e_x", "e_y", "e_z"))
    ax.set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _fig_control(figure_cls: type, rec: Mapping[str, np.ndarray], label: str) -> "Figure":
    total = "u_ctrl" if "u_ctrl" in rec else "u" if "u" in rec else None
    panels = ([(total, f"overall control signal {total}")] if total else []) + \
        [(f, t) for f, t in CONTROL_PARTS if f in rec]
    if not panels:
        raise ValueError(f"{label}: telemetry has no control signal (u_ctrl, u or its parts) to plot")
    fig = figure_cls(figsize=(10, 2.2 * len(panels) + 0.6))
    fig.suptitle(f"{label}: control signal and its parts (Fig. 9)")
    for i, (f, title) in enumerate(panels):
        ax = fig.add_subplot(len(panels), 1, i + 1)
        _time_panel(ax, rec, rec[f], title, "[-]", _JOINT_LABELS)
    ax.set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _fig_errors(figure_cls: type, rec: Mapping[str, np.ndarray], label: str) -> "Figure":
    fig = figure_cls(figsize=(10, 6))
    fig.suptitle(f"{label}: tracking errors (Fig. 10)")
    _time_panel(fig.add_subplot(2, 1, 1), rec, rec["e"], "joint angle errors e = q - q_d", "[rad]", _JOINT_LABELS)
    ax = fig.add_subplot(2, 1, 2)
    _time_panel(ax, rec, rec["e2"], "joint velocity errors e2 = q' - q'_d", "[rad/s]", _JOINT_LABELS)
    ax.set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _fig_weights(figure_cls: type, rec: Mapping[str, np.ndarray], name: str, label: str) -> "Figure":
    """DHP's trace is 3 actor then 3 critic weight vectors of equal length: one panel each, as in
    Fig. 11; any other trace is one panel of all weights."""
    w = np.asarray(rec["weights"], dtype=float)
    m = w.shape[1]
    if name == "dhp" and m % 6 == 0:
        groups = [(f"{'actor' if g < 3 else 'critic'} joint {g % 3 + 1}: W_{'A' if g < 3 else 'C'}{g % 3 + 1}",
                   slice(g * m // 6, (g + 1) * m // 6)) for g in range(6)]
        rows, cols = 3, 2
        order = [0, 3, 1, 4, 2, 5]  # actor left, critic right
    else:
        groups, rows, cols, order = [(f"output weights ({m})", slice(0, m))], 1, 1, [0]
    fig = figure_cls(figsize=(10, 2.4 * rows + 0.6))
    fig.suptitle(f"{label}: network output weights (Fig. 11)")
    for pos, g in enumerate(order):
        title, sl = groups[g]
        ax = fig.add_subplot(rows, cols, pos + 1)
        ax.plot(rec["time"], w[:, sl], lw=0.8)
        for a, b in _load_spans(rec):
            ax.axvspan(a, b, color="0.85", zorder=0)
        ax.set_title(title, fontsize=9)
        ax.grid(True, lw=0.3)
        ax.set_xlabel("t [s]")
    fig.tight_layout()
    return fig


def _fig_indices(figure_cls: type, indices: Mapping[str, QualityIndices], names: Sequence[str],
                 title: str) -> "Figure":
    """Grouped bars per joint: each controller ours (solid) beside Table 1 (hatched)."""
    series = []
    for ctrl, qi in indices.items():
        series.append((f"{ctrl.upper()} ours", qi, ctrl, ""))
        if ctrl in TABLE1:
            series.append((f"{ctrl.upper()} Table 1", TABLE1[ctrl], ctrl, "///"))
    colours = {"pd": "tab:orange", "mnn": "tab:purple", "dhp": "tab:cyan"}
    fig = figure_cls(figsize=(10, 4.5))
    fig.suptitle(title)
    width = 0.8 / len(series)
    for i, index in enumerate(names):
        ax = fig.add_subplot(1, len(names), i + 1)
        for k, (lab, qi, ctrl, hatch) in enumerate(series):
            x = np.arange(3) + (k - (len(series) - 1) / 2) * width
            ax.bar(x, getattr(qi, index), width, label=lab, color=colours.get(ctrl, "0.5"), hatch=hatch,
                   edgecolor="k", lw=0.4, alpha=0.6 if hatch else 1.0)
        ax.set_xticks(range(3), ["joint 1", "joint 2", "joint 3"])
        ax.set_title(f"({'ab'[i]}) {_INDEX_TITLES[index]}", fontsize=9)
        ax.set_ylabel(f"[{INDEX_UNITS[index]}]")
        values = [v for _, qi, _, _ in series for v in getattr(qi, index) if v > 0 and math.isfinite(v)]
        if values and max(values) / min(values) > 50:  # DHP beside PD spans two decades
            ax.set_yscale("log")
        ax.grid(True, axis="y", lw=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    return fig
