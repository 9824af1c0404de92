"""Hessians of the vertical emittance and of the squared beam size with respect to the correctors.

Two estimates, both in physical corrector units (per unit^2):

* Gauss-Newton from a linear-response model whose emittance is
  ``|r0 + J dx|^2 + floor``: ``H = 2 J^T J`` (the default; exact for that model).
* Central finite differences of a reading (the emittance by default, or the
  squared beam size at the monitor), along a chosen set of step vectors (the
  full n x n matrix of n correctors or a projection onto a few directions):
  the check of the Gauss-Newton Hessian against the full ring, and the beam
  size's Hessian a knob set carries for Bayesian optimisation's prior.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np


class LinearModel(Protocol):
    """A model exposing its residual Jacobian (m x n_correctors)."""

    jacobian: np.ndarray


class EmittanceModel(Protocol):
    """A ring (or surrogate) whose correctors can be set and emittance and beam size read."""

    def correctors(self) -> np.ndarray: ...

    def set_correctors(self, values: np.ndarray) -> None: ...

    def vertical_emittance(self) -> float: ...

    def beam_size(self) -> float: ...


def vertical_emittance(model: EmittanceModel) -> float:
    """The model's vertical emittance [m rad]."""
    return float(model.vertical_emittance())


def squared_beam_size(model: EmittanceModel) -> float:
    """The square of the model's vertical beam size at the beam-size monitor [m^2]."""
    return float(model.beam_size()) ** 2


def gauss_newton_hessian(model: LinearModel) -> np.ndarray:
    """``2 J^T J`` from the model's residual Jacobian, symmetric by construction."""
    jac = np.asarray(model.jacobian, dtype=float)
    if jac.ndim != 2 or not np.all(np.isfinite(jac)):
        raise ValueError(f"model jacobian must be a finite 2-D array, got shape {jac.shape}")
    return 2.0 * jac.T @ jac


def emittance_function(model: EmittanceModel, reading: Callable[[EmittanceModel], float] = vertical_emittance
                       ) -> Callable[[np.ndarray], float]:
    """``f(dx)``: ``reading(model)`` (the vertical emittance [m rad]) with correctors at the current values plus ``dx``.

    The caller must restore the model with ``model.set_correctors(f.origin)``
    when done; :func:`finite_difference_hessian` does so.
    """
    origin = np.array(model.correctors(), dtype=float)

    def f(dx: np.ndarray) -> float:
        model.set_correctors(origin + dx)
        return reading(model)

    f.origin = origin  # type: ignore[attr-defined]
    return f


def directional_hessian(f: Callable[[np.ndarray], float], steps: np.ndarray) -> np.ndarray:
    """Central-difference estimate of ``S^T H S`` for step vectors ``S`` (columns, m x k).

    Diagonal: ``f(s_i) - 2 f(0) + f(-s_i)``; off-diagonal from the second
    difference along ``s_i + s_j``, minus the two diagonals, halved.
    Costs ``1 + k (k + 1)`` evaluations.
    """
    steps = np.asarray(steps, dtype=float)
    if steps.ndim != 2:
        raise ValueError(f"steps must be a 2-D array of column vectors, got shape {steps.shape}")
    f0 = f(np.zeros(steps.shape[0]))

    def second(d: np.ndarray) -> float:
        return f(d) - 2.0 * f0 + f(-d)

    k = steps.shape[1]
    out = np.empty((k, k))
    for i in range(k):
        out[i, i] = second(steps[:, i])
    for i in range(k):
        for j in range(i + 1, k):
            out[i, j] = out[j, i] = 0.5 * (second(steps[:, i] + steps[:, j]) - out[i, i] - out[j, j])
    return out


def finite_difference_hessian(model: EmittanceModel, steps: np.ndarray,
                              reading: Callable[[EmittanceModel], float] = vertical_emittance) -> np.ndarray:
    """Central-difference ``S^T H S`` of a reading (the model emittance) for step vectors ``S`` (m x k).

    With ``S = diag(h)`` entry (i, j) is ``H_ij h_i h_j``; with knob vectors
    times an amplitude ``a`` it is ``a^2`` times the curvature matrix in knob
    units.  The model's correctors are restored afterwards, even on error.
    """
    f = emittance_function(model, reading)
    try:
        return directional_hessian(f, steps)
    finally:
        model.set_correctors(f.origin)  # type: ignore[attr-defined]


def full_finite_difference_hessian(model: EmittanceModel, fd_steps: np.ndarray,
                                   reading: Callable[[EmittanceModel], float] = vertical_emittance) -> np.ndarray:
    """Full central-difference Hessian of a reading (the emittance: [m rad per unit^2]) with per-corrector
    steps ``fd_steps``.

    About ``n^2`` evaluations for ``n`` correctors: on the full ring a check, not for tests; on a surrogate
    (microseconds per evaluation) a fraction of a second.
    """
    fd_steps = np.asarray(fd_steps, dtype=float)
    projected = finite_difference_hessian(model, np.diag(fd_steps), reading)
    return projected / np.outer(fd_steps, fd_steps)
