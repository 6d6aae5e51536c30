"""Random vector functional link (RVFL) networks: fixed random input weights, trainable output weights.

    y(x) = W^T S(D^T kappa x),    S(v) = 2 / (1 + exp(-beta v)) - 1 = tanh(beta v / 2)

x in R^i is the input (kappa a constant diagonal scaling), D in R^{i x n} is drawn once in a configured
range from a ``numpy.random.Generator`` (i.i.d. uniform, or stratified: :func:`stratified_uniform`)
and never trained, W in R^n are the output weights (zero at the start: the article uses no
preliminary learning).  The DHP controller's
actors and critics are such networks (paper-model.md 3.3-3.4).

This module is the plain definition; :mod:`controller.dhp` evaluates the same networks with a
faster float recurrence, and the tests check the two against each other.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np

InputWeightDraw = Literal["uniform", "stratified"]


def bipolar_sigmoid(v: np.ndarray | float, beta: float) -> np.ndarray:
    """S(v) = 2 / (1 + e^(-beta v)) - 1, written as tanh(beta v / 2) (same value, no overflow)."""
    return np.tanh(0.5 * beta * np.asarray(v, dtype=float))


def _checked_range(value_range: tuple[float, float]) -> tuple[float, float]:
    low, high = value_range
    if not low < high:
        raise ValueError(f"input weight range needs low < high, got {value_range}")
    return float(low), float(high)


def stratified_uniform(rng: np.random.Generator, n_rows: int, n_columns: int,
                       value_range: tuple[float, float]) -> np.ndarray:
    """A Latin-hypercube draw of shape (n_rows, n_columns) over [low, high].

    Each row splits [low, high] into ``n_columns`` equal strata and puts one value in each, uniform
    within its stratum, the strata in a random order per row: every row covers the whole range
    evenly, where an i.i.d. uniform draw of a few values may leave half of it empty (why: the few
    neurons of an RVFL net then see every slope of the range, whatever the seed).  The same state
    of ``rng`` gives the same array.

    Raises:
        ValueError: ``low < high`` does not hold, or a size is negative.
    """
    low, high = _checked_range(value_range)
    if n_rows < 0 or n_columns < 0:
        raise ValueError(f"a draw needs sizes >= 0, got ({n_rows}, {n_columns})")
    width = (high - low) / n_columns if n_columns else 0.0
    # Per row a random order of the strata 0 .. n-1, then a uniform offset inside each stratum.
    strata = rng.permuted(np.tile(np.arange(n_columns, dtype=float), (n_rows, 1)), axis=1)
    within = rng.uniform(0.0, 1.0, size=(n_rows, n_columns))
    # The clip only catches the rounding of low + (k + u) width at the range's ends.
    return np.clip(low + (strata + within) * width, low, high)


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
               kappa: Sequence[float], beta: float, draw: InputWeightDraw = "uniform") -> "RVFLNet":
        """A network with D drawn from ``rng`` in ``weight_range`` and W = 0.

        ``draw``: ``uniform``, D ~ U(weight_range) i.i.d. (row by row); ``stratified``, each input's
        row of D one value per stratum of the range (:func:`stratified_uniform`).

        Raises:
            ValueError: ``low < high`` does not hold, or ``draw`` is neither.
        """
        low, high = _checked_range(weight_range)
        if draw == "uniform":
            d = rng.uniform(low, high, size=(n_inputs, n_neurons))
        elif draw == "stratified":
            d = stratified_uniform(rng, n_inputs, n_neurons, (low, high))
        else:
            raise ValueError(f"input weight draw must be 'uniform' or 'stratified', got {draw!r}")
        return RVFLNet(d, kappa, beta)

    def hidden(self, x: Sequence[float]) -> np.ndarray:
        """S(D^T kappa x), shape (n_neurons,)."""
        return bipolar_sigmoid(self.input_weights.T @ (self.kappa * np.asarray(x, dtype=float)), self.beta)

    def __call__(self, x: Sequence[float]) -> float:
        """y = W^T S(D^T kappa x)."""
        return float(self.output_weights @ self.hidden(x))
