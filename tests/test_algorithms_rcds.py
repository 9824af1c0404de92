"""RCDS: outlier test, line search (bracketing, point reuse, fit), Powell loop, knob scan, adapter."""

from __future__ import annotations

import numpy as np
import pytest

from tuner.algorithms import RCDS, KnobScan, Problem
from tuner.algorithms.linesearch import Evaluator, bracket, fit_minimum, linescan, outlier1d


def drive(search, f):
    """Run a unit-box search generator with objective ``f``; return (result, asked points)."""
    asked = []
    try:
        x = next(search)
        while True:
            asked.append(np.array(x))
            x = search.send(f(x))
    except StopIteration as stop:
        return stop.value, asked


def run(opt, f):
    while not opt.done:
        x = opt.ask()
        opt.tell([[f(x[0])]])
    return opt.best()


# ---------------------------------------------------------------- outlier1d

def test_outlier1d_flags_a_high_and_a_low_outlier_only():
    assert outlier1d([0.0, 0.1, 0.2, 0.3, 0.4, 5.0]).tolist() == [5]
    assert outlier1d([0.1, -5.0, 0.0, 0.2, 0.3, 0.4]).tolist() == [1]
    assert outlier1d(np.linspace(0, 1, 8)).size == 0
    # two big jumps in the upper tail: everything above the first (outermost-scan rule) goes
    assert outlier1d([0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 3.0, 9.0]).tolist() == [8]


def test_outlier1d_needs_five_residuals():
    with pytest.raises(ValueError, match="at least 5"):
        outlier1d([0.0, 1.0, 2.0])


# ---------------------------------------------------------------- parabola fit

def test_fit_minimum_exact_parabola_and_single_outlier():
    a = np.linspace(-0.2, 0.3, 7)
    f = 2 * (a - 0.07) ** 2 + 1
    assert fit_minimum(a, f, 0.1)[0] == pytest.approx(0.07)
    g = f.copy()
    g[1] += 1.0
    plain = np.polyfit(a, g, 2)
    assert abs(-plain[1] / (2 * plain[0]) - 0.07) > 0.03  # the outlier would move a plain fit
    assert fit_minimum(a, g, 0.1)[0] == pytest.approx(0.07)
    g[5] += 1.0
    assert fit_minimum(a, g, 0.1) is None  # two outliers: no fit


def test_fit_minimum_stays_in_window_around_best_point():
    a = np.linspace(0, 1, 11)
    f = -(a - 0.5) ** 2  # opens downward: the fit has no minimum
    alpha, _ = fit_minimum(a, f, 0.1, window=2.0)
    assert alpha in (pytest.approx(0.0), pytest.approx(0.2))


# ---------------------------------------------------------------- bracketing

def test_bracket_ends_lie_three_sigma_above_best():
    noise = 1e-3
    f = lambda x: float((x[0] - 0.5) ** 2)
    ev = Evaluator()
    (xb, fb, a_lo, a_hi, pts), asked = drive(bracket(ev, np.array([0.3]), f([0.3]), np.array([1.0]), 0.02, noise), f)
    assert a_lo < 0 < a_hi
    assert f(xb + a_hi) > fb + 3 * noise and f(xb + a_lo) > fb + 3 * noise
    assert [a for a, _ in pts] == sorted(a for a, _ in pts) and len(pts) == len(asked) + 1


def test_bracket_does_not_leave_the_box():
    f = lambda x: float(-x[0])  # keeps improving towards the upper wall
    (xb, _, a_lo, a_hi, _), asked = drive(bracket(Evaluator(), np.array([0.9]), -0.9, np.array([1.0]), 0.02, 0.0), f)
    assert all(0 <= x[0] <= 1 for x in asked)
    assert xb[0] <= 1 and xb[0] + a_hi <= 1 + 1e-12


# ---------------------------------------------------------------- line scan

def test_linescan_reuses_bracket_points_by_position():
    """Known points are matched by their *position* alpha (Xopt/Python port match by value)."""
    f = lambda x: float(3 * (x[0] - 0.52) ** 2 + 10.0)  # values near 10, far outside [a_lo, a_hi]
    x0 = np.array([0.5])
    known = [(a, f(x0 + a)) for a in (-0.1, 0.01, 0.1)]
    (x1, f1), asked = drive(linescan(Evaluator(), x0, known[1][1], np.array([1.0]), -0.1, 0.1, known), f)
    asked_alpha = sorted(round(float(x[0] - 0.5), 6) for x in asked)
    # grid -0.1..0.1 in steps of 0.04; -0.1, 0.02 and 0.1 lie within 0.02 of a known point
    assert asked_alpha == [-0.06, -0.02, 0.06]
    assert x1[0] == pytest.approx(0.52)  # the 3 reused and 3 new points enter the fit
    assert f1 == pytest.approx(10.0)


def test_linescan_rejects_an_outlier_in_the_scan():
    true = lambda x: float((x[0] - 0.43) ** 2)
    spike = lambda x: true(x) + (0.05 if abs(x[0] - 0.364) < 1e-6 else 0.0)  # second grid point
    x0 = np.array([0.3])
    (x1, _), asked = drive(linescan(Evaluator(), x0, true(x0), np.array([1.0]), 0.0, 0.32, [(0.0, true(x0))]), spike)
    a = np.array([0.3] + [x[0] for x in asked])
    plain = np.polyfit(a, [spike([v]) for v in a], 2)
    assert abs(-plain[1] / (2 * plain[0]) - 0.43) > 0.01  # without rejection the fit would be off
    assert x1[0] == pytest.approx(0.43, abs=1e-9)


