"""Setpoint limits and step splitting."""

from __future__ import annotations

import numpy as np
import pytest

from tuner.daemon.safety import Limits, UnsafeMove


@pytest.fixture
def limits() -> Limits:
    return Limits.from_groups([(["K1", "K2"], -100.0, 100.0, 10.0), (["S1"], -0.5, 0.5, 0.05)])


def test_small_move_is_one_write(limits):
    steps = limits.plan(np.zeros(3), np.array([5.0, -5.0, 0.01]))
    assert len(steps) == 1 and np.allclose(steps[0], [5, -5, 0.01])


def test_large_move_is_split_into_steps_within_max_step(limits):
    current = np.array([0.0, 50.0, 0.0])
    target = np.array([95.0, 40.0, -0.2])
    steps = limits.plan(current, target)
    assert len(steps) == 10  # 95 / 10 rounds up
    previous = current
    for step in steps:
        assert np.all(np.abs(step - previous) <= limits.max_step + 1e-12)
        limits.check(step)
        previous = step
    assert np.array_equal(steps[-1], target)


def test_no_move_means_no_write(limits):
    assert limits.plan(np.ones(3) * 0.1, np.ones(3) * 0.1) == []


@pytest.mark.parametrize(
    "target, words",
    [
        ([101.0, 0.0, 0.0], "K1=101 is outside its limits [-100, 100]"),
        ([0.0, 0.0, -0.6], "S1=-0.6 is outside"),
        ([0.0, np.nan, 0.0], "not finite for ['K2']"),
        ([0.0, 0.0], "shape (2,)"),
    ],
)
def test_unsafe_targets_are_refused_with_reason(limits, target, words):
    with pytest.raises(UnsafeMove) as info:
        limits.plan(np.zeros(3), np.array(target))
    assert words in str(info.value)


def test_current_setting_outside_limits_is_refused(limits):
    with pytest.raises(UnsafeMove, match="current setting K2=200"):
        limits.plan(np.array([0.0, 200.0, 0.0]), np.zeros(3))


def test_bad_limits_are_refused():
    with pytest.raises(ValueError, match="low >= high"):
        Limits.from_groups([(["K1"], 1.0, 1.0, 0.1)])
    with pytest.raises(ValueError, match="max_step <= 0"):
        Limits.from_groups([(["K1"], -1.0, 1.0, 0.0)])
