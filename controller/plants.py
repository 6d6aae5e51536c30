"""Which plant the simulated arm is: the controllers' model, or an arm that is not the model.

Every controller keeps its model of the plant (the article's H2 parameters, ``LoopConfig``
scaled for realism runs).  The simulated arm (drivers/sim_arm.py: the loopback driver and both
device emulators) takes its own plant from :class:`PlantOptions`, a plain config key
(``sim.plant.name`` in ``config/drivers/loopback.yaml``; ``scorbotctl simulate --plant NAME``):

- ``nominal``: the plant is the model: the nominal parameters of the arm file's
  ``plant_variant`` (H2 by default), and the article's load set while the load is carried;
- ``h1``: the article's parameters read the other way, the H1 variant of paper-model.md 1.3
  (p7 a drive inertia on joints 2 and 3, gravity from p5, p6), with the H1 load set;
- ``rigid-body``: :mod:`controller.rigid_body`, an arm built from the DH lengths and link
  masses, the payload a point mass at the tool.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from controller import plant_model
from controller.plant_model import Plant, Variant
from controller.rigid_body import RigidBodyArm, RigidBodyPlant

PlantName = Literal["nominal", "h1", "rigid-body"]
#: The plants the simulated arm can be, the first the default.
PLANT_NAMES: tuple[str, ...] = ("nominal", "h1", "rigid-body")
#: The plants that are not the controllers' model.
FOREIGN_PLANTS: tuple[str, ...] = ("h1", "rigid-body")


@dataclass(frozen=True)
class PlantOptions:
    """The simulated arm's own plant (``sim.plant`` of the loopback driver's options)."""

    name: PlantName = field(default="nominal", metadata={
        "doc": "nominal (the controllers' model), h1 (paper-model.md 1.3's H1 variant) or rigid-body"})
    rigid_body: RigidBodyArm = field(default_factory=RigidBodyArm,
                                     metadata={"doc": "lengths, masses and drives of the rigid-body plant"})


def plant_pair(options: PlantOptions, model_variant: Variant = "H2") -> tuple[Plant, Plant]:
    """(the plant without the load, the plant carrying it) for ``options``; ``model_variant`` is
    the arm file's ``plant_variant`` (what ``nominal`` means).

    Raises:
        ValueError: an unknown plant name.
    """
    if options.name == "nominal":
        return plant_model.nominal_params(model_variant), plant_model.load_params(model_variant)
    if options.name == "h1":
        return plant_model.nominal_params("H1"), plant_model.load_params("H1")
    if options.name == "rigid-body":
        return RigidBodyPlant(options.rigid_body, False), RigidBodyPlant(options.rigid_body, True)
    raise ValueError(f"unknown plant {options.name!r}; known plants: {', '.join(PLANT_NAMES)}")
