"""Compensating a known actuator delay by predicting the state the command will act on.

When a command written at step k only takes effect at step k + d (a sample of computation or
transport delay, as on a DAQ that writes its outputs at the next sample instant), the discrete
closed loop of the article's law picks up a factor z^-d.  For d = 1 the PD part becomes
s(k+1) = s(k) - K_D s(k-1), which is unstable for K_D > 1, and the default K_D is 1.2.

The cure is the textbook one (a Smith-predictor-like state prediction): run the controller on
the state *predicted* d steps ahead with the controller's own model and the commands still in
flight, against the reference at that time (a Taylor step of the reference).  The prediction
integrates the model with RK4: the plant's fastest mode (about 4.5 ms) is shorter than h, so the
article's one-step Euler model would predict it badly.

Velocity from differenced encoder counts is the velocity at the *middle* of the last period,
half a sample old.  With ``differenced_velocity=True`` the prediction therefore starts at
t_k - h/2 from the midpoint state ((q_k + q_{k-1})/2, (q_k - q_{k-1})/h), which is second-order
accurate, and integrates h/2 longer.  Without that, the extra half sample of lag on top of the
delay makes the hold law oscillate.

The wrapper reports the tracking errors e, e2, s of the *measured* state against the *present*
reference, so telemetry and the quality indices describe what the arm did, not the prediction.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np

from controller import plant_model
from controller.base import ControlOutput, Reference, TrackingController
from controller.plant_model import PlantParams

#: RK4 sub-steps per period of the prediction (h / 5 = 2 ms at h = 10 ms).
PREDICTION_SUBSTEPS = 5


def shifted_reference(ref: Reference, tau_s: float) -> Reference:
    """The reference ``tau_s`` seconds later by a second-order Taylor step."""
    return Reference(ref.q + tau_s * ref.qd + 0.5 * tau_s * tau_s * ref.qdd,
                     ref.qd + tau_s * ref.qdd, ref.qdd.copy())


class DelayCompensated(TrackingController):
    """``inner`` run on the state predicted ``delay_steps`` periods ahead.

    Args:
        inner: the controller to wrap (its weights, name and networks are the wrapper's).
        model: the controller's model of the plant used for the prediction.
        delay_steps: the actuator delay in periods (>= 1).
        lambda_: Lambda of the tracking errors reported in the output (the inner's gains).
        differenced_velocity: the measured velocity is a backward difference of positions.

    Raises:
        ValueError: delay_steps < 1.
    """

    def __init__(self, inner: TrackingController, model: PlantParams, delay_steps: int,
                 lambda_: tuple[float, float, float], differenced_velocity: bool = False) -> None:
        if delay_steps < 1:
            raise ValueError(f"delay_steps must be at least 1, got {delay_steps}")
        self.inner = inner
        self.model = model
        self.delay_steps = delay_steps
        self.differenced_velocity = differenced_velocity
        self.name = inner.name
        self.n_networks = inner.n_networks
        self._lambda = np.asarray(lambda_, dtype=float)
        # The commands of the last d + 1 steps, oldest first: [0] acted during the last period,
        # [1:] are still in flight and act during the next d periods.
        self._history: deque[np.ndarray] = deque(maxlen=delay_steps + 1)
        self._q_prev: np.ndarray | None = None
        # A law that integrates (the hold law) integrates the measured errors, reported below.
        self._integrator = inner if hasattr(inner, "integrate_measured") else None
        if self._integrator is not None:
            self._integrator.measured_by_wrapper = True  # type: ignore[attr-defined]
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self._history.extend([np.zeros(3)] * (self.delay_steps + 1))
        self._q_prev = None

    def adopt_history(self, other: DelayCompensated) -> None:
        """Take over the commands in flight and the last position of ``other``, the law that
        drove the arm until now (the daemon's hold law when a trajectory's tracking begins):
        they, not zeros, act during the next periods.

        Raises:
            ValueError: ``other`` compensates a different delay.
        """
        if other.delay_steps != self.delay_steps:
            raise ValueError(f"cannot adopt the history of a {other.delay_steps}-step delay "
                             f"into a {self.delay_steps}-step one")
        self._history.extend([u.copy() for u in other._history])
        self._q_prev = None if other._q_prev is None else other._q_prev.copy()

    def hand_over(self, u_last: Sequence[float], decay_s: float) -> None:
        """The inner controller continues ``u_last`` (TrackingController.hand_over): on the
        predicted state, since that is what it acts on."""
        self.inner.hand_over(u_last, decay_s)

    def shift_frame(self, joint: int, shift_rad: float) -> None:
        """The position frame of ``joint`` (0-based) moved by ``shift_rad`` [rad] (the encoder was
        re-zeroed): the remembered position moves with it.  The commands in flight are not
        forgotten, as a reset would: they still act on the arm."""
        if self._q_prev is not None:
            self._q_prev[joint] += shift_rad

    def predict(self, q: np.ndarray, qd: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """The state d periods ahead under the commands in flight (see the module docstring)."""
        q_now = np.asarray(q, dtype=float)
        q_pred, qd_pred = q_now, np.asarray(qd, dtype=float)
        history = list(self._history)
        if self.differenced_velocity and self._q_prev is not None:
            q_pred, qd_pred = plant_model.rk4_step(self.model, 0.5 * (q_now + self._q_prev), qd_pred,
                                                   history[0], 0.5 * h, substeps=PREDICTION_SUBSTEPS)
        self._q_prev = q_now.copy()
        for u_in_flight in history[1:]:
            q_pred, qd_pred = plant_model.rk4_step(self.model, q_pred, qd_pred, u_in_flight, h,
                                                   substeps=PREDICTION_SUBSTEPS)
        return q_pred, qd_pred

    def step(self, q: np.ndarray, qd: np.ndarray, ref: Reference, h: float) -> ControlOutput:
        q_pred, qd_pred = self.predict(q, qd, h)
        out = self.inner.step(q_pred, qd_pred, shifted_reference(ref, self.delay_steps * h), h)
        self._history.append(out.u.copy())
        out.e = np.asarray(q, dtype=float) - ref.q
        out.e2 = np.asarray(qd, dtype=float) - ref.qd
        out.s = out.e2 + self._lambda * out.e
        if self._integrator is not None:
            self._integrator.integrate_measured(np.asarray(q, dtype=float), out.e, out.s, h)
        return out

    def weights(self) -> dict[str, np.ndarray]:
        return self.inner.weights()

    def weight_trace(self) -> np.ndarray:
        return self.inner.weight_trace()
