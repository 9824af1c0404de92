"""Objectives of many gene rows at once: the paper's averaging rule and the orbit sum, vectorised.

Same rule as :func:`tuner.algorithms.measurement.measure_beam_size` (tested
equal on the same readings): average the readings within ``window`` of each
set's minimum; a set with fewer than ``min_good`` such readings is replaced by a
fresh one, at most ``max_retries`` times, the last set then being accepted.
Here every row's first set is read before any retry set, so the random stream
is consumed in a different order than row-by-row calls would.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from tuner.algorithms import measure_beam_size, orbit_objective


def window_means(readings: np.ndarray, window: float, min_good: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``readings`` (k x n): mean of the readings within ``window`` of the row minimum, and
    whether fewer than ``min_good`` qualified."""
    good = readings - readings.min(axis=1, keepdims=True) <= window * (1 + 1e-9)
    count = good.sum(axis=1)
    return np.where(good, readings, 0.0).sum(axis=1) / count, count < min_good


def measured_sizes(sizes: np.ndarray, read: Callable[[float, int], np.ndarray],
                   measurement: dict[str, Any]) -> np.ndarray:
    """Measured beam size [m] of every true size in ``sizes`` [m]; ``read(size, n)`` gives n readings."""
    n, window, min_good = int(measurement["n_readings"]), measurement["window"], measurement["min_good"]
    means, flagged = window_means(np.stack([read(s, n) for s in sizes]), window, min_good)
    for _ in range(int(measurement["max_retries"])):
        rows = np.flatnonzero(flagged)
        if rows.size == 0:
            break
        means[rows], flagged[rows] = window_means(np.stack([read(sizes[i], n) for i in rows]), window, min_good)
    return means


def check_measurement(measurement: dict[str, Any]) -> None:
    """Raise ValueError, as the row-by-row rule would, for settings it refuses."""
    measure_beam_size(lambda n: np.ones(n), **measurement)


def orbit_sums(readings: np.ndarray, target: Any = None) -> np.ndarray:
    """Sum of squares of each row of undulator readings (k x 3) relative to ``target`` [m^2]."""
    if not np.all(np.isfinite(readings)):
        raise ValueError("orbit readings must be finite")
    orbit_objective(readings[0], target)  # validates the target's shape and values once
    t = 0.0 if target is None else np.asarray(target, dtype=float).ravel()
    return np.sum((readings - t) ** 2, axis=1)
