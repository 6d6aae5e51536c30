"""The daemon's own law for holding, braking, homing and approach moves.

The article's PD controller has no integral action and no model feed-forward, so holding a pose
with it leaves a gravity sag of about 0.04 rad on the shoulder and the elbow
(G h / (M K_D Lambda)), and it lags behind moves by friction.  That is its honest behaviour as
a *tracking baseline*, and ``controller/pd.py`` keeps it.  For the daemon's own motions the arm
should go where it is told, so this law adds the bias forces of the controller's model at the
reference velocity:

    u = -(1/h) M^ [K_D s - Y_D] + C^(q, q'_d) q'_d + F^(q'_d) + G^(q)

At rest (q'_d = 0) the feed-forward is the gravity G^(q) alone.  It is reported as part of U_D
(the signals computed from the reference and the measurement), so the parts still add up to u.
With an exact model the sag vanishes; with a 20 % model error it shrinks five-fold.

Its gains are its own (``config/controllers/hold.yaml``), softer than the article's K_D = 1.2:
the loop s(k+1) = (1 - K_D) s(k) is near dead-beat at 1.2 and goes unstable with one period of
extra delay (z^2 - z + K_D needs K_D < 1), which is what a late cycle on a loaded PC without
real-time priority amounts to.  K_D = 0.6 keeps a margin for a whole period of jitter; the model
feed-forward keeps the tracking of the daemon's slow moves tight anyway.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controller import plant_model
from controller.base import ControlOutput, Reference
from controller.pd import PDConfig, PDController, TrackingGains


@dataclass(frozen=True)
class HoldConfig(PDConfig):
    """The hold law's gains (not the article's: see the module docstring)."""

    gains: TrackingGains = field(default_factory=lambda: TrackingGains(lambda_=(2.0, 2.0, 2.0), k_d=(0.6, 0.6, 0.6)),
                                 metadata={"doc": "K_D and Lambda of the hold law"})


class HoldController(PDController):
    """PD law plus model feed-forward; deterministic, nothing learned."""

    name = "hold"

    def step(self, q: np.ndarray, qd: np.ndarray, ref: Reference, h: float) -> ControlOutput:
        out = super().step(q, qd, ref, h)
        feed_forward = np.array(plant_model.bias_forces(self.model, q, ref.qd))
        out.u = out.u + feed_forward
        out.U_D = out.U_D + feed_forward
        return out
