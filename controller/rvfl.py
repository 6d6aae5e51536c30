"""Random vector functional link (RVFL) networks: fixed random input weights, trainable output weights.

    y(x) = W^T S(D^T kappa x),    S(v) = 2 / (1 + exp(-beta v)) - 1 = tanh(beta v / 2)

x in R^i is the input (kappa a constant diagonal scaling), D in R^{i x n} is drawn once, uniform in a
configured range, from a ``numpy.random.Generator`` and never trained, W in R^n are the output
weights (zero at the start: the article uses no preliminary learning).  The DHP controller's
actors and critics are such networks (paper-model.md 3.3-3.4).

This module is the plain definition; :mod:`controller.dhp` evaluates the same networks with a
faster float recurrence, and the tests check the two against each other.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def bipolar_sigmoid(v: np.ndarray | float, beta: float) -> np.ndarray:
    """S(v) = 2 / (1 + e^(-beta v)) - 1, written as tanh(beta v / 2) (same value, no overflow)."""
    return np.tanh(0.5 * beta * np.asarray(v, dtype=float))


class RVFLNet:
    """One RVFL network with ``n_inputs`` inputs (bias included by the caller) and ``n_neurons``.

    Attributes:
        input_weights: D, shape (n_inputs, n_neurons), fixed.
        kappa: the input scaling (diagonal of kappa), shape (n_inputs,).
        beta: sigmoid slope.
        output_weights: W, shape (n_neurons,), trained by the owner.
    """

    def __init__(self, input_weights: np.ndarray, kappa: Sequence[float], beta: float) -> None:
        d = np.array(input_weights, dtype=float)
        k = np.array(kappa, dtype=float)
        if d.ndim != 2 or k.shape != (d.shape[0],):
            raise ValueError(f"input weights of shape (inputs, neurons) and kappa of length inputs needed, "
                             f"got {d.shape} and {k.shape}")
        if not (np.isfinite(d).all() and np.isfinite(k).all() and np.isfinite(beta)):
            raise ValueError("RVFL input weights, kappa and beta must be finite")
        self.input_weights = d
        self.kappa = k
        self.beta = float(beta)
        self.output_weights = np.zeros(d.shape[1])

    @property
    def n_inputs(self) -> int:
        return int(self.input_weights.shape[0])

    @property
    def n_neurons(self) -> int:
        return int(self.input_weights.shape[1])

    @staticmethod
    def random(rng: np.random.Generator, n_inputs: int, n_neurons: int, weight_range: tuple[float, float],
               kappa: Sequence[float], beta: float) -> "RVFLNet":
        """A network with D ~ U(weight_range) drawn from ``rng`` (row by row) and W = 0."""
        low, high = weight_range
        if not low < high:
            raise ValueError(f"input weight range needs low < high, got {weight_range}")
        return RVFLNet(rng.uniform(low, high, size=(n_inputs, n_neurons)), kappa, beta)

    def hidden(self, x: Sequence[float]) -> np.ndarray:
        """S(D^T kappa x), shape (n_neurons,)."""
        return bipolar_sigmoid(self.input_weights.T @ (self.kappa * np.asarray(x, dtype=float)), self.beta)

    def __call__(self, x: Sequence[float]) -> float:
        """y = W^T S(D^T kappa x)."""
        return float(self.output_weights @ self.hidden(x))
