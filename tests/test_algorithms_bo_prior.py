"""BO with the model prior (``prior_hessian``): the bowl's fit, the first proposal, robustness, and no prior as before."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from tuner.algorithms import BO, Problem
from tuner.algorithms.quadratic import Bowl, QuadraticGP, check_hessian

#: A non-diagonal positive definite Hessian (gene coordinates) for the tests' quadratics.
H = np.array([[2.0, 0.3, 0.0, 0.1], [0.3, 1.0, 0.2, 0.0], [0.0, 0.2, 0.5, 0.0], [0.1, 0.0, 0.0, 1.5]])

#: Proposals of BO without a prior on the problem of :func:`proposals`, computed with the code before the prior
#: existed (main at bf4a80e, the same numpy/scipy): without ``prior_hessian`` nothing may change.
BEFORE_DEFAULT = np.array(
    [[0.0, 0.0, 0.0],
     [0.04989385530352575, -0.5765242159366608, -0.05903736129403114],
     [-0.3503413498401642, 0.3769977703690528, 0.0557883989065886],
     [-0.06002701297402391, -0.2824123799800873, -0.16394089274108414],
     [0.3401589781045913, 0.4828161969780922, 0.1727592945098877],
     [0.27226830832660176, -0.39655935652554053, 0.02950815111398697],
     [0.2611518036574123, -0.7506831731647257, 0.163060138374567],
     [0.5170939475297927, -1.1032624781131748, 0.08518477715551853],
     [0.3673821005970237, -0.7290326844900852, 0.09328187694773071],
     [0.5562196755781768, -1.5290326844900852, 0.2932818769477308],
     [0.27098631262779227, -1.3781739622354512, 0.07271764185279606],
     [0.7673821005970236, -0.628879034891725, -0.0626762965694071],
     [0.48456899905577266, -0.6218766218051321, 0.1336258062161504],
     [0.4271338006481522, -0.5866038203239448, 0.11683539818041011]])
BEFORE_ARD_LCB = np.array(
    [[0.0, 0.0, 0.0],
     [0.04989385530352575, -0.5765242159366608, -0.05903736129403114],
     [-0.3503413498401642, 0.3769977703690528, 0.0557883989065886],
     [-0.06002701297402391, -0.2824123799800873, -0.16394089274108414],
     [0.3401589781045913, 0.4828161969780922, 0.1727592945098877],
     [0.13427476550036843, -1.9449923627278418, 0.2387925637057965],
     [0.19942760144256644, 1.4683637116996153, -0.10497531758608042],
     [0.4579250235282468, -0.5636344126580035, 0.1936596105460675],
     [0.04448704265292669, -0.5462873164586566, 0.44314881639316595],
     [0.924996400891394, -0.46189857032000736, -0.018963588663162168],
     [0.9073798425191391, -0.4938095841392087, 0.40745255715851125],
     [0.36374092445951445, -0.23051915434893333, 0.08830695024808966],
     [0.4916480127584206, -0.9172872371016823, 0.09300095043449508],
     [0.703182316500967, -1.2797488246184956, 0.00993282438792642]])


def proposals(**options):
    problem = Problem.symmetric([1.0, 2.0, 0.5])
    centre = np.array([0.4, -0.7, 0.1])
    opt = BO(problem, np.zeros(3), noise=0.02, rng=np.random.default_rng(11), n_candidates=128, max_eval=14, **options)
    rng = np.random.default_rng(12)
    out = []
    while not opt.done:
        x = opt.ask()[0]
        out.append(x)
        opt.tell([[1.0 + float(np.sum(((x - centre) / problem.upper) ** 2)) + 0.02 * rng.normal()]])
    return np.array(out)


@pytest.mark.parametrize(("options", "before"), [({}, BEFORE_DEFAULT),
                                                 ({"ard": True, "acquisition": "lcb", "prior_mean": "mean"},
                                                  BEFORE_ARD_LCB)])
def test_without_a_prior_the_proposals_are_those_of_the_code_before_it(options, before):
    np.testing.assert_allclose(proposals(**options), before, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(proposals(prior_hessian=None, **options), before, rtol=1e-9, atol=1e-12)


def quadratic_data(n, seed):
    rng = np.random.default_rng(seed)
    x = rng.random((n, 4))
    centre, offset, scale = np.array([0.3, 0.6, 0.55, 0.4]), 0.7, 5.0
    return x, offset + scale * np.einsum("ij,jk,ik->i", x - centre, H, x - centre), (offset, scale, centre)


def test_the_bowl_fit_recovers_offset_scale_and_centre_of_a_noiseless_quadratic():
    x, y, (offset, scale, centre) = quadratic_data(20, 0)
    gp = QuadraticGP(x, y, 0.0, H, Bowl(float(y[0]), 1.0, np.full(4, 0.5))).fit()
    bowl = gp.bowl
    assert bowl.offset == pytest.approx(offset, rel=1e-4)
    assert bowl.scale == pytest.approx(scale, rel=1e-4)
    np.testing.assert_allclose(bowl.centre, centre, atol=1e-4)
    mean, _ = gp.predict(np.vstack([centre, [0.9, 0.1, 0.2, 0.8]]))
    np.testing.assert_allclose(mean, [offset, bowl(scale * H / bowl.scale, [0.9, 0.1, 0.2, 0.8])[0]], rtol=1e-4)


def test_the_bowl_likelihood_gradient_matches_finite_differences():
    x, y, _ = quadratic_data(15, 1)
    gp = QuadraticGP(x, y + 0.05 * np.random.default_rng(2).normal(size=15), 0.05, H, Bowl(float(y[0]), 1.0, x[0]))
    theta = np.log([0.4, 0.3, 0.05])
    grad = gp._objective(theta)[1]
    assert np.allclose(grad, approx_fprime(theta, lambda t: gp._objective(t)[0], 1e-7), rtol=1e-4, atol=1e-4)


def first_proposal_errors(prior_hessian, seed, function=None):
    """Distance (unit box) from the first proposal after the design to the minimum of a quadratic of Hessian H."""
    problem = Problem.symmetric([1.0, 2.0, 0.5, 1.0])
    rng = np.random.default_rng(seed)
    minimum = rng.uniform(-0.3, 0.3, 4) * np.asarray(problem.upper)
    f = function or (lambda x: 0.2 + float((x - minimum) @ H @ (x - minimum)))
    opt = BO(problem, np.zeros(4), noise=1e-4, rng=np.random.default_rng(seed), prior_hessian=prior_hessian,
             n_init=6, output_power=1.0)
    for _ in range(7):
        x = opt.ask()[0]
        opt.tell([[f(x)]])
    x = opt.ask()[0]
    assert np.all(x >= problem.lower) and np.all(x <= problem.upper)
    return float(np.linalg.norm(problem.to_unit(x) - problem.to_unit(minimum))), opt.summary()


def test_with_a_right_prior_the_first_proposal_after_the_design_lies_near_the_minimum():
    with_prior, without = zip(*[(first_proposal_errors(H, seed)[0], first_proposal_errors(None, seed)[0])
                                for seed in range(8)])
    assert max(with_prior) < 0.05  # the box's diagonal is 2; the minimum lies up to 0.3 from the start
    assert np.median(with_prior) < 0.5 * np.median(without)
    summary = first_proposal_errors(H, 0)[1]["prior"]
    assert summary["used"] and summary["scale"] == pytest.approx(1.0, rel=1e-3)  # H is the true Hessian


def test_a_wrong_prior_falls_back_to_the_constant_mean_model():
    # a cone, not a bowl: the leave-one-out density prefers the constant-mean GP at the end
    problem = Problem.symmetric([1.0, 1.0, 1.0, 1.0])
    used = []
    for seed in range(4):
        rng = np.random.default_rng(seed)
        opt = BO(problem, np.zeros(4), noise=1e-3, rng=np.random.default_rng(seed), prior_hessian=[1.0, 100.0, 1.0, 0.01],
                 output_power=1.0, max_eval=25)
        centre = rng.uniform(-0.5, 0.5, 4)
        while not opt.done:
            x = opt.ask()[0]
            opt.tell([[1.0 + float(np.abs(np.sin(3 * (x - centre))).sum())]])
        used.append(opt.summary()["prior"]["used"])
    assert not any(used)


def test_a_right_bowl_is_kept_while_leave_one_out_cannot_judge_it():
    """8 genes, a noisy exact bowl: until there are n_dim + 2 observations (the bowl's coefficients), the
    constant-mean GP's leave-one-out density beats the bowl's on most fits; the bowl makes the proposals
    unless the evidence against it is very strong (``EARLY_LOO_MARGIN``). Without that margin fewer than
    a third of these proposals used it."""
    d = 8
    a = np.random.default_rng(5).normal(size=(d, d))
    h = np.eye(d) + 0.1 * (a + a.T)
    h = h @ h
    used = []
    for seed in range(6):
        rng = np.random.default_rng(seed)
        minimum = rng.uniform(-0.3, 0.3, d)
        opt = BO(Problem.symmetric(np.ones(d)), np.zeros(d), noise=0.02, rng=np.random.default_rng(seed),
                 prior_hessian=h, max_eval=d + 2)
        while not opt.done:
            x = opt.ask()[0]
            if opt.n_evaluations >= 5:  # x0 and the 4 design points are not proposals
                used.append(opt.summary()["prior"]["used"])
            opt.tell([[math.sqrt(1.0 + float((x - minimum) @ h @ (x - minimum))) + 0.02 * rng.normal()]])
    assert len(used) == 30 and sum(used) >= 24


def test_prior_hessian_bad_input_is_refused():
    problem = Problem.symmetric([1.0, 1.0])
    for bad, words in (([1.0], "shape"), ([[1.0, 0.5], [0.0, 1.0]], "symmetric"), ([1.0, -1.0], "positive"),
                       ([1.0, float("nan")], "finite"), ([[1.0, 2.0], [2.0, 1.0]], "positive")):
        with pytest.raises(ValueError, match=words):
            BO(problem, np.zeros(2), prior_hessian=bad)
    np.testing.assert_array_equal(check_hessian([2.0, 3.0], 2), np.diag([2.0, 3.0]))
