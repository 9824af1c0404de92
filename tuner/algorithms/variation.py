"""Variation operators of the PISA variator, on genes in the unit box ``[0, 1]``.

SBX crossover and polynomial mutation in PISA's bounded *symmetric* form: the
nearer box wall limits the spread on both sides, so children always stay in
bounds.  The ``*_value`` functions take the uniform random number explicitly
(for hand-worked tests); :func:`variate` draws them from a numpy Generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class VariationParams:
    """The paper's Table IV; probabilities per individual (pair) and per variable."""

    p_var_swap: float = 0.0
    p_indiv_mut: float = 1.0
    p_var_mut: float = 0.1
    p_indiv_recomb: float = 1.0
    p_var_recomb: float = 1.0
    eta_mut: float = 20.0
    eta_recomb: float = 15.0

    def __post_init__(self) -> None:
        for name in ("p_var_swap", "p_indiv_mut", "p_var_mut", "p_indiv_recomb", "p_var_recomb"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {getattr(self, name)!r}")
        for name in ("eta_mut", "eta_recomb"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")


def sbx_value(xa: float, xb: float, u: float, eta: float) -> tuple[float, float]:
    """SBX children of one variable for uniform draw ``u``; the lower parent's child first."""
    y1, y2 = min(xa, xb), max(xa, xb)
    spread = y2 - y1
    if spread > 0:
        beta = 1.0 + 2.0 * min(y1, 1.0 - y2) / spread
        u = u * (1.0 - 0.5 * beta ** -(eta + 1.0))
    if u <= 0.5:
        beta_q = (2.0 * u) ** (1.0 / (eta + 1.0))
    else:
        beta_q = (0.5 / (1.0 - u)) ** (1.0 / (eta + 1.0))
    low = 0.5 * (y1 + y2 - beta_q * spread)
    high = 0.5 * (y1 + y2 + beta_q * spread)
    return (low, high) if xa <= xb else (high, low)


def mutation_value(x: float, u: float, eta: float) -> float:
    """Polynomially mutated value of ``x`` for uniform draw ``u``."""
    dmax = min(x, 1.0 - x)
    power = 1.0 / (eta + 1.0)
    rest = (1.0 - dmax) ** (eta + 1.0)
    if u < 0.5:
        delta = (2.0 * u + (1.0 - 2.0 * u) * rest) ** power - 1.0
    else:
        delta = 1.0 - (2.0 * (1.0 - u) + 2.0 * (u - 0.5) * rest) ** power
    return float(np.clip(x + np.clip(delta, -dmax, dmax), 0.0, 1.0))


def variate(parents: np.ndarray, rng: np.random.Generator, params: VariationParams = VariationParams()) -> np.ndarray:
    """Children of ``parents`` (rows, unit box), paired (0,1), (2,3), ...; an odd last one is only mutated."""
    children = np.array(parents, dtype=float)
    n, dim = children.shape
    for i in range(0, n - 1, 2):
        if rng.random() > params.p_indiv_recomb:
            continue
        a, b = children[i], children[i + 1]
        if params.p_var_swap > 0:
            swap = rng.random(dim) < params.p_var_swap
            a[swap], b[swap] = b[swap].copy(), a[swap].copy()
        if params.p_var_recomb > 0:
            for j in np.flatnonzero(rng.random(dim) < params.p_var_recomb):
                a[j], b[j] = sbx_value(a[j], b[j], rng.random(), params.eta_recomb)
    for child in children:
        if params.p_var_mut > 0 and rng.random() <= params.p_indiv_mut:
            for j in np.flatnonzero(rng.random(dim) < params.p_var_mut):
                child[j] = mutation_value(child[j], rng.random(), params.eta_mut)
    return np.clip(children, 0.0, 1.0)
