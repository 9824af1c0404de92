"""Noise-robust objectives: the paper's beam-size averaging rule and the orbit objective.

The beam-size monitor has a Gaussian core plus a high-side tail.  Following
the paper, a measurement takes ``n_readings`` readings and averages only those
within ``window`` of the smallest one; if fewer than ``min_good`` readings
qualify, a fresh set is taken, at most ``max_retries`` times, after which the
last set is accepted and flagged.  The functions take a callable
``read_n(n) -> readings`` so that the daemon (over Channel Access) and the
studies (in-process) share exactly the same rule.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Defaults of the averaging rule; ``min_good`` is our choice (at least half), the paper does not give it.
N_READINGS = 10
WINDOW = 4e-6
MIN_GOOD = 5
MAX_RETRIES = 3


@dataclass(frozen=True)
class Measurement:
    """One averaged beam-size measurement.

    Attributes:
        mean: average of the accepted readings [m].
        stderr: standard error of that average [m] (NaN if only one reading was accepted).
        n_used: number of readings averaged.
        n_sets: number of reading sets taken (1 + retries).
        flagged: True if the last set still had fewer than ``min_good`` good readings.
    """

    mean: float
    stderr: float
    n_used: int
    n_sets: int = 1
    flagged: bool = False


def average_beam_size(readings: Any, window: float = WINDOW, min_good: int = MIN_GOOD) -> Measurement:
    """Average the readings within ``window`` [m] of the set's minimum.

    ``flagged`` is set when fewer than ``min_good`` readings qualify.

    Raises:
        ValueError: empty or non-finite readings, negative window, ``min_good < 1``.
    """
    values = np.asarray(readings, dtype=float).ravel()
    if values.size == 0 or not np.all(np.isfinite(values)):
        raise ValueError("beam-size readings must be a non-empty set of finite numbers")
    if not window >= 0:
        raise ValueError(f"window must be >= 0 m, got {window!r}")
    if int(min_good) != min_good or min_good < 1:
        raise ValueError(f"min_good must be a positive integer, got {min_good!r}")
    good = values[values - values.min() <= window * (1 + 1e-9)]  # inclusive despite rounding
    n = good.size
    stderr = float(good.std(ddof=1) / np.sqrt(n)) if n > 1 else float("nan")
    return Measurement(float(good.mean()), stderr, n, 1, n < min_good)


def measure_beam_size(
    read_n: Callable[[int], Any],
    n_readings: int = N_READINGS,
    window: float = WINDOW,
    min_good: int = MIN_GOOD,
    max_retries: int = MAX_RETRIES,
) -> Measurement:
    """Measure the beam size by the averaging rule, retrying with fresh sets.

    Args:
        read_n: returns ``n`` fresh beam-size readings [m].
        n_readings: readings per set.
        window: acceptance window above the set's minimum [m].
        min_good: fewest readings within the window for a set to be accepted.
        max_retries: fresh sets taken at most after the first; then the last set is accepted, flagged.
    """
    if int(n_readings) != n_readings or n_readings < min_good:
        raise ValueError(f"n_readings must be an integer >= min_good ({min_good}), got {n_readings!r}")
    if int(max_retries) != max_retries or max_retries < 0:
        raise ValueError(f"max_retries must be a non-negative integer, got {max_retries!r}")
    for attempt in range(int(max_retries) + 1):
        readings = np.asarray(read_n(int(n_readings)), dtype=float).ravel()
        if readings.size != n_readings:
            raise ValueError(f"read_n({n_readings}) returned {readings.size} readings")
        result = average_beam_size(readings, window, min_good)
        if not result.flagged:
            break
    return Measurement(result.mean, result.stderr, result.n_used, attempt + 1, result.flagged)


def orbit_objective(readings: Any, target: Any = None) -> float:
    """Sum of squares of the undulator BPM readings relative to ``target`` [m^2].

    Args:
        readings: vertical orbit at the undulator BPMs [m].
        target: target orbit at the same BPMs [m]; ``None`` means zero.
    """
    y = np.asarray(readings, dtype=float).ravel()
    t = np.zeros_like(y) if target is None else np.asarray(target, dtype=float).ravel()
    if y.size == 0 or t.shape != y.shape:
        raise ValueError(f"orbit readings {y.shape} and target {t.shape} must be equal, non-empty")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(t))):
        raise ValueError("orbit readings and target must be finite")
    return float(np.sum((y - t) ** 2))