def test_linescan_falls_back_to_best_point_without_enough_valid_points():
    f = lambda x: float((x[0] - 0.95) ** 2)
    x0 = np.array([0.9])
    # the range runs past the wall: 4 of 6 grid points are valid, too few for a fit
    (x1, f1), asked = drive(linescan(Evaluator(), x0, f(x0), np.array([1.0]), -0.05, 0.2, []), f)
    assert len(asked) == 4 and x1[0] == pytest.approx(0.95) and f1 == pytest.approx(0.0)


# ---------------------------------------------------------------- full RCDS

def rotated_quadratic(seed, n=6, noise=1e-3, cond=100.0):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    hess = q @ np.diag(np.logspace(0, -np.log10(cond), n)) @ q.T
    x_star = rng.uniform(-0.4, 0.4, n)
    excess = lambda x: float((x - x_star) @ hess @ (x - x_star))
    return excess, lambda x: excess(x) + 1.0 + noise * rng.normal(), hess


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rcds_minimises_noisy_rotated_quadratic(seed):
    excess, noisy, _ = rotated_quadratic(seed)
    problem = Problem.symmetric(np.ones(6))
    start = excess(np.zeros(6))
    x, _ = run(RCDS(problem, np.zeros(6), noise=1e-3, max_eval=600), noisy)
    assert excess(x[0] if x.ndim > 1 else x) < 0.02 * start + 3e-3


def test_rcds_with_conjugate_directions_converges_in_one_pass():
    excess, noisy, hess = rotated_quadratic(7, noise=1e-4)
    _, vectors = np.linalg.eigh(hess)
    problem = Problem.symmetric(np.ones(6))
    opt = RCDS(problem, np.zeros(6), directions=vectors[:, ::-1], noise=1e-4, max_iter=1)
    x, _ = run(opt, noisy)
    assert excess(x) < 1e-3 * excess(np.zeros(6)) + 1e-3
    assert opt.n_evaluations < 6 * 14


# ---------------------------------------------------------------- knob scan

def test_knob_scan_one_pass_finds_separable_minimum():
    rng = np.random.default_rng(5)
    curv = np.array([4.0, 2.0, 1.0, 0.5])
    x_star = np.array([0.3, -0.2, 0.25, -0.1])
    noise = 2e-3
    f = lambda x: float(curv @ (x - x_star) ** 2) + 1 + noise * rng.normal()
    problem = Problem.symmetric(np.ones(4))
    steps = 0.05 * np.ones(4)
    opt = KnobScan(problem, np.zeros(4), steps, noise=noise)
    x, _ = run(opt, f)
    assert np.abs(x - x_star).max() < 0.05
    assert opt.n_evaluations >= 4 * 6


def test_knob_scan_range_follows_noise():
    """Each side stops at the first point n_sigma * noise above the lowest value."""
    f = lambda x: float((x[0] - 0.5) ** 2)
    problem = Problem([0.0], [1.0])
    for noise, expected_hi in ((0.0, 0.8), (0.02, 0.9)):  # 0.8: extended to 6 points
        asked = []
        opt = KnobScan(problem, [0.5], [0.1], noise=noise, n_sigma=5.0)
        while not opt.done:
            x = opt.ask()
            asked.append(x[0, 0])
            opt.tell([[f(x[0])]])
        assert max(asked) == pytest.approx(expected_hi)
        assert opt.best()[0][0] == pytest.approx(0.5)


# ---------------------------------------------------------------- ask/tell adapter

def test_adapter_repeats_ask_and_refuses_bad_tell_without_changing_state():
    opt = RCDS(Problem.symmetric([1.0, 1.0]), [0.0, 0.0], noise=0.01)
    first = opt.ask()
    assert first.shape == (1, 2) and np.array_equal(first, opt.ask())
    for bad in ([[np.nan]], [[1.0, 2.0]], [[1.0], [2.0]]):
        with pytest.raises(ValueError):
            opt.tell(bad)
    assert opt.n_evaluations == 0 and np.array_equal(first, opt.ask())
    opt.tell([[1.0]])
    assert opt.n_evaluations == 1 and opt.summary()["evaluations"] == 1


def test_constructors_refuse_bad_arguments():
    problem = Problem.symmetric([1.0, 1.0])
    with pytest.raises(ValueError, match="inside the problem bounds"):
        RCDS(problem, [2.0, 0.0])
    with pytest.raises(ValueError, match="directions"):
        RCDS(problem, [0.0, 0.0], directions=np.ones((3, 2)))
    with pytest.raises(ValueError, match="steps"):
        KnobScan(problem, [0.0, 0.0], [0.1])
    with pytest.raises(ValueError, match="one objective"):
        RCDS(Problem.symmetric([1.0], n_obj=2), [0.0])
    with pytest.raises(ValueError, match="lower >= upper"):
        Problem([0.0, 1.0], [1.0, 1.0])
