"""Building a tracking controller by its config name ("dhp", "pd", "mnn").

The daemon and the tests never import a controller class directly: they hold a
:class:`ControllersConfig` (from ``config/controllers/*.yaml``) and call :func:`make_controller`.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from config.schema import plain_differences, to_plain

from controller.base import TrackingController
from controller.delay_compensation import DelayCompensated
from controller.dhp import DHPConfig, DHPController
from controller.hold import HoldConfig, HoldController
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
    hold: HoldConfig = field(default_factory=HoldConfig,
                             metadata={"doc": "the daemon's hold / brake / homing law (not a tracking controller)"})


def differences_from_shipped(controllers: Mapping[str, Any], name: str) -> dict[str, Any]:
    """The settings of controller ``name`` in ``controllers`` that are not the shipped ones (the
    article's, config/controllers/<name>.yaml, which equal the dataclass defaults), as
    ``{"dhp.n_neurons": 16, ...}``.  ``controllers`` is plain data: ``to_plain`` of a
    :class:`ControllersConfig`, or a run header's ``config.controllers``.  Empty for an unknown
    ``name`` or one the mapping does not hold (an old header)."""
    shipped = to_plain(ControllersConfig())
    if name not in shipped or not isinstance(controllers, Mapping) or not isinstance(controllers.get(name), Mapping):
        return {}
    ours = to_plain(controllers[name])        # tuples as lists, as the reference
    return {f"{name}.{key}": value for key, value in plain_differences(ours, shipped[name]).items()}


def make_controller(name: str, config: ControllersConfig, model: PlantParams, seed: int,
                    delay_steps: int = 0, differenced_velocity: bool = False) -> TrackingController:
    """A fresh controller (zero output weights) called ``name``.

    Args:
        name: one of :data:`CONTROLLER_NAMES`.
        config: the settings of all controllers; the one named is used.
        model: the controller's model of the plant (M^ and Y^_f): nominal parameters, or
            deliberately wrong ones for realism runs (``PlantParams.scaled(1.2)``).
        seed: seeds the random input weights of the networks (unused by PD).
        delay_steps: a known actuator delay in periods; > 0 wraps the controller in
            :class:`~controller.delay_compensation.DelayCompensated`.
        differenced_velocity: the measured velocity is a backward difference of positions
            (used by the delay compensation's prediction).

    Raises:
        ValueError: ``name`` is not a known controller, or delay_steps < 0.
    """
    ctrl: TrackingController
    if name == "dhp":
        ctrl, gains = DHPController(config.dhp, model, seed), config.dhp.gains
    elif name == "pd":
        ctrl, gains = PDController(config.pd, model), config.pd.gains
    elif name == "mnn":
        ctrl, gains = MNNController(config.mnn, model, seed), config.mnn.gains
    else:
        raise ValueError(f"unknown controller {name!r}; known controllers: {', '.join(CONTROLLER_NAMES)}")
    return _compensated(ctrl, model, delay_steps, gains.lambda_, differenced_velocity)


def make_hold_controller(config: ControllersConfig, model: PlantParams, delay_steps: int = 0,
                         differenced_velocity: bool = False) -> TrackingController:
    """The daemon's holding / braking / homing law (controller/hold.py) with its own gains."""
    return _compensated(HoldController(config.hold, model), model, delay_steps, config.hold.gains.lambda_,
                        differenced_velocity)


def _compensated(ctrl: TrackingController, model: PlantParams, delay_steps: int,
                 lambda_: tuple[float, float, float], differenced_velocity: bool) -> TrackingController:
    if delay_steps < 0:
        raise ValueError(f"delay_steps must be >= 0, got {delay_steps}")
    if not delay_steps:
        return ctrl
    return DelayCompensated(ctrl, model, delay_steps, lambda_, differenced_velocity)
