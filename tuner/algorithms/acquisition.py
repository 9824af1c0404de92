"""Acquisition functions of Bayesian optimisation."""

from __future__ import annotations

import math

import numpy as np
from scipy.special import erfcx, log_ndtr

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)


def log_expected_improvement(mean: np.ndarray, std: np.ndarray, best: float) -> np.ndarray:
    """``log E[max(best - f, 0)]`` for ``f ~ N(mean, std^2)`` (minimisation), accurate far into the tail."""
    z = (best - mean) / std
    # E = std * h(z), h(z) = z Phi(z) + phi(z) = phi(z) (1 + z sqrt(pi/2) erfcx(-z/sqrt2))
    out = np.empty_like(z)
    high = z > -1.0
    zh = z[high]
    out[high] = np.log(zh * np.exp(log_ndtr(zh)) + np.exp(-0.5 * zh * zh - LOG_SQRT_2PI))
    zl = np.maximum(z[~high], -1e6)
    out[~high] = -0.5 * zl * zl - LOG_SQRT_2PI + np.log1p(zl * math.sqrt(math.pi / 2) * erfcx(-zl / math.sqrt(2)))
    return out + np.log(std)
