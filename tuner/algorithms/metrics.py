"""Multi-objective metrics: fronts, the epsilon indicator, the power-law fit, the majority comparison."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np


def non_dominated(objectives: Any) -> np.ndarray:
    """Boolean mask of the rows not dominated by any other row (minimisation; equal rows all kept)."""
    f = np.atleast_2d(np.asarray(objectives, dtype=float))
    no_worse = np.all(f[:, None, :] <= f[None, :, :], axis=2)
    better = np.any(f[:, None, :] < f[None, :, :], axis=2)
    return ~np.any(no_worse & better, axis=0)


def epsilon_indicator(a: Any, b: Any) -> float:
    """Multiplicative epsilon ``I(A, B)``: the least factor ``e`` with every ``b`` weakly dominated by some ``a / e``.

    Formally ``max_b min_a max_i a_i / b_i``; ``<= 1`` means A weakly dominates B.

    Raises:
        ValueError: empty sets, mismatched objective counts, or non-positive values.
    """
    fa, fb = np.atleast_2d(np.asarray(a, dtype=float)), np.atleast_2d(np.asarray(b, dtype=float))
    if fa.size == 0 or fb.size == 0 or fa.shape[1] != fb.shape[1]:
        raise ValueError(f"need two non-empty sets with the same number of objectives, got {fa.shape} and {fb.shape}")
    if np.any(fa <= 0) or np.any(fb <= 0) or not (np.all(np.isfinite(fa)) and np.all(np.isfinite(fb))):
        raise ValueError("the multiplicative epsilon indicator needs finite, strictly positive objectives")
    ratios = np.max(fa[:, None, :] / fb[None, :, :], axis=2)
    return float(np.max(np.min(ratios, axis=0)))


def power_law_fit(size: Any, orbit: Any) -> tuple[float, float]:
    """Fit ``y = A x^b`` with ``x = sqrt(size / orbit)``, ``y = sqrt(size * orbit)`` (the paper's axes).

    Least squares on ``log y = log A + b log x``.  Returns ``(A, b)``.
    """
    s, o = np.asarray(size, dtype=float).ravel(), np.asarray(orbit, dtype=float).ravel()
    if s.shape != o.shape or np.any(s <= 0) or np.any(o <= 0):
        raise ValueError("size and orbit must be equal-length arrays of positive values")
    log_x, log_y = 0.5 * np.log(s / o), 0.5 * np.log(s * o)
    if np.unique(log_x).size < 2:
        raise ValueError("a power-law fit needs at least two points with distinct x")
    b, log_a = np.polyfit(log_x, log_y, 1)
    return float(math.exp(log_a)), float(b)


def joint_front_counts(front_a: Any, front_b: Any) -> tuple[int, int]:
    """How many of A's and of B's points lie on their joint non-dominated front.

    Identical points from both sets dominate neither other and count for both.
    """
    fa, fb = np.atleast_2d(np.asarray(front_a, dtype=float)), np.atleast_2d(np.asarray(front_b, dtype=float))
    mask = non_dominated(np.vstack([fa, fb]))
    return int(mask[: len(fa)].sum()), int(mask[len(fa):].sum())


def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (``z = 1.96``: 95 %)."""
    if trials <= 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials > 0, got {successes}/{trials}")
    p = successes / trials
    scale = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / scale
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / scale
    return max(0.0, centre - half), min(1.0, centre + half)


def majority_comparison(trials: Iterable[tuple[Any, Any]], z: float = 1.96) -> dict[str, Any]:
    """Fraction of paired trials in which A's points are the majority of the joint front.

    Args:
        trials: ``(front_a, front_b)`` objective arrays per trial (same seed for both).
        z: normal quantile of the Wilson interval.

    Returns:
        ``wins``, ``losses``, ``ties`` (equal counts), ``trials``, ``fraction`` (wins / trials)
        and ``ci`` (Wilson interval of the fraction).
    """
    wins = losses = ties = 0
    for front_a, front_b in trials:
        n_a, n_b = joint_front_counts(front_a, front_b)
        wins += n_a > n_b
        losses += n_a < n_b
        ties += n_a == n_b
    n = wins + losses + ties
    if n == 0:
        raise ValueError("no trials to compare")
    lo, hi = wilson_interval(wins, n, z)
    return {"wins": wins, "losses": losses, "ties": ties, "trials": n, "fraction": wins / n, "ci": [lo, hi]}
