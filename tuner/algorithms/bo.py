"""Bayesian optimisation in a trust region (after TuRBO, Eriksson et al., NeurIPS 2019), driven by ask/tell.

The objective is modelled by a :class:`~tuner.algorithms.gp.GP` over the unit
box whose noise is the measurement's standard deviation; its hyperparameters
are refitted before every proposal.  A proposal maximises the acquisition
(log expected improvement over the incumbent's posterior mean, or a lower
confidence bound) inside a box around the incumbent: the observed point of
lowest posterior mean.  The box's side (scaled per gene by the fitted length
scales) doubles after ``success_tol`` improvements in a row and halves after
``failure_tol`` non-improvements; the run ends when it falls below
``length_min`` or after ``max_eval`` evaluations.  Every move therefore stays
within the box, at most ``length_max`` of each gene's range.

With ``prior_hessian`` (the expected Hessian of the modelled value in gene
coordinates) the GP's prior mean is the bowl ``c + s (x - m)^T H (x - m)``
of :mod:`.quadratic`, its offset, scale and centre fitted with the kernel.
Each proposal uses whichever of the bowl and the constant-mean GP predicts
the observations better when each is left out (leave-one-out density); while
there are fewer observations than the bowl has coefficients, the bowl unless
the constant mean is better by ``EARLY_LOO_MARGIN``.

A setting told as ``inf`` (the beam was lost) is not fitted: the box halves
at once and a ball around the lost point, reaching ``lost_radius`` of the way
to the incumbent, is excluded from later proposals.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .acquisition import log_expected_improvement
from .gp import GP, Hyper, Prior
from .problem import Problem
from .quadratic import HESSIAN_ERROR, Bowl, QuadraticGP, check_hessian

#: Leave-one-out log density [nats] by which the constant-mean GP must beat the bowl while there are fewer observations
#: than the bowl's coefficients: "very strong" evidence (2 ln K > 10, Kass & Raftery, JASA 90, 773, 1995).
EARLY_LOO_MARGIN = 5.0


class BO:
    """Trust-region Bayesian optimisation of one noisy objective, one point per ask.

    Args:
        problem: bounds of the genes; one objective.
        x0: starting point (gene values): the first point asked, and the first trust region's centre.
        noise: standard deviation of a told value (e.g. the standard error of the averaged beam size).
        rng: the only source of randomness (default: a fixed seed).
        max_eval: evaluations at most (x0 included).
        n_init: points of a scrambled Sobol design in the first trust region, asked after ``x0``.
        acquisition: ``"ei"`` (log expected improvement) or ``"lcb"`` (``mean - beta * std``).
        beta: the lower confidence bound's multiplier.
        length_init, length_min, length_max: side of the trust region (unit box, geometric mean over genes).
        success_tol, failure_tol: successes (failures) in a row that double (halve) the side.
        lost_radius: radius of the excluded ball around a lost point, as a fraction of its distance to the incumbent.
        n_candidates: Sobol candidates per proposal, in the trust region and again in a box a quarter its side
            about the best of them.
        output_power: the GP models ``value ** output_power`` (2: a squared beam size is close to quadratic in
            the genes); values must then be positive.
        ard: one GP length scale per gene (else one for all).
        prior_mean: the GP's constant prior mean, ``"max"`` or ``"mean"`` of the modelled values.
        prior: priors and bounds of the GP hyperparameters.
        prior_hessian: expected Hessian of the modelled value (``value ** output_power``) in gene coordinates,
            ``(n_dim,)`` for a diagonal or ``(n_dim, n_dim)``, positive definite, in the units of the modelled
            value per gene squared (the fitted scale starts at 1 with a vague prior: a Hessian off by a modest
            factor costs little, one off by orders of magnitude delays the fit). When given, the prior mean is
            the fitted bowl of that shape (``prior_mean`` is not used).
    """

    def __init__(self, problem: Problem, x0: Any, noise: float = 0.0, *, rng: np.random.Generator | None = None,
                 max_eval: int = 100, n_init: int = 4, acquisition: str = "ei", beta: float = 2.0,
                 length_init: float = 0.4, length_min: float = 0.01, length_max: float = 0.4,
                 success_tol: int = 2, failure_tol: int = 3, lost_radius: float = 0.5,
                 n_candidates: int = 1000, output_power: float = 2.0, ard: bool = False, prior_mean: str = "max",
                 prior: Prior | None = None, prior_hessian: Any = None) -> None:
        if problem.n_obj != 1:
            raise ValueError(f"BO minimises one objective, the problem has {problem.n_obj}")
        if acquisition not in ("ei", "lcb"):
            raise ValueError(f"acquisition must be 'ei' or 'lcb', got {acquisition!r}")
        if not (noise >= 0 and max_eval >= 1 and n_init >= 0 and 0 < length_min <= length_init <= length_max <= 1
                and success_tol >= 1 and failure_tol >= 1 and 0 <= lost_radius < 1 and n_candidates >= 1 and beta >= 0):
            raise ValueError("need noise >= 0, max_eval >= 1, n_init >= 0, 0 < length_min <= length_init <= "
                             "length_max <= 1, success_tol and failure_tol >= 1, 0 <= lost_radius < 1, "
                             "n_candidates >= 1, beta >= 0")
        u0 = problem.to_unit(x0)
        if u0.shape != (problem.n_dim,) or np.any(u0 < 0) or np.any(u0 > 1):
            raise ValueError("x0 must be one point inside the problem bounds")
        self.problem = problem
        self.noise = float(noise)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.max_eval, self.acquisition, self.beta = int(max_eval), acquisition, float(beta)
        self.length, self.length_min, self.length_max = float(length_init), float(length_min), float(length_max)
        self.success_tol, self.failure_tol = int(success_tol), int(failure_tol)
        self.lost_radius, self.n_candidates = float(lost_radius), int(n_candidates)
        if not output_power > 0:
            raise ValueError(f"output_power must be > 0, got {output_power!r}")
        self.output_power = float(output_power)
        self.ard, self.prior_mean = bool(ard), prior_mean
        if prior_mean not in ("max", "mean"):
            raise ValueError(f"prior_mean must be 'max' or 'mean', got {prior_mean!r}")
        self.prior = prior or Prior()
        self._hessian: np.ndarray | None = None  # the prior's Hessian in unit-box coordinates
        if prior_hessian is not None:
            span = np.asarray(problem.upper) - np.asarray(problem.lower)
            self._hessian = span[:, None] * check_hessian(prior_hessian, problem.n_dim) * span[None, :]
        self._bowl: Bowl | None = None
        self._hessian_error = HESSIAN_ERROR
        self._bowl_hyper: Hyper | None = None
        self._bowl_chosen = True  # the bowl's evidence beat the constant mean's at the last fit
        self._x: list[np.ndarray] = []
        self._y: list[float] = []
        self._lost: list[np.ndarray] = []
        self._design = [u0] + list(self._box_points(u0, self.length, np.ones(problem.n_dim), int(n_init)))
        self._hyper: Hyper | None = None
        self._incumbent: tuple[np.ndarray, float] | None = None
        self._successes = self._failures = 0
        self._pending: np.ndarray | None = None
        self._box: tuple[np.ndarray, np.ndarray] | None = None

    # -- ask/tell --------------------------------------------------------------
    @property
    def done(self) -> bool:
        """True after ``max_eval`` evaluations or once the trust region has shrunk below ``length_min``."""
        return self.n_evaluations >= self.max_eval or self.length < self.length_min

    @property
    def n_evaluations(self) -> int:
        """Points told so far (lost ones included)."""
        return len(self._y) + len(self._lost)

    def ask(self) -> np.ndarray:
        """The next point, shape ``(1, n_dim)`` in gene values; the same until told."""
        if self.done:
            raise RuntimeError("BO is done; nothing more to ask")
        if self._pending is None:
            self._pending = self._propose()
        return self.problem.from_unit(self._pending)[None, :]

    def tell(self, values: Any) -> None:
        """The objective value of the asked point, shape ``(1, 1)``; ``inf`` means the setting lost the beam."""
        if self._pending is None:
            raise RuntimeError("BO: nothing was asked")
        value = float(self.problem.check_values(values, 1)[0, 0])
        if self.output_power != 1 and not value > 0:
            raise ValueError(f"with output_power {self.output_power} the values must be > 0, got {value!r}")
        u, self._pending = self._pending, None
        if math.isinf(value):
            self._lost.append(u)
            self.length /= 2
            self._successes = self._failures = 0
            return
        self._x.append(u)
        self._y.append(value)
        if self._incumbent is None:  # still in the initial design
            return
        if value < self._incumbent[1] ** (1 / self.output_power):
            self._successes, self._failures = self._successes + 1, 0
        else:
            self._successes, self._failures = 0, self._failures + 1
        if self._successes >= self.success_tol:
            self.length, self._successes = min(2 * self.length, self.length_max), 0
        elif self._failures >= self.failure_tol:
            self.length, self._failures = self.length / 2, 0

    def best(self) -> tuple[np.ndarray, np.ndarray]:
        """The observed point of lowest posterior mean (lowest measured value before a model exists)."""
        if not self._y:
            raise RuntimeError("BO has no finite measurement yet")
        u, f = self._find_incumbent(self._model(fit=False))
        return self.problem.from_unit(u), np.array([max(f, 0.0) ** (1 / self.output_power)])

    def trust_region(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Lower and upper corner (gene values) of the box the last model-based proposal was sought in."""
        if self._box is None:
            return None
        return self.problem.from_unit(self._box[0]), self.problem.from_unit(self._box[1])

    def summary(self) -> dict[str, Any]:
        """Evaluations, lost settings, the trust region's side, the best point, whether done."""
        out: dict[str, Any] = {"algorithm": "bo", "evaluations": self.n_evaluations, "lost": len(self._lost),
                               "trust_length": self.length, "done": self.done}
        if self._hyper is not None:
            out["lengthscales"] = self._hyper.lengthscales.tolist()
        if self._bowl is not None:
            out["prior"] = {"used": self._bowl_chosen, "offset": self._bowl.offset, "scale": self._bowl.scale,
                            "hessian_error": self._hessian_error,
                            "centre": self.problem.from_unit(self._bowl.centre).tolist()}
        if self._y:
            x, f = self.best()
            out.update(best_x=x.tolist(), best_f=float(f[0]))
        return out

    # -- model and proposals -----------------------------------------------------
    def _model(self, fit: bool = True) -> GP:
        """The GP on the finite observations; ``fit`` refits its hyperparameters, starting from the last ones."""
        y = np.array(self._y)
        if self._hessian is not None and len(self._x) > 1:
            bowl = self._bowl_model(y, fit)
            if fit:
                plain = self._plain_model(y, fit)
                # with fewer observations than the bowl has coefficients (offset, gradient, scale), a left-out
                # point's prediction rests on too few points to judge the bowl: it is kept unless the evidence
                # against it is very strong
                margin = EARLY_LOO_MARGIN if len(self._x) < self.problem.n_dim + 2 else 0.0
                self._bowl_chosen = bowl.loo_log_density() >= plain.loo_log_density() - margin
            return bowl if self._bowl_chosen else self._plain_model(y, False)
        return self._plain_model(y, fit)

    def _plain_model(self, y: np.ndarray, fit: bool) -> GP:
        """The GP with a constant prior mean (``prior_mean``)."""
        p = self.output_power
        # the model is of y**p; its noise by first-order propagation, p y**(p-1) noise
        gp = GP(np.array(self._x), y**p, p * y ** (p - 1) * self.noise, self._hyper, self.prior, self.ard,
                self.prior_mean)
        if fit and len(self._x) > 1:
            gp.fit(starts=[self._hyper] if self._hyper is not None else None)
            self._hyper = gp.hyper
        return gp

    def _bowl_model(self, y: np.ndarray, fit: bool) -> QuadraticGP:
        """The GP about the bowl, whose prior is the first value, scale 1 and centre ``x0``."""
        p = self.output_power
        start = Bowl(float(y[0] ** p), 1.0, self._design[0])
        gp = QuadraticGP(np.array(self._x), y**p, p * y ** (p - 1) * self.noise, self._hessian, start,
                         self._bowl_hyper, self.prior, self.ard, self._hessian_error)
        if fit:
            gp.fit(starts=[(gp.hyper, self._hessian_error)])
            self._bowl_hyper, self._hessian_error = gp.hyper, gp.error
        self._bowl = gp.bowl
        return gp

    def _find_incumbent(self, gp: GP) -> tuple[np.ndarray, float]:
        mean, _ = gp.predict(np.array(self._x))
        i = int(np.argmin(mean))
        return self._x[i], float(mean[i])

    def _propose(self) -> np.ndarray:
        n = self.n_evaluations
        if n < len(self._design):
            return self._design[n]
        if not self._y:  # every setting so far lost the beam: try closer to the start
            start = self._design[0]
            candidates = self._box_points(start, self.length, np.ones(start.size), self.n_candidates)
            allowed = self._allowed(candidates, start)
            return candidates[int(np.argmax(allowed))]
        gp = self._model()
        self._incumbent = centre, f_best = self._find_incumbent(gp)
        weights = gp.hyper.lengthscales / np.exp(np.log(gp.hyper.lengthscales).mean())
        weights = np.clip(weights, 0.25, 4.0)
        lo = np.clip(centre - self.length * weights / 2, 0.0, 1.0)
        hi = np.clip(centre + self.length * weights / 2, 0.0, 1.0)
        self._box = (lo, hi)
        candidates = self._box_points(centre, self.length, weights, self.n_candidates)
        if self._hessian is not None and self._bowl_chosen and self._bowl is not None:
            # the fitted bowl's minimum within the box: the Newton step random candidates rarely land on
            candidates = np.vstack([np.clip(self._bowl.centre, lo, hi), candidates])
        allowed = self._allowed(candidates, centre)
        if allowed.any():
            candidates = candidates[allowed]

        def score(u: np.ndarray) -> np.ndarray:
            mean, var = gp.predict(u)
            std = np.sqrt(var)
            if self.acquisition == "ei":
                return log_expected_improvement(mean, std, f_best)
            return -(mean - self.beta * std)

        best = candidates[int(np.argmax(score(candidates)))]
        # refine: as many candidates again in a box of a quarter the side about the best one
        local = np.vstack([best, np.clip(self._box_points(best, self.length / 4, weights, self.n_candidates), lo, hi)])
        if allowed.any():  # best is allowed, so some are left
            local = local[self._allowed(local, centre)]
        return local[int(np.argmax(score(local)))]

    def _box_points(self, centre: np.ndarray, length: float, weights: np.ndarray, n: int) -> np.ndarray:
        """``n`` scrambled Sobol points in the box of side ``length * weights`` about ``centre``, clipped to the unit box."""
        if n == 0:
            return np.zeros((0, centre.size))
        from scipy.stats import qmc  # here: scipy.stats takes most of a second to import, and only BO runs need it

        sobol = qmc.Sobol(centre.size, scramble=True, seed=self.rng)
        points = sobol.random(1 << max(0, math.ceil(math.log2(n))))[:n]
        lo = np.clip(centre - length * weights / 2, 0.0, 1.0)
        hi = np.clip(centre + length * weights / 2, 0.0, 1.0)
        return lo + points * (hi - lo)

    def _allowed(self, candidates: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """Mask of the candidates outside every lost point's excluded ball."""
        ok = np.ones(len(candidates), dtype=bool)
        for p in self._lost:
            radius = self.lost_radius * np.linalg.norm(p - centre)
            ok &= np.linalg.norm(candidates - p, axis=1) > radius
        return ok
