"""Building a tracking controller by its config name ("dhp", "pd", "mnn").

The daemon and the tests never import a controller class directly: they hold a
:class:`ControllersConfig` (from ``config/controllers/*.yaml``) and call :func:`make_controller`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from controller.base import TrackingController
from controller.dhp import DHPConfig, DHPController
from controller.mnn import MNNConfig, MNNController
from controller.pd import PDConfig, PDController
from controller.plant_model import PlantParams

CONTROLLER_NAMES = ("dhp", "pd", "mnn")


@dataclass(frozen=True)
class ControllersConfig:
    """The settings of every controller, one field per name in :data:`CONTROLLER_NAMES`."""

    dhp: DHPConfig = field(default_factory=DHPConfig, metadata={"doc": "DHP tracking controller"})
    pd: PDConfig = field(default_factory=PDConfig, metadata={"doc": "PD-only baseline"})
    mnn: MNNConfig = field(default_factory=MNNConfig, metadata={"doc": "two-layer NN baseline"})


def make_controller(name: str, config: ControllersConfig, model: PlantParams, seed: int) -> TrackingController:
    """A fresh controller (zero output weights) called ``name``.

    Args:
        name: one of :data:`CONTROLLER_NAMES`.
        config: the settings of all controllers; the one named is used.
        model: the controller's model of the plant (M^ and Y^_f): nominal parameters, or
            deliberately wrong ones for realism runs (``PlantParams.scaled(1.2)``).
        seed: seeds the random input weights of the networks (unused by PD).

    Raises:
        ValueError: ``name`` is not a known controller.
    """
    if name == "dhp":
        return DHPController(config.dhp, model, seed)
    if name == "pd":
        return PDController(config.pd, model)
    if name == "mnn":
        return MNNController(config.mnn, model, seed)
    raise ValueError(f"unknown controller {name!r}; known controllers: {', '.join(CONTROLLER_NAMES)}")
