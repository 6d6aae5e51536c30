"""Which recorded runs ``scorbotctl runs --prune`` deletes (the daemon does it: it owns the run
directory).

The rule (docs/operations.md): keep the newest ``keep`` run directories by name (the name starts
with the start time), homing records and tracking runs alike; never delete the run being
recorded; touch only directories scorbotd made (a readable ``header.json``: anything else under
the run root is left alone).
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from daemon.telemetry import list_runs


@dataclass(frozen=True)
class PruneResult:
    """The names of the run directories removed, how many were kept, and any that could not go."""

    removed: tuple[str, ...]
    kept: int
    failed: tuple[str, ...] = ()

    def to_dict(self, keep: int) -> dict[str, object]:
        return {"removed": list(self.removed), "kept": self.kept, "keep": keep, "failed": list(self.failed)}


def prune_runs(run_root: Path, keep: int, *, active: str | None = None) -> PruneResult:
    """Delete all run directories under ``run_root`` but the newest ``keep`` and ``active`` (the
    path of the run being recorded).

    Raises:
        ValueError: ``keep`` < 1.
    """
    if keep < 1:
        raise ValueError(f"keep = {keep}: keep at least the newest run")
    runs = list_runs(run_root)                       # oldest first, only scorbotd's directories
    old = runs[:-keep]
    removed, failed = [], []
    for run in old:
        if active is not None and str(run.path) == active:
            continue
        try:
            shutil.rmtree(run.path)
            removed.append(run.path.name)
        except OSError as exc:
            failed.append(f"{run.path.name}: {exc.strerror or exc}")
    return PruneResult(tuple(removed), len(runs) - len(removed), tuple(failed))
