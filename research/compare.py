"""``scorbotctl compare``: PD, MNN and DHP through the same scenario over seeds, side by side.

Each (controller, seed) is one :func:`daemon.simulate.run_scenario` call with exactly the settings
``scorbotctl simulate --controller NAME --seed N [--realism]`` uses, so every number of a
comparison equals that of the matching ``simulate`` run.  Figs. 8-11 show the first seed of each
controller; Figs. 15-16 and the tables show the median over the seeds with the range.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from controller.arm import ArmConfig
from controller.factory import CONTROLLER_NAMES, ControllersConfig
from controller.trajectory import Trajectory
from daemon.report_tables import IndexSummary, ordered
from daemon.simulate import ScenarioResult, run_scenario

#: The most seeds one comparison runs (each is a whole scenario per controller).
MAX_SEEDS = 1000


class CompareUsageError(ValueError):
    """A --controllers or --seeds value that cannot be used; the message says what is allowed."""


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"0-9"``, ``"0,3,7"``, ``"5"`` or a mix (``"0-2,7"``) as seeds in the order given.

    Raises:
        CompareUsageError: not whole numbers >= 0, an empty or reversed range, a repeat, too many.
    """
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        lo_text, dash, hi_text = part.partition("-")
        try:
            lo = int(lo_text)
            hi = int(hi_text) if dash else lo
        except ValueError:
            raise CompareUsageError(f"--seeds {text!r}: give whole numbers >= 0 as N, A-B or a comma list "
                                    "such as 0-9 or 0,3,7") from None
        if lo < 0 or hi < lo:
            raise CompareUsageError(f"--seeds {text!r}: {part!r} is not a range A-B with 0 <= A <= B")
        seeds.extend(range(lo, hi + 1))
        if len(seeds) > MAX_SEEDS:
            raise CompareUsageError(f"--seeds {text!r}: at most {MAX_SEEDS} seeds")
    if len(set(seeds)) != len(seeds):
        raise CompareUsageError(f"--seeds {text!r}: a seed is listed twice")
    return tuple(seeds)


def parse_controllers(text: str) -> tuple[str, ...]:
    """``"pd,mnn,dhp"`` as names in the article's order.

    Raises:
        CompareUsageError: an unknown name, a repeat, or none.
    """
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in CONTROLLER_NAMES]
    if not names or unknown:
        raise CompareUsageError(f"--controllers {text!r}: a comma list of {', '.join(CONTROLLER_NAMES)}"
                                + (f" ({unknown[0]!r} is not one)" if unknown else ""))
    if len(set(names)) != len(names):
        raise CompareUsageError(f"--controllers {text!r}: a controller is listed twice")
    return tuple(ordered(names))


@dataclass(frozen=True)
class Comparison:
    """What :func:`run_comparison` measured.

    Attributes:
        summaries: controller -> indices of every seed.
        first_runs: controller -> the whole run of its first seed (for Figs. 8-11).
        wall_s: wall-clock time of all runs [s].
    """

    summaries: dict[str, IndexSummary]
    first_runs: dict[str, ScenarioResult]
    wall_s: float


def run_comparison(trajectory: Trajectory, controllers: Sequence[str], seeds: Sequence[int], *, arm: ArmConfig,
                   controllers_config: ControllersConfig, realism: bool,
                   progress: Callable[[int, int, str], None] | None = None,
                   **scenario_options: object) -> Comparison:
    """Every controller on every seed (seeds outer, so a cut-short comparison is balanced).

    ``progress(done, total, label)`` is called after each run; ``scenario_options`` go to
    :func:`run_scenario` unchanged (the same ones ``simulate`` passes).

    Raises:
        ScenarioError: a run ended before its trajectory did (named with its cause).
    """
    per_seed: dict[str, list] = {name: [] for name in controllers}
    first: dict[str, ScenarioResult] = {}
    total, done = len(controllers) * len(seeds), 0
    t0 = time.perf_counter()
    for seed in seeds:
        for name in controllers:
            result = run_scenario(trajectory, name, arm=arm, controllers=controllers_config, seed=seed,
                                  realism=realism, **scenario_options)  # type: ignore[arg-type]
            per_seed[name].append(result.indices)
            if name not in first:
                first[name] = result
            done += 1
            if progress is not None:
                progress(done, total, f"{name} seed {seed}")
    summaries = {name: IndexSummary(tuple(seeds), tuple(per_seed[name])) for name in controllers}
    return Comparison(summaries, first, time.perf_counter() - t0)
