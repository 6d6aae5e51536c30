"""The 12 quality indices of a report as numbers: over seeds (median, range), beside Table 1.

A report holds, per controller, the indices of one or more seeds.  :class:`IndexSummary` keeps
them all; the tables give the median (the value shown as "ours"), the minimum and maximum over
the seeds, the article's Table 1 value and the ratio median / Table 1.  With one seed the median,
minimum and maximum are that seed's value.  Floats are written in repr form (CSV) or as JSON
numbers, so that they read back exactly.
"""
from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.indices import INDEX_NAMES, INDEX_UNITS, TABLE1, QualityIndices

#: The article's order of the controllers; any other name follows in the order given.
CONTROLLER_ORDER = ("pd", "mnn", "dhp")
CSV_FIELDS = ("controller", "index", "unit", "joint", "ours", "min", "max", "seeds", "table1", "ratio")


@dataclass(frozen=True)
class IndexSummary:
    """One controller's indices over seeds.

    Attributes:
        seeds: the seeds, in run order.
        per_seed: the indices of each seed, same order as ``seeds``.
    """

    seeds: tuple[int, ...]
    per_seed: tuple[QualityIndices, ...]

    def __post_init__(self) -> None:
        if not self.per_seed or len(self.seeds) != len(self.per_seed):
            raise ValueError(f"IndexSummary needs one QualityIndices per seed, got {len(self.per_seed)} "
                             f"for seeds {list(self.seeds)}")

    @staticmethod
    def single(indices: QualityIndices, seed: int = 0) -> "IndexSummary":
        return IndexSummary((seed,), (indices,))

    def stack(self) -> np.ndarray:
        """(n_seeds, 4, 3): index (in :data:`INDEX_NAMES` order) by joint, per seed."""
        return np.stack([qi.values() for qi in self.per_seed])

    def median(self) -> QualityIndices:
        return _indices(np.median(self.stack(), axis=0))

    def minimum(self) -> QualityIndices:
        return _indices(self.stack().min(axis=0))

    def maximum(self) -> QualityIndices:
        return _indices(self.stack().max(axis=0))


def _indices(values: np.ndarray) -> QualityIndices:
    return QualityIndices(*(tuple(float(v) for v in row) for row in values))  # type: ignore[arg-type]


def ordered(names: Sequence[str]) -> list[str]:
    """PD, MNN, DHP first (the article's order), then any other name as given."""
    rank = {n: i for i, n in enumerate(CONTROLLER_ORDER)}
    return sorted(names, key=lambda n: rank.get(n, len(rank)))


def summaries_of(indices: Mapping[str, QualityIndices | IndexSummary]) -> dict[str, IndexSummary]:
    """Plain indices become one-seed summaries; the article's controller order."""
    out = {}
    for name in ordered(list(indices)):
        value = indices[name]
        out[name] = value if isinstance(value, IndexSummary) else IndexSummary.single(value)
    return out


def index_rows(indices: Mapping[str, QualityIndices | IndexSummary]) -> list[dict[str, Any]]:
    """One row per controller, index and joint: the median over seeds ("ours"), its range, the
    article's Table 1 value (None if the controller is not in Table 1) and the ratio ours / Table 1."""
    rows = []
    for name, summary in summaries_of(indices).items():
        med, lo, hi = summary.median(), summary.minimum(), summary.maximum()
        paper = TABLE1.get(name)
        for index in INDEX_NAMES:
            for j in range(3):
                mine = float(getattr(med, index)[j])
                ref = float(getattr(paper, index)[j]) if paper else None
                rows.append({"controller": name, "index": index, "unit": INDEX_UNITS[index], "joint": j + 1,
                             "ours": mine, "min": float(getattr(lo, index)[j]), "max": float(getattr(hi, index)[j]),
                             "seeds": len(summary.seeds), "table1": ref, "ratio": mine / ref if ref else None})
    return rows


def write_indices_csv(path: Path, indices: Mapping[str, QualityIndices | IndexSummary]) -> Path:
    """The rows of :func:`index_rows` as CSV (empty cells where Table 1 has no value)."""
    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        writer.writeheader()
        for row in index_rows(indices):
            writer.writerow({k: _cell(row[k]) for k in CSV_FIELDS})
    return Path(path)


def _cell(value: Any) -> str:
    if value is None:
        return ""
    return repr(value) if isinstance(value, float) else str(value)


def write_indices_json(path: Path, indices: Mapping[str, QualityIndices | IndexSummary], *,
                       title: str = "", settings_changed: Mapping[str, Any] | None = None) -> Path:
    """``{"title", "units", "settings_changed", "controllers": {name: {"ours", "min", "max",
    "seeds": {seed: {...}}, "table1": {...} or null}}}``; "ours" is the median over the seeds;
    "settings_changed" the settings that are not the article's ({} when all are)."""
    doc = {
        "title": title,
        "units": dict(INDEX_UNITS),
        "settings_changed": dict(settings_changed or {}),
        "controllers": {name: {"ours": s.median().as_dict(), "min": s.minimum().as_dict(),
                               "max": s.maximum().as_dict(),
                               "seeds": {str(seed): qi.as_dict() for seed, qi in zip(s.seeds, s.per_seed)},
                               "table1": TABLE1[name].as_dict() if name in TABLE1 else None}
                        for name, s in summaries_of(indices).items()},
    }
    Path(path).write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return Path(path)


def indices_markdown(indices: Mapping[str, QualityIndices | IndexSummary], *, title: str = "",
                     notes: Sequence[str] = ()) -> str:
    """One Markdown table per index: a row per controller (median and [min, max] over the seeds
    when there is more than one) and per Table 1 column, joints 1/2/3 as columns; ``notes`` are
    paragraphs under the title (e.g. the settings that are not the article's)."""
    summaries = summaries_of(indices)
    lines = [f"# {title}", ""] if title else []
    for note in notes:
        lines += [note, ""]
    for index in INDEX_NAMES:
        lines += [f"## {index} [{INDEX_UNITS[index]}]", "", "| controller | joint 1 | joint 2 | joint 3 |",
                  "|---|---|---|---|"]
        for name, s in summaries.items():
            med, lo, hi = (getattr(q, index) for q in (s.median(), s.minimum(), s.maximum()))
            n = len(s.seeds)
            label = f"{name.upper()} ours" + (f" (median of {n} seeds [min, max])" if n > 1 else "")
            cells = [f"{m:.4g} [{a:.4g}, {b:.4g}]" if n > 1 else f"{m:.4g}" for m, a, b in zip(med, lo, hi)]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        for name in summaries:
            if name in TABLE1:
                lines.append(f"| {name.upper()} Table 1 | " + " | ".join(f"{v:.4g}" for v in getattr(TABLE1[name], index))
                             + " |")
        lines.append("")
    return "\n".join(lines)


def write_indices_markdown(path: Path, indices: Mapping[str, QualityIndices | IndexSummary], *,
                           title: str = "", notes: Sequence[str] = ()) -> Path:
    Path(path).write_text(indices_markdown(indices, title=title, notes=notes), encoding="utf-8")
    return Path(path)
