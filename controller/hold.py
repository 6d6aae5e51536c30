"""The daemon's holding law: the PD law of paper-model.md 4.2 plus the model's gravity.

The article's PD controller has no integral action, so holding a pose with it leaves a gravity
sag of about 0.04 rad on the shoulder and the elbow (G h / (M K_D Lambda)).  That is its honest
behaviour as a *tracking baseline*, and ``controller/pd.py`` keeps it.  For holding, braking,
homing and the approach to a trajectory's start the daemon wants the arm where it was told, so
this law adds the feed-forward G^(q) from the controller's model of the plant:

    u = -(1/h) M^ [K_D s - Y_D] + G^(q)

G^ is reported as part of U_D (the signals computed from the reference and the measurement), so
the parts still add up to u.  With an exact model the sag vanishes; with a 20 % model error it
shrinks five-fold.
"""
from __future__ import annotations

import numpy as np

from controller import plant_model
from controller.base import ControlOutput, Reference
from controller.pd import PDController


class HoldController(PDController):
    """PD law plus gravity feed-forward; deterministic, nothing learned."""

    name = "hold"

    def step(self, q: np.ndarray, qd: np.ndarray, ref: Reference, h: float) -> ControlOutput:
        out = super().step(q, qd, ref, h)
        g = plant_model.gravity(self.model, q)
        out.u = out.u + g
        out.U_D = out.U_D + g
        return out
