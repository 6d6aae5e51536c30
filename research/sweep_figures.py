"""The sweep's summary figures: each of the 12 indices against each swept key.

One figure per swept key (``summary-<key>.png``), four panels (e_max, e_rmse, s_max, s_rmse), a
line per joint: the median over the points that share the key's value (the seeds and every other
swept key), a band from their minimum to their maximum, and the number of failed points per value
along the top.  Numeric values (and lists of equal numbers, such as a learning rate given for
all three joints) are placed on a numeric axis; anything else is categorical.
"""
from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controller.indices import INDEX_NAMES, INDEX_UNITS
from daemon.report import DPI, JOINT_COLOURS, figure_legend, matplotlib_classes
from research.sweep_spec import SweepSpec


def axis_value(value: Any) -> float | str:
    """A number for numeric values and lists of one repeated number; otherwise its text."""
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                          for v in value) and len(set(value)) == 1:
        return float(value[0])
    return json.dumps(value) if not isinstance(value, str) else value


def write_summary_figures(out_dir: Path, rows: Sequence[Mapping[str, Any]], spec: SweepSpec) -> list[Path]:
    """``summary-<key>.png`` for every swept key; returns the paths.

    Raises:
        ImportError: matplotlib is missing.
    """
    figure_cls, canvas_cls = matplotlib_classes()
    written = []
    for key in spec.swept_keys:
        fig = _summary(figure_cls, rows, key, spec)
        canvas_cls(fig)
        path = Path(out_dir) / f"summary-{re.sub(r'[^A-Za-z0-9._-]+', '_', key)}.png"
        fig.savefig(path, dpi=DPI)
        written.append(path)
    return written


def _summary(figure_cls: type, rows: Sequence[Mapping[str, Any]], key: str, spec: SweepSpec) -> Any:
    groups: dict[float | str, list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault(axis_value(r.get(key)), []).append(r)
    numeric = all(isinstance(v, float) for v in groups)
    xs = sorted(groups, key=lambda v: (0, v) if numeric else (1, str(v)))
    pos = np.array(xs, dtype=float) if numeric else np.arange(len(xs), dtype=float)
    others = [k for k in spec.swept_keys if k != key]
    over = "the seeds" + (f" and {', '.join(others)}" if others else "")
    fig = figure_cls(figsize=(12, 8), layout="constrained")
    fig.suptitle(f"sweep {Path(spec.source).name}: indices against {key} (median over {over}; band: min-max)",
                 fontsize=10)
    for p, name in enumerate(INDEX_NAMES):
        ax = fig.add_subplot(2, 2, p + 1)
        for j in range(3):
            col = f"{name}_{j + 1}"
            med, lo, hi = (np.full(len(xs), np.nan) for _ in range(3))
            for i, x in enumerate(xs):
                vals = [float(r[col]) for r in groups[x] if r.get("error") is None and r.get(col) is not None]
                if vals:
                    med[i], lo[i], hi[i] = np.median(vals), min(vals), max(vals)
            ax.plot(pos, med, "o-", color=JOINT_COLOURS[j], lw=1.2, ms=3, label=f"joint {j + 1}")
            ax.fill_between(pos, lo, hi, color=JOINT_COLOURS[j], alpha=0.15, lw=0)
        fails = [sum(r.get("error") is not None for r in groups[x]) for x in xs]
        trans = ax.get_xaxis_transform()          # x in data, y in axes fractions: inside the axes
        for i, n in enumerate(fails):
            if n:
                ax.plot(pos[i], 0.05, "x", color="tab:red", ms=7, mew=1.5, transform=trans,
                        label="failed points (count)")
                ax.text(pos[i], 0.09, str(n), color="tab:red", fontsize=7, ha="center", transform=trans)
        if numeric and len(pos) > 1 and pos.min() > 0 and pos.max() / pos.min() > 50:
            ax.set_xscale("log")
        if numeric and len(pos) > 1:
            lo_x, hi_x = pos.min(), pos.max()
            if ax.get_xscale() == "log":
                ax.set_xlim(lo_x / 1.5, hi_x * 1.5)
            else:
                ax.set_xlim(lo_x - 0.05 * (hi_x - lo_x), hi_x + 0.05 * (hi_x - lo_x))
        elif not numeric:
            ax.set_xlim(-0.5, len(xs) - 0.5)
        if not numeric:
            ax.set_xticks(pos, [str(x) for x in xs], rotation=20, fontsize=7)
        finite = [v for r in rows for v in [r.get(f"{name}_{j}") for j in (1, 2, 3)] if isinstance(v, float) and v > 0]
        if finite and max(finite) / min(finite) > 50:
            ax.set_yscale("log")
        ax.set_xlabel(key, fontsize=8)
        ax.set_ylabel(f"{name} [{INDEX_UNITS[name]}]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3)
    figure_legend(fig)
    return fig
