"""Fronts, epsilon indicator, power-law fit and the majority-of-joint-front comparison."""

from __future__ import annotations

import numpy as np
import pytest

from tuner.algorithms import (
    epsilon_indicator,
    joint_front_counts,
    majority_comparison,
    non_dominated,
    power_law_fit,
    wilson_interval,
)


def test_non_dominated_keeps_equal_points():
    pts = [(1, 3), (2, 2), (3, 1), (2, 3), (2, 2)]
    assert non_dominated(pts).tolist() == [True, True, True, False, True]


def test_epsilon_indicator_worked_vectors():
    assert epsilon_indicator([(1, 2), (2, 1)], [(2, 2)]) == pytest.approx(1.0)
    assert epsilon_indicator([(2, 2)], [(1, 2), (2, 1)]) == pytest.approx(2.0)
    a, b = [(1, 4), (2, 2), (4, 1)], [(1.5, 4), (3, 3), (4, 1.2)]
    assert epsilon_indicator(a, b) == pytest.approx(1.0)
    assert epsilon_indicator(b, a) == pytest.approx(1.5)
    assert epsilon_indicator(a, a) == pytest.approx(1.0)


def test_epsilon_indicator_refuses_non_positive_values():
    with pytest.raises(ValueError, match="strictly positive"):
        epsilon_indicator([(0, 1)], [(1, 1)])
    with pytest.raises(ValueError, match="same number"):
        epsilon_indicator([(1, 1)], [(1, 1, 1)])


def test_power_law_fit_recovers_exponent_in_paper_coordinates():
    x = np.linspace(0.5, 3.0, 9)
    y = 2.5 * x ** -0.7
    size, orbit = x * y, y / x  # x = sqrt(size/orbit), y = sqrt(size*orbit)
    a, b = power_law_fit(size, orbit)
    assert (a, b) == (pytest.approx(2.5), pytest.approx(-0.7))
    with pytest.raises(ValueError, match="distinct"):
        power_law_fit([1.0, 2.0], [1.0, 2.0])


def test_joint_front_counts_and_ties():
    a = [(1, 4), (2, 2), (5, 5)]
    b = [(2, 2), (4, 1), (3, 3)]
    assert joint_front_counts(a, b) == (2, 2)  # (2,2) from both counts for both
    assert joint_front_counts([(1, 1)], b) == (1, 0)


def test_wilson_interval_by_hand():
    lo, hi = wilson_interval(7, 10)
    assert (lo, hi) == (pytest.approx(0.3968, abs=1e-4), pytest.approx(0.8922, abs=1e-4))
    assert wilson_interval(0, 5)[0] == 0.0
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_majority_comparison_records_wins_losses_ties():
    trials = [([(1, 1)], [(2, 2)]), ([(2, 2)], [(1, 1)]), ([(1, 2)], [(2, 1)]), ([(1, 2), (2, 1)], [(3, 3)])]
    out = majority_comparison(trials)
    assert (out["wins"], out["losses"], out["ties"], out["trials"]) == (2, 1, 1, 4)
    assert out["fraction"] == 0.5 and out["ci"] == list(wilson_interval(2, 4))
