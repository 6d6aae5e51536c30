"""The one step interface shared by the DHP, PD and MNN tracking controllers.

libfranka's shape: the controller is a pure function of (measured state, reference, h) plus its
own adaptive state; it never reads a clock, does I/O or logs.  The daemon's loop calls
:meth:`TrackingController.step` once per period and records the returned :class:`ControlOutput`.

Units: q [rad], q' [rad/s], q'' [rad/s^2], h [s]; u and every part of it in the normalised drive
scale [-] (paper-model.md 1.5).  The parts are given *in the u scale* so that they add up:

    u = U_A + U_PD + U_S + U_D,   U_A = -(1/h) M^ u_A,  U_PD = -(1/h) M^ u_PD,
                                   U_S = -(1/h) M^ u_S,  U_D  = +(1/h) M^ Y_D

(for the MNN controller U_A is the network's output and U_PD its PD part).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controller.handover import HandOverOffset


class ControllerError(ArithmeticError):
    """The controller cannot produce a trustworthy command (the daemon makes it a controlled stop)."""


class ControllerDiverged(ControllerError):
    """A non-finite value, or output weights beyond the configured bound.

    Attributes: ``quantity`` (what diverged, e.g. "actor weights joint 2") and ``value``.
    """

    def __init__(self, quantity: str, value: float, bound: float | None = None) -> None:
        self.quantity, self.value, self.bound = quantity, value, bound
        extra = f" (bound {bound:g})" if bound is not None else ""
        super().__init__(f"controller diverged: {quantity} = {value:g}{extra}")

    def __reduce__(self) -> tuple:   # pickle by the constructor's arguments (a worker's error crosses processes)
        return type(self), (self.quantity, self.value, self.bound), self.__dict__


@dataclass(frozen=True)
class Reference:
    """Desired joint angles q_d [rad], velocities q'_d [rad/s] and accelerations q''_d [rad/s^2]."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    @staticmethod
    def hold(q: np.ndarray) -> "Reference":
        """Rest at ``q``: the reference used to hold a pose."""
        z = np.zeros(3)
        return Reference(np.asarray(q, dtype=float).copy(), z, z.copy())


@dataclass
class ControlOutput:
    """Everything one step produced, for the drive and for telemetry.

    ``e``/``e2``/``s`` are the tracking errors (e = q - q_d [rad], e2 = q' - q'_d [rad/s],
    s = e2 + Lambda e [rad/s]).  ``actor_error``/``critic_error`` are e_A, e_C of the last inner
    iteration (zeros for controllers without them); ``iterations`` the inner-loop iterations used;
    ``weight_norms`` the Euclidean norms of the output weights, one per network.
    """

    u: np.ndarray
    U_A: np.ndarray
    U_PD: np.ndarray
    U_S: np.ndarray
    U_D: np.ndarray
    e: np.ndarray
    e2: np.ndarray
    s: np.ndarray
    actor_error: np.ndarray = field(default_factory=lambda: np.zeros(3))
    critic_error: np.ndarray = field(default_factory=lambda: np.zeros(3))
    iterations: int = 0
    weight_norms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    supervisory_active: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype=bool))


class TrackingController(ABC):
    """A discrete tracking controller with period h.

    Subclasses must be deterministic: the same construction arguments (seed included) and the
    same sequence of ``step`` inputs give bit-identical outputs.
    """

    #: Config name: "dhp", "pd" or "mnn".
    name: str = ""
    #: Number of networks whose weight norms ``ControlOutput.weight_norms`` reports.
    n_networks: int = 0
    #: The hand-over offset in force (None: none; :meth:`hand_over` sets it, :meth:`reset` clears it).
    _offset: HandOverOffset | None = None

    def hand_over(self, u_last: Sequence[float], decay_s: float) -> None:
        """Make the next step's command continue ``u_last`` [-], the last command of the law that
        drove the arm until now, through an offset outside the networks that decays with time
        constant ``decay_s`` [s] (controller/handover.py says what each controller does with it).

        Raises:
            ValueError: u_last is not three finite values, or decay_s is not positive.
        """
        self._offset = HandOverOffset(u_last, decay_s)

    @abstractmethod
    def reset(self) -> None:
        """Forget everything learned: output weights back to their initial values (zero)."""

    @abstractmethod
    def step(self, q: np.ndarray, qd: np.ndarray, ref: Reference, h: float) -> ControlOutput:
        """One control step.

        Args:
            q, qd: measured joint angles [rad] and velocities [rad/s], shape (3,).
            ref: the desired trajectory sample at this step.
            h: the sample time [s] (the loop's period).

        Raises:
            ControllerDiverged: a non-finite value appeared or weights left their bound; the
                controller's state is then undefined until :meth:`reset`.
        """

    def weights(self) -> dict[str, np.ndarray]:
        """A copy of the adaptive weights by name (empty for a fixed-gain controller)."""
        return {}

    def weight_trace(self) -> np.ndarray:
        """The weights a report plots over time (the article's Fig. 11), as a flat float vector of
        fixed length for the controller's lifetime: DHP's 24 actor then 24 critic output weights,
        the MNN's output-layer weights, nothing for PD.  The telemetry records it every cycle."""
        return np.zeros(0)
