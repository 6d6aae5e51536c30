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

**Integral action.**  A real arm is not the model (nor is the simulated arm with another plant,
controller/plants.py), and the model's gravity is then wrong by as much as the sag it removed.
So the law adds a bounded integrator of the filtered error s, in the u scale and scaled by the
model's inertia like the PD part:

    U_I(k+1) = clip(U_I(k) - h M^(q) K_I s(k), -limit_u, +limit_u)      (joint by joint)
    u = -(1/h) M^ [K_D s - Y_D] + C^ q'_d + F^ + G^ + U_I

Anti-windup: the bound (``limit_u``: the largest model error the law may correct) and conditional
integration (a joint integrates only while |e_j| < ``zone_rad``: during a move the arm cannot
follow, or against an obstacle, nothing winds up).  Why s and not e: the closed loop per joint is
about p^3 + (K_D/h) p^2 + (K_D Lambda/h + K_I) p + K_I Lambda; with K_D = 0.6, Lambda = 2,
h = 0.01 s and K_I = 600 its poles are -44, -14 and -2.0 [1/s], all real: the position error
still decays as e' = -Lambda e once s is held at zero, with no integral overshoot, and a joint
stuck in its Coulomb friction (s = Lambda e) crosses the friction band Lambda times faster than
an integrator of e with the same poles would.
The integrator is reset on every enable (the loop calls :meth:`reset` on ``start``), frozen while
braking (:meth:`freeze`: a stop must not learn the braking profile's lag) and handed over with the
rest of the last command when a trajectory's tracking begins (controller/handover.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from config.schema import spec
from controller import plant_model
from controller.base import ControlOutput, Reference, TrackingController
from controller.pd import PDConfig, PDController, TrackingGains, Vec3
from controller.plant_model import PlantParams


@dataclass(frozen=True)
class IntegralConfig:
    """The hold law's bounded integrator (module docstring)."""

    k_i: Vec3 = spec((600.0, 600.0, 600.0), ge=0.0, le=5000.0,
                     doc="K_I [1/s^2]: U_I(k+1) = U_I(k) - h M^(q) K_I s(k); 0 switches the integrator off")
    limit_u: Vec3 = spec((0.15, 0.15, 0.15), ge=0.0, le=1.0, doc="windup bound: |U_I_j| <= this [-]")
    zone_rad: Vec3 = spec((0.05, 0.05, 0.05), gt=0.0, le=1.0,
                          doc="a joint integrates only while |e_j| < this [rad] (conditional integration)")


@dataclass(frozen=True)
class HandOverConfig:
    """How a tracking controller continues the hold law's last command (controller/handover.py)."""

    decay_s: float = spec(0.5, gt=0.0, le=60.0, doc="time constant of the hand-over offset's decay [s]")


@dataclass(frozen=True)
class HoldConfig(PDConfig):
    """The hold law's gains (not the article's: see the module docstring)."""

    gains: TrackingGains = field(default_factory=lambda: TrackingGains(lambda_=(2.0, 2.0, 2.0), k_d=(0.6, 0.6, 0.6)),
                                 metadata={"doc": "K_D and Lambda of the hold law"})
    integral: IntegralConfig = field(default_factory=IntegralConfig, metadata={"doc": "integral action"})
    handover: HandOverConfig = field(default_factory=HandOverConfig,
                                     metadata={"doc": "the hand-over to a tracking controller"})


class HoldController(PDController):
    """PD law plus model feed-forward plus a bounded integrator; deterministic, nothing learned."""

    name = "hold"

    def __init__(self, config: HoldConfig | PDConfig, model: PlantParams) -> None:
        super().__init__(config, model)
        # A plain PDConfig (the article's gains, as some tests use) has no integrator.
        ic = config.integral if isinstance(config, HoldConfig) else IntegralConfig(k_i=(0.0, 0.0, 0.0))
        self.handover = config.handover if isinstance(config, HoldConfig) else HandOverConfig()
        self._k_i = np.array(ic.k_i, dtype=np.float64)
        self._limit = np.array(ic.limit_u, dtype=np.float64)
        self._zone = np.array(ic.zone_rad, dtype=np.float64)
        if self._k_i.shape != (3,) or self._limit.shape != (3,) or self._zone.shape != (3,):
            raise ValueError("integral.k_i, limit_u and zone_rad need three joints' values each")
        self._u_i = np.zeros(3)
        self.frozen = False
        #: Set by controller/delay_compensation.py when it wraps this law: the integrator then
        #: integrates the *measured* s (:meth:`integrate_measured`), not the predicted one, whose
        #: velocity carries the model's error (a 20 % wrong gravity predicts a fall of 8 mrad/s
        #: that cancels Lambda e and would stall the integrator millimetres of radian off).
        self.measured_by_wrapper = False

    @property
    def integral_u(self) -> np.ndarray:
        """The integrator's output U_I [-] (a copy)."""
        return self._u_i.copy()

    def reset(self) -> None:
        """Integrator to zero and running (the loop calls this on every enable)."""
        super().reset()
        self._u_i = np.zeros(3)
        self.frozen = False

    def freeze(self, on: bool = True) -> None:
        """Hold the integrator at its value (True: while braking) or let it integrate again."""
        self.frozen = bool(on)

    def step(self, q: np.ndarray, qd: np.ndarray, ref: Reference, h: float) -> ControlOutput:
        out = super().step(q, qd, ref, h)
        # The model's bias forces at the reference velocity and this step's U_I(k), both reported
        # in U_D (what the law computes from the reference and the measurement).
        extra = np.array(plant_model.bias_forces(self.model, q, ref.qd)) + self._u_i
        out.u = out.u + extra
        out.U_D = out.U_D + extra
        if not self.measured_by_wrapper:
            self.integrate_measured(q, out.e, out.s, h)
        return out

    def integrate_measured(self, q: np.ndarray, e: np.ndarray, s: np.ndarray, h: float) -> None:
        """One integrator step on the errors e [rad], s [rad/s] at pose q (unless frozen)."""
        if self.frozen:
            return
        inside = np.abs(e) < self._zone
        if not inside.any():
            return
        step = plant_model.mass_times(self.model, q, self._k_i * np.where(inside, s, 0.0))
        u_i = self._u_i - h * np.where(inside, step, 0.0)
        self._u_i = np.clip(u_i, -self._limit, self._limit)


def hold_law(ctrl: TrackingController) -> HoldController | None:
    """The :class:`HoldController` inside ``ctrl`` (the daemon wraps it for delay compensation),
    or None."""
    inner = getattr(ctrl, "inner", ctrl)
    return inner if isinstance(inner, HoldController) else None
