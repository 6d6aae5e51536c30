"""Quality indices of a tracking run (paper-model.md 5.2) and the article's Table 1.

For each joint j over all n samples of a run:

    e_max_j  = max |e1_j|         [rad]      e_rmse_j = sqrt(mean e1_j^2)   [rad]
    s_max_j  = max |s_j|          [rad/s]    s_rmse_j = sqrt(mean s_j^2)    [rad/s]
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller import kinematics
from controller.arm import Geometry

Vec3 = tuple[float, float, float]

INDEX_NAMES = ("e_max", "e_rmse", "s_max", "s_rmse")
INDEX_UNITS = {"e_max": "rad", "e_rmse": "rad", "s_max": "rad/s", "s_rmse": "rad/s"}


@dataclass(frozen=True)
class QualityIndices:
    """The article's 12 quality ratings: four indices for each of the three joints."""

    e_max: Vec3
    e_rmse: Vec3
    s_max: Vec3
    s_rmse: Vec3

    def as_dict(self) -> dict[str, list[float]]:
        return {name: list(getattr(self, name)) for name in INDEX_NAMES}

    @staticmethod
    def from_dict(data: Mapping[str, object]) -> "QualityIndices":
        return QualityIndices(*(tuple(float(v) for v in data[name]) for name in INDEX_NAMES))  # type: ignore[union-attr]

    def values(self) -> np.ndarray:
        """The 12 numbers as a (4, 3) array in the order of :data:`INDEX_NAMES`."""
        return np.array([getattr(self, name) for name in INDEX_NAMES])


def quality_indices(e: np.ndarray, s: np.ndarray) -> QualityIndices:
    """Indices from joint errors ``e`` [rad] and filtered errors ``s`` [rad/s], each of shape (n, 3).

    Raises:
        ValueError: the arrays are empty, of the wrong shape, or hold non-finite values.
    """
    e = np.asarray(e, dtype=float)
    s = np.asarray(s, dtype=float)
    if e.ndim != 2 or e.shape[1] != 3 or s.shape != e.shape or e.shape[0] == 0:
        raise ValueError(f"need two non-empty (n, 3) arrays, got {e.shape} and {s.shape}")
    if not (np.isfinite(e).all() and np.isfinite(s).all()):
        raise ValueError("errors contain non-finite values")

    def tup(a: np.ndarray) -> Vec3:
        return tuple(float(v) for v in a)  # type: ignore[return-value]

    return QualityIndices(tup(np.abs(e).max(axis=0)), tup(np.sqrt((e ** 2).mean(axis=0))),
                          tup(np.abs(s).max(axis=0)), tup(np.sqrt((s ** 2).mean(axis=0))))


def operational_errors(geometry: Geometry, q: np.ndarray, q_d: np.ndarray) -> np.ndarray:
    """e_x, e_y, e_z [m] of point C: FK(q) - FK(q_d), shape (n, 3).  For information only."""
    return kinematics.forward(geometry, q) - kinematics.forward(geometry, q_d)


#: The article's Table 1 (experiment) by controller: "pd", "mnn", "dhp".
TABLE1: dict[str, QualityIndices] = {
    "pd": QualityIndices((0.0718, 0.183, 0.1908), (0.042, 0.0981, 0.0938),
                         (0.1475, 0.2476, 0.2549), (0.0636, 0.1109, 0.1073)),
    "mnn": QualityIndices((0.0303, 0.0257, 0.018), (0.0072, 0.005, 0.004),
                          (0.0788, 0.1002, 0.0608), (0.0146, 0.0125, 0.0113)),
    "dhp": QualityIndices((0.0116, 0.0077, 0.013), (0.0043, 0.0043, 0.0054),
                          (0.0518, 0.0585, 0.0582), (0.0114, 0.0116, 0.0114)),
}


def format_comparison(ours: QualityIndices, controller: str, *, ours_from: str = "this run",
                      settings_changed: Mapping[str, Any] | None = None) -> str:
    """A plain-text table of our 12 indices beside the article's Table 1 column for ``controller``,
    with a last line saying where each column comes from: ``ours_from`` describes ours (e.g. "a
    simulation on the loopback plant model"); Table 1 is the article's experiment on the real
    arm; ratio = ours / Table 1.  ``settings_changed`` (``controller.factory.differences_from_shipped``)
    adds a line naming the settings of ours that are not the article's."""
    paper = TABLE1.get(controller)
    lines = [f"{'index':<8}{'unit':<7}{'joint':>5}{'ours':>12}{'Table 1':>12}{'ratio':>8}"]
    for name in INDEX_NAMES:
        for j in range(3):
            mine = getattr(ours, name)[j]
            ref = getattr(paper, name)[j] if paper else float("nan")
            ratio = mine / ref if paper and ref else float("nan")
            lines.append(f"{name:<8}{INDEX_UNITS[name]:<7}{j + 1:>5}{mine:>12.4g}{ref:>12.4g}{ratio:>8.2f}")
    lines.append(f"ours: {ours_from}; Table 1: the article's experiment on the real Scorbot-ER 4pc; "
                 "ratio = ours / Table 1 (below 1: a smaller error than the article's)")
    if settings_changed:
        lines.append(settings_note(settings_changed))
    return "\n".join(lines)


#: The article's sample time h [s] (the period of the shipped deployments).
ARTICLE_PERIOD_S = 0.01


def settings_note(settings_changed: Mapping[str, Any]) -> str:
    """The line under a comparison with Table 1 that names the settings of ours that are not the
    article's (``{"dhp.n_neurons": 16, "loop.period_s": 0.001}``)."""
    shown = ", ".join(f"{key} = {value}" for key, value in settings_changed.items())
    return (f"settings not the article's (the article's: the shipped controller files, h = {ARTICLE_PERIOD_S:g} s): "
            f"{shown}")
