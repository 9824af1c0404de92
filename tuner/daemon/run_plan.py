"""Run planning: the optimiser, the setpoint limits and the evaluation budget a run's parameters ask for.

Pure functions of the checked settings and run parameters; nothing here touches the machine.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tuner.algorithms import BO, RCDS, SPEA2, Chain, KnobScan, Problem, parse_stages
from tuner.algorithms.config import algorithm_settings
from tuner.daemon.journal import RunInfo
from tuner.daemon.safety import Limits


def make_limits(settings: Mapping[str, Any], pvs: list[str]) -> Limits:
    """Per-setpoint limits from ``daemon.limits`` (kickers first, then skew quads) [PV units]."""
    machine, limits = settings["machine"], settings["limits"]
    n_kick = machine["kicker_count"]
    return Limits.from_groups([
        (pvs[:n_kick], limits["kicker"]["low"], limits["kicker"]["high"], limits["kicker"]["max_step"]),
        (pvs[n_kick:], limits["skew"]["low"], limits["skew"]["high"], limits["skew"]["max_step"]),
    ])


def model_prior(knobs: Any, vbsm_scale: float) -> np.ndarray | None:
    """The knob set's model Hessian of the squared beam size in a run's coordinates (knob amplitudes; the
    beam size in PV units, ``vbsm_scale`` metres each), or None when the set has none or it is not
    positive definite."""
    hessian = knobs.size_curvature()
    if hessian is None or not np.all(np.isfinite(hessian)) or np.linalg.eigvalsh(hessian).min() <= 0:
        return None
    return hessian / vbsm_scale**2


def make_optimizer(params: Mapping[str, Any], k15: np.ndarray, noise: float, seed: int, *, step_fraction: float,
                   prior_hessian: np.ndarray | None = None) -> Any:
    """The ask/tell optimiser for a run: RCDS, BO, the knob SCAN or a CHAIN of those over the knobs,
    or SPEA2 (GA) on (beam size, orbit).

    Knob bounds are ``± ga_bound`` (GA) or ``± rcds_range`` (the others) times each knob's 15 pm
    amplitude, times ``box_scale`` (below 1 when the box was clipped to the setpoint limits at START);
    the RCDS step and the SCAN step are ``rcds_step`` times the knob set's step rule (``step_fraction``
    of k15, the paper's 2/7).  A chain's stages each start from the best point of the one before.  With
    ``bo_prior`` MODEL, BO (a run or a stage) gets ``prior_hessian`` (:func:`model_prior`: the genes are
    knob amplitudes, the objective the beam size in PV units).
    """
    scale = params.get("box_scale", 1.0)
    x0 = np.zeros(len(k15))
    if params["algorithm"] == "GA":
        problem = Problem.symmetric(params["ga_bound"] * scale * k15, n_obj=2)
        return SPEA2(problem, np.random.default_rng(seed), population=params["ga_population"],
                     generations=params["ga_generations"], resample_every=params["ga_resample"], initial=x0[None, :])
    problem = Problem.symmetric(params["rcds_range"] * scale * k15)
    rng = np.random.default_rng(seed)
    step = params["rcds_step"] * step_fraction

    def stage(name: str, problem: Problem, x_start: np.ndarray) -> Any:
        options = algorithm_settings(None)
        if name == "RCDS":  # RCDS steps in units of the box width
            return RCDS(problem, x_start, step=step / (2.0 * params["rcds_range"] * scale), noise=noise,
                        max_eval=params["rcds_max_evals"])
        if name == "BO":
            prior = prior_hessian if params.get("bo_prior", "NONE") == "MODEL" else None  # archived before it: NONE
            return BO(problem, x_start, noise=noise, rng=rng, prior_hessian=prior,
                      **{**options["bo"], "max_eval": params["bo_max_evals"]})
        return KnobScan(problem, x_start, step * k15, noise=noise, **options["scan"])

    if params["algorithm"] == "CHAIN":
        return Chain(problem, x0, params["chain"], stage, budgets=_stage_budgets(params))
    return stage(params["algorithm"], problem, x0)


def _stage_budgets(params: Mapping[str, Any]) -> list[float]:
    """The evaluation limit of each stage of a run (``inf``: the stage ends by itself, GA or SCAN)."""
    limits = {"RCDS": float(params["rcds_max_evals"]), "BO": float(params["bo_max_evals"])}
    names = parse_stages(params["chain"]) if params["algorithm"] == "CHAIN" else [params["algorithm"]]
    return [limits.get(name, float("inf")) for name in names]


def planned_evaluations(params: Mapping[str, Any]) -> int:
    """Evaluations a run plans at its start: the RCDS and BO budgets, population x generations for GA
    (re-measurements are added as they are asked), a SCAN's largest count (``max_points`` per knob
    and side); a chain adds its stages'."""
    if params["algorithm"] == "GA":
        return int(params["ga_population"] * params["ga_generations"])
    scan = 2 * params["n_knobs"] * algorithm_settings(None)["scan"]["max_points"]
    return int(sum(scan if math.isinf(b) else b for b in _stage_budgets(params)))


def knob_bound(params: Mapping[str, Any]) -> float:
    """The knob box half-width asked for, in units of each knob's k15."""
    return float(params["ga_bound"] if params["algorithm"] == "GA" else params["rcds_range"])


def evaluation_budget(params: Mapping[str, Any]) -> float:
    """The most evaluations a run may make: the sum of its stages' budgets (RCDS, BO); a GA or a SCAN
    ends by itself instead."""
    return float(sum(_stage_budgets(params)))


@dataclass
class Prepared:
    """What a checked START or RESUME of an unfinished run hands to the action carrying it out."""

    params: dict[str, Any]
    knobs: Any
    initial: np.ndarray
    note: str = ""
    run: RunInfo | None = None  # the unfinished run being resumed
    optimizer: Any = None
    pending: np.ndarray | None = None
    told: list[list[float]] = field(default_factory=list)
    first: dict[str, Any] = field(default_factory=dict)  # the archived initial measurement
