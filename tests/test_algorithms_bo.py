"""The Gaussian process against hand-worked values, and BO's trust region, convergence and lost settings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import approx_fprime
from scipy.stats import norm

from tuner.algorithms import BO, LOST, Problem
from tuner.algorithms.acquisition import log_expected_improvement
from tuner.algorithms.gp import GP, Hyper


def test_gp_two_points_match_the_hand_worked_posterior_and_likelihood():
    # x = 0, 1; y = 0, 1 -> standardised z = -1, +1 (offset 0.5, scale 0.5); l = 1, variance 1, noise 0.05 -> 0.1^2
    gp = GP(np.array([[0.0], [1.0]]), np.array([0.0, 1.0]), noise=0.05, hyper=Hyper(np.array([1.0]), 1.0))
    s = 0.1**2 + 1e-6
    k = (1 + math.sqrt(5) + 5 / 3) * math.exp(-math.sqrt(5))  # Matern-5/2 at r = 1: 0.523994
    assert k == pytest.approx(0.523994, abs=1e-6)
    even, odd = 1 + s + k, 1 + s - k  # eigenvalues of K for (1, 1) and (1, -1); z lies along (1, -1)
    mean, var = gp.predict(np.array([[0.0], [0.5]]))
    assert mean[0] == pytest.approx(0.5 + 0.5 * (k - 1) / odd, rel=1e-9)  # 0.010289
    assert mean[1] == pytest.approx(0.5, abs=1e-12)  # halfway, by symmetry
    quad0 = (1 + k) ** 2 / 2 / even + (1 - k) ** 2 / 2 / odd  # k*^T K^-1 k* with k* = (1, k)
    assert var[0] == pytest.approx(0.25 * (1 - quad0), rel=1e-9)
    lml = -0.5 * 2 / odd - 0.5 * math.log(even * odd) - math.log(2 * math.pi)
    assert gp.log_marginal_likelihood() == pytest.approx(lml, rel=1e-12)


def test_gp_gradient_and_fit():
    rng = np.random.default_rng(3)
    x = rng.random((25, 3))
    y = np.sin(4 * x[:, 0]) + 0.1 * x[:, 1] + 0.05 * rng.normal(size=25)
    gp = GP(x, y, 0.05)
    theta = np.log([0.3, 1.2, 2.0, 0.8])
    grad = gp._lml_and_grad(theta)[1]
    assert np.allclose(grad, approx_fprime(theta, lambda t: gp._lml_and_grad(t)[0], 1e-6), rtol=1e-4, atol=1e-4)
    before = gp.log_marginal_likelihood()
    gp.fit()
    assert gp.log_marginal_likelihood() > before
    ls = gp.hyper.lengthscales
    assert ls[0] < ls[2] and ls[0] < ls[1]  # the only wiggly input gets the shortest length scale


def test_log_expected_improvement_matches_the_closed_form_and_stays_finite_in_the_tail():
    mean, std = np.array([0.0, 0.5, 2.0, 4.0]), np.array([1.0, 0.3, 1.0, 0.5])
    z = (0.5 - mean) / std
    direct = np.log(std * (z * norm.cdf(z) + norm.pdf(z)))
    assert np.allclose(log_expected_improvement(mean, std, 0.5), direct, rtol=1e-10)
    tail = log_expected_improvement(np.array([30.0, 40.0]), np.array([1.0, 1.0]), 0.0)
    assert np.all(np.isfinite(tail)) and tail[1] < tail[0] < -400


def quadratic(x, centre):
    return 1.0 + float(np.sum((x - centre) ** 2))


def run(opt, f, rng, noise, n):
    for _ in range(n):
        if opt.done:
            break
        x = opt.ask()[0]
        value = f(x)
        opt.tell([[value if math.isinf(value) else value + noise * rng.normal()]])


def test_every_proposal_lies_in_the_trust_region_about_the_incumbent():
    problem = Problem.symmetric([1.0, 2.0, 3.0])
    centre = np.array([0.3, -0.5, 1.0])
    opt = BO(problem, np.zeros(3), noise=0.01, rng=np.random.default_rng(1), n_init=3, max_eval=25,
              n_candidates=256)
    rng = np.random.default_rng(2)
    run(opt, lambda x: quadratic(x, centre), rng, 0.01, 4)
    for _ in range(15):
        x = opt.ask()[0]
        lo, hi = opt.trust_region()
        incumbent = opt._incumbent[0]
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        u_lo, u_hi = problem.to_unit(lo), problem.to_unit(hi)
        assert np.all(u_lo <= incumbent + 1e-12) and np.all(incumbent <= u_hi + 1e-12)
        assert np.all(u_hi - u_lo <= opt.length_max * 4.0 + 1e-12)  # per-gene side at most 4x the mean side
        opt.tell([[quadratic(x, centre) + 0.01 * rng.normal()]])


def test_bo_finds_the_minimum_of_a_noisy_quadratic():
    problem = Problem.symmetric([1.0, 1.0, 1.0, 1.0])
    centre = np.array([0.4, -0.3, 0.2, 0.5])
    opt = BO(problem, np.zeros(4), noise=0.02, rng=np.random.default_rng(4), max_eval=40, n_candidates=256)
    run(opt, lambda x: quadratic(x, centre), np.random.default_rng(5), 0.02, 40)
    x, f = opt.best()
    assert np.linalg.norm(x - centre) < 0.2 and quadratic(x, centre) < 1.04
    assert opt.summary()["evaluations"] == opt.n_evaluations <= 40


def test_bo_avoids_a_region_that_lost_the_beam():
    problem = Problem.symmetric([1.0, 1.0])
    centre = np.array([0.5, 0.5])
    lost_region = np.array([-0.6, -0.6])

    def f(x):
        return LOST if np.linalg.norm(x - lost_region) < 0.45 else quadratic(x, centre)

    opt = BO(problem, np.array([-0.2, -0.2]), noise=0.01, rng=np.random.default_rng(6), n_init=4, length_init=0.8, length_max=0.8,
             max_eval=30, n_candidates=256)
    rng = np.random.default_rng(7)
    asked, lengths = [], []
    for _ in range(30):
        if opt.done:
            break
        x = opt.ask()[0]
        asked.append(x)
        before = opt.length
        value = f(x)
        opt.tell([[value if math.isinf(value) else value + 0.01 * rng.normal()]])
        if math.isinf(value):
            lengths.append((before, opt.length))
    assert opt.summary()["lost"] == len(lengths) >= 1  # the design reaches into the lost region
    assert all(after == before / 2 for before, after in lengths)
    x, _ = opt.best()
    assert np.linalg.norm(x - centre) < 0.2
    lost_points = [problem.to_unit(a) for a in asked if math.isinf(f(a))]
    assert len(lost_points) < len(asked) // 3


def test_bo_contract_and_bad_input():
    problem = Problem.symmetric([1.0, 1.0])
    opt = BO(problem, np.zeros(2), noise=0.1, max_eval=3)
    first = opt.ask()
    assert np.array_equal(first, np.zeros((1, 2))) and np.array_equal(first, opt.ask())
    with pytest.raises(ValueError, match="finite"):
        opt.tell([[math.nan]])
    with pytest.raises(ValueError, match="shape"):
        opt.tell([[1.0, 2.0]])
    assert opt.n_evaluations == 0
    for _ in range(3):
        opt.ask()
        opt.tell([[1.0]])
    assert opt.done and opt.summary()["algorithm"] == "bo"
    with pytest.raises(RuntimeError):
        opt.ask()
    with pytest.raises(ValueError, match="inside the problem bounds"):
        BO(problem, np.array([2.0, 0.0]))
    with pytest.raises(ValueError, match="acquisition"):
        BO(problem, np.zeros(2), acquisition="pi")
    with pytest.raises(ValueError, match="one objective"):
        BO(Problem.symmetric([1.0, 1.0], n_obj=2), np.zeros(2))
