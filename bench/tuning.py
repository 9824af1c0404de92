"""Benchmark: machine settings needed by RCDS, the knob scan, BO and a chain to tune the simulated ring.

For each seed, a ``SimulatedRing(seed, state)`` is built, with its knobs
(``tuner.knobs.build_knobs``); the methods then tune a model of it in-process
with VBSM noise on (``ringmodel.vbsm.VBSMNoise``, the ``ioc`` section's
defaults) and the paper's averaging rule for every measurement:

* ``rcds_knobs8``    - RCDS over the first 8 knobs (conjugate directions = the genes);
* ``rcds_magnets81`` - RCDS over all the raw correctors (identity directions);
* ``scan_knobs8``    - the paper's one-pass scan of the first 8 knobs (step 2/7 of k15);
* ``bo_knobs8``, ``bo_knobs16`` - trust-region BO (``tuner.algorithms.BO``, the
  ``algorithms.bo`` defaults) over the first 8 or 16 knobs;
* ``chain_scan_rcds_knobs8`` - the chain SCAN,RCDS over the first 8 knobs;
* ``bo_model_knobs8``, ``bo_model_knobs16`` - the same BO with the model prior: ``prior_hessian`` the knob
  set's model Hessian of the squared beam size in knob amplitudes (``KnobSet.size_curvature()``, what the
  daemon gives BO);
* ``bo_model_knobs8_curv0.5``, ``bo_model_knobs8_curv2`` - that prior with every curvature (eigenvalue)
  x0.5, x2;
* ``bo_model_knobs8_rot`` - that prior with the first 8 knobs permuted (rows and columns; the permutation,
  never the identity, drawn from the seed).

Knob source (``--knob-source``): ``same`` builds each seed's knobs from that
seed's own ring (the best case); ``model`` builds them once from the daemon's
model ring (``daemon.model``: its seed and state) and tunes every seed's ring
with them, as the daemon does.  The excess, the reference optimum and the 90 %
criterion are computed on each tuned ring with the knobs it is tuned with.

BO's computation per proposal is timed around every ``ask()`` (model fit and
acquisition) of a second run of the same BO (every BO method, with or without prior) on the same ring, with its
convergence test off (``length_min`` 1e-9) so that it goes on to
``--bo-observations`` told points: ``ask_s_median`` and ``ask_s_max`` cover
models of 1 to that many observations (a counted run may end converged sooner).  A setting where the model has no damped equilibrium (the beam
would be lost) is told as ``inf``.

Genes are bounded to +-``range_k15`` x k15 per gene (k15 of a magnet from the
Hessian diagonal).  The objective noise handed to RCDS and the scan is the
standard deviation of ``noise_repeats`` averaged measurements at the start
setting (re-measurements of one setting, not counted as settings).

Criterion: the *excess* is the start beam size minus the smallest noiseless
beam size reachable with the first 8 knobs within the search box (found by a
Newton step on the model emittance, clipped to the box, polished by L-BFGS-B
on the beam size within the box).  A method's count is
the number of machine settings it had asked for when the first setting whose
true (noiseless) beam size removes 90 % of the excess was applied; runs stop
there or at the budget (then the count is ``null`` and the median treats it
as infinite).

Run: ``.venv/bin/python bench/tuning.py [--seeds 1 ... 10] [--state uncorrected] [--model ring|surrogate]
[--knob-source same|model|both] [--methods ...]`` (default ring, both and every method: the full pyAT model,
several hours on 2 shared cores; RCDS on all the magnets is the largest part).
Prints the JSON (``d["same"][method]``, ``d["model"][method]``: each method's summary) and writes
``bench/results/tuning.json``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import re
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

# The editable install maps ``tuner`` as a namespace package when the repo root is not on sys.path.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
for _key in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_key, "1")

import at
import numpy as np
from report import emit, machine  # bench/report.py (scripts run from bench/)
from scipy.optimize import minimize

from ringmodel.ring import SimulatedRing
from ringmodel.surrogate import SurrogateRangeError
from ringmodel.surrogate_options import SURROGATE_DEFAULTS, range_limits
from ringmodel.vbsm import VBSMNoise
from tuner.algorithms import BO, LOST, RCDS, Chain, KnobScan, Problem, measure_beam_size, stage_factory
from tuner.algorithms.config import algorithm_settings
from tuner.config import load_config
from tuner.knobs import KnobSet, build_knobs

PRIOR_METHODS = ("bo_model_knobs8", "bo_model_knobs16", "bo_model_knobs8_curv0.5", "bo_model_knobs8_curv2",
                 "bo_model_knobs8_rot")
METHODS = ("rcds_knobs8", "rcds_magnets81", "scan_knobs8", "bo_knobs8", "bo_knobs16",
           "chain_scan_rcds_knobs8") + PRIOR_METHODS
BO_METHODS = tuple(m for m in METHODS if m.startswith("bo_"))
DISTORTED = ("bo_model_knobs8_curv0.5", "bo_model_knobs8_curv2", "bo_model_knobs8_rot")
SOURCES = ("same", "model")
#: What the models raise for a setting without a damped equilibrium: the beam is lost.
LOST_BEAM = (at.AtError, SurrogateRangeError)


class Machine:
    """The model ring seen as a machine: genes of a knob set in, averaged noisy beam size out."""

    def __init__(self, model: Any, knobs: KnobSet, vbsm: VBSMNoise, rng: np.random.Generator,
                 measurement: dict[str, Any]) -> None:
        self.model, self.knobs, self.vbsm, self.rng, self.measurement = model, knobs, vbsm, rng, measurement
        self.start = np.array(model.correctors(), dtype=float)
        self.settings = 0

    def true_size(self, genes: np.ndarray) -> float:
        """Apply the genes and return the noiseless beam size [m], ``inf`` if lost (counts one setting)."""
        self.settings += 1
        return model_size(self.model, self.start + self.knobs.corrector_change(genes))

    def measure(self, size: float) -> float:
        """Averaged noisy measurement of a beam of true size ``size`` [m] (``LOST`` for a lost beam)."""
        if not np.isfinite(size):
            return LOST
        return measure_beam_size(lambda n: self.vbsm.sample(self.rng, size, n), **self.measurement).mean

    def restore(self) -> None:
        self.model.set_correctors(self.start)


def model_size(model: Any, correctors: np.ndarray) -> float:
    """Noiseless beam size [m] of the model at ``correctors``; ``inf`` without a damped equilibrium."""
    try:
        model.set_correctors(correctors)
        return float(model.beam_size())
    except LOST_BEAM:
        return LOST


def smallest_size(model: Any, knobs: KnobSet, half_widths: np.ndarray) -> tuple[float, np.ndarray]:
    """Smallest noiseless beam size over the knobs' amplitudes within ``+-half_widths``, and the amplitudes."""
    start = np.array(model.correctors(), dtype=float)
    n = knobs.count

    def emittance(a: np.ndarray) -> float:
        model.set_correctors(start + knobs.corrector_change(a))
        return float(model.vertical_emittance())

    def size(a: np.ndarray) -> float:
        value = model_size(model, start + knobs.corrector_change(a)) * 1e6
        return value if np.isfinite(value) else 1e6  # a lost beam: far above any size (L-BFGS-B needs a number)

    h = knobs.k15 * 0.1
    grad = np.array([(emittance(h[i] * np.eye(n)[i]) - emittance(-h[i] * np.eye(n)[i])) / (2 * h[i])
                     for i in range(n)])
    newton = np.clip(-grad / knobs.eigenvalues, -half_widths, half_widths)  # knobs diagonalise the model Hessian
    best = minimize(size, newton, method="L-BFGS-B", bounds=list(zip(-half_widths, half_widths)),
                    options={"maxiter": 500})
    value, amplitudes = (best.fun, best.x) if best.fun <= size(newton) else (size(newton), newton)
    model.set_correctors(start)
    return value * 1e-6, amplitudes


def run_method(opt: Any, machine: Machine, threshold: float, budget: int,
               ask_times: list[float] | None = None) -> int | None:
    """Drive ``opt`` until a setting reaches ``threshold`` or ``budget`` settings; the setting count, or None.

    The duration of every ``ask()`` is appended to ``ask_times`` if given.
    """
    machine.settings = 0
    try:
        while not opt.done and machine.settings < budget:
            t = time.perf_counter()
            genes = opt.ask()[0]
            if ask_times is not None:
                ask_times.append(time.perf_counter() - t)
            size = machine.true_size(genes)
            if size <= threshold:
                return machine.settings
            opt.tell([[machine.measure(size)]])
        return None
    finally:
        machine.restore()


def box_excursion(knobs: KnobSet, half_widths: np.ndarray) -> np.ndarray:
    """Largest change of each corrector over the search box ``+-half_widths`` of ``knobs``."""
    return np.abs(knobs.vectors) @ half_widths


def knob_set_name(method: str) -> str:
    """The knob set a method tunes: ``knobs8``, ``knobs16`` or ``magnets81``."""
    return re.search(r"(knobs|magnets)\d+", method.removeprefix("chain_scan_rcds_")).group(0)


def prior_hessian(method: str, knobs: KnobSet, seed: int) -> np.ndarray | None:
    """The prior's Hessian (knob amplitudes, beam size in metres) a BO method is given, distorted as its name says."""
    if method not in PRIOR_METHODS:
        return None
    hessian = knobs.size_curvature()
    if method.endswith("_curv0.5"):
        hessian *= 0.5
    elif method.endswith("_curv2"):
        hessian *= 2.0
    elif method.endswith("_rot"):
        rng = np.random.default_rng([seed, 28])
        order = np.arange(hessian.shape[0])
        while np.array_equal(order[:8], np.arange(8)):
            order[:8] = rng.permutation(8)
        hessian = hessian[np.ix_(order, order)]
    return hessian


def build_model(seed: int, state: str, kind: str) -> tuple[SimulatedRing, Any]:
    """The ring of ``seed`` and the model tuned: the ring itself or its linear-response surrogate (limits lifted)."""
    ring = SimulatedRing(seed, state)
    if kind == "surrogate":
        return ring, ring.surrogate(max_kick_change_rad=np.inf, max_skew_change_per_m=np.inf)
    return ring, ring


def trial(seed: int, source: str, args: argparse.Namespace, cfg: dict[str, Any],
          model_knobs: KnobSet | None) -> dict[str, Any]:
    """All methods on one seed's ring, with its own knobs (``same``) or the model ring's (``model``)."""
    t0 = time.perf_counter()
    ring, model = build_model(seed, args.state, args.model)
    if args.model == "surrogate":
        validated = dict(SURROGATE_DEFAULTS, **load_config(None)["ring"].get("surrogate", {}))
    knobs = build_knobs(model) if source == "same" else model_knobs
    knob_sets = {"knobs8": knobs.subset(8), "knobs16": knobs.subset(16), "magnets81": knobs.magnets()}
    knobs8 = knob_sets["knobs8"]
    vbsm = VBSMNoise(load_config(None)["ioc"])
    children = [np.random.default_rng(s) for s in np.random.SeedSequence([seed, 2026]).spawn(len(METHODS) + 1)]
    probe_rng, rngs = children[3], children[:3] + children[4:]  # the first three methods and the probe as before
    s0 = float(model.beam_size())
    s_min, a_min = smallest_size(model, knobs8, args.range_k15 * knobs8.k15)
    threshold = s0 - 0.9 * (s0 - s_min)
    probe = Machine(model, knobs8, vbsm, probe_rng, cfg["measurement"])
    noise = float(np.std([probe.measure(s0) for _ in range(args.noise_repeats)], ddof=1))
    out: dict[str, Any] = {"seed": seed, "knob_source": source, "start_size_m": s0, "best8_size_m": s_min, "threshold_m": threshold,
                           "noise_m": noise, "optimum_in_k15": (np.abs(a_min) / knobs8.k15).max().round(2).item()}
    for name, rng in zip(METHODS, rngs):  # every method keeps its generator whichever are run
        if name not in args.methods:
            continue
        ks = knob_sets[knob_set_name(name)]
        problem = Problem.symmetric(args.range_k15 * ks.k15)
        if args.model == "surrogate":
            limits = range_limits(validated, len(ring.kicker_names), ks.vectors.shape[0])
            out[name + "_box_over_validated"] = round(float((box_excursion(ks, np.asarray(problem.upper)) / limits).max()), 2)
        x0 = np.zeros(ks.count)
        if name.startswith("rcds"):
            opt = RCDS(problem, x0, noise=noise, **dict(cfg["rcds"], max_eval=args.budget))
        elif name.startswith("scan"):
            opt = KnobScan(problem, x0, ks.step_sizes, noise=noise, **cfg["scan"])
        elif name.startswith("bo"):
            hessian = prior_hessian(name, ks, seed)
            opt = BO(problem, x0, noise=noise, rng=rng, prior_hessian=hessian, **dict(cfg["bo"], max_eval=args.budget))
        else:
            stages = stage_factory(cfg, noise, steps=ks.step_sizes, max_eval=args.budget)
            opt = Chain(problem, x0, "SCAN,RCDS", stages)
        t = time.perf_counter()
        out[name] = run_method(opt, Machine(model, ks, vbsm, rng, cfg["measurement"]), threshold, args.budget)
        out[name + "_s"] = round(time.perf_counter() - t, 2)
        if name in BO_METHODS:  # the timing run: as many observations as asked, never ended converged
            ask_times: list[float] = []
            timed = BO(problem, x0, noise=noise, rng=rng, prior_hessian=hessian,
                       **dict(cfg["bo"], max_eval=args.bo_observations + 1, length_min=1e-9))
            run_method(timed, Machine(model, ks, vbsm, rng, cfg["measurement"]), -np.inf, args.bo_observations + 1,
                       ask_times)
            out[name + "_ask_s"] = ask_times
        if isinstance(opt, Chain):
            out[name + "_boundaries"] = opt.boundaries
    out["trial_s"] = round(time.perf_counter() - t0, 2)
    print(json.dumps(out), flush=True)
    return out


def summarise(counts: list[int | None], budget: int, ask_times: list[list[float]] | None = None) -> dict[str, Any]:
    """Median (None counted as infinite), the counts, how many reached the target; ``ask`` durations [s] if timed."""
    values = np.array([np.inf if c is None else c for c in counts], dtype=float)
    median = float(np.median(values))
    out = {"median_settings": None if not np.isfinite(median) else median, "settings": counts,
           "reached": int(np.isfinite(values).sum()), "budget": budget}
    if ask_times is not None:
        flat = np.concatenate([np.asarray(t, dtype=float) for t in ask_times])
        out.update(ask_s_median=round(float(np.median(flat)), 4), ask_s_max=round(float(flat.max()), 4),
                   ask_observations_max=max(len(t) for t in ask_times) - 1)
    return out


#: Targets (the ``same`` knobs unless named ``model``); ratios are of medians on the same seeds.
TARGETS = {"rcds_knobs8_median_at_most": 60, "magnets_over_knobs8_at_least": 3,
           "bo_knobs8_median_at_most": 20, "rcds_over_bo_knobs8_at_least": 1.5,
           "bo_model_knobs8_median_at_most": 12, "bo_model_knobs8_model_median_at_most": 14,
           "bo_model_knobs8_reached_all": True, "bo_model_knobs16_median_at_most": 22,
           "distorted_over_bo_knobs8_at_most": 1.2, "bo_ask_s_max_at_most": 0.5}


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else round(a / b, 3)


def ratios(summary: dict[str, Any]) -> dict[str, float | None]:
    """Ratios of median settings: raw magnets / knobs (RCDS), RCDS / BO, each prior method / plain BO."""
    med = {name: s["median_settings"] for name, s in summary.items()}
    out = {"magnets_over_knobs8": ratio(med.get("rcds_magnets81"), med.get("rcds_knobs8")),
           "rcds_over_bo_knobs8": ratio(med.get("rcds_knobs8"), med.get("bo_knobs8"))}
    for name in PRIOR_METHODS:
        plain = "bo_knobs16" if "knobs16" in name else "bo_knobs8"
        out[f"{name}_over_{plain}"] = ratio(med.get(name), med.get(plain))
    return out


def targets_met(result: dict[str, Any], sources: tuple[str, ...], n_seeds: int) -> dict[str, bool | None]:
    """Each target of :data:`TARGETS` met (None when a median is infinite or a method was not run)."""
    def at_most(value: float | None, limit: float) -> bool | None:
        return None if value is None else value <= limit

    out: dict[str, bool | None] = {}
    for source in sources:
        s, r = result[source], ratios(result[source])
        tag = "" if source == "same" else "_model"
        if "bo_model_knobs8" in s:
            out[f"bo_model_knobs8{tag}_median"] = at_most(s["bo_model_knobs8"]["median_settings"],
                                                        TARGETS[f"bo_model_knobs8{tag}_median_at_most"])
            out[f"bo_model_knobs8{tag}_reached_all"] = s["bo_model_knobs8"]["reached"] == n_seeds
        out[f"bo_ask_s_max{tag}"] = all(s[m]["ask_s_max"] <= TARGETS["bo_ask_s_max_at_most"]
                                        for m in BO_METHODS if m in s)
        if source == "same" and "bo_model_knobs16" in s:
            out["bo_model_knobs16_median"] = at_most(s["bo_model_knobs16"]["median_settings"],
                                                     TARGETS["bo_model_knobs16_median_at_most"])
        for name in DISTORTED:
            out[f"{name}{tag}_over_bo_knobs8"] = at_most(r[f"{name}_over_bo_knobs8"],
                                                          TARGETS["distorted_over_bo_knobs8_at_most"])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 11)))
    parser.add_argument("--state", default="uncorrected", choices=["uncorrected", "corrected"])
    parser.add_argument("--model", default="ring", choices=["surrogate", "ring"])
    parser.add_argument("--budget", type=int, default=3000, help="settings at most per method and seed")
    parser.add_argument("--range-k15", type=float, default=2.0, help="gene bounds in units of k15")
    parser.add_argument("--noise-repeats", type=int, default=10)
    parser.add_argument("--bo-observations", type=int, default=100,
                        help="observations of BO's timing run (the last ask() is timed on a model of this many)")
    parser.add_argument("--knob-source", default="both", choices=["same", "model", "both"],
                        help="knobs from each seed's own ring, from the daemon's model ring, or both")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, metavar="METHOD",
                        help="methods to run (default: all); each keeps its noise draws whichever run")
    parser.add_argument("--workers", type=int, default=2, help="processes (results do not depend on it)")
    args = parser.parse_args()
    config = load_config(None)
    cfg = algorithm_settings(config["algorithms"])
    sources = SOURCES if args.knob_source == "both" else (args.knob_source,)
    t0 = time.perf_counter()
    reference = config["daemon"]["model"]
    model_knobs = (build_knobs(build_model(reference["seed"], reference["state"], args.model)[1])
                   if "model" in sources else None)
    jobs = list(itertools.product(sources, args.seeds))
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        trials = list(pool.map(trial, [j[1] for j in jobs], [j[0] for j in jobs], [args] * len(jobs),
                               [cfg] * len(jobs), [model_knobs] * len(jobs)))
    result: dict[str, Any] = {}
    for source in sources:
        runs = [t for t in trials if t["knob_source"] == source]
        result[source] = {name: summarise([t[name] for t in runs], args.budget,
                                          [t.pop(name + "_ask_s") for t in runs] if name in BO_METHODS else None)
                          for name in METHODS if name in args.methods}
    result.update(
        ratios={source: ratios(result[source]) for source in sources},
        targets_met=targets_met(result, sources, len(args.seeds)),
        knob_model=({"seed": reference["seed"], "state": reference["state"]} if "model" in sources else None),
        seeds=args.seeds,
        ring_model=("SimulatedRing.surrogate(): linear response at the start setting, validity limits lifted "
               "(see *_box_over_validated)") if args.model == "surrogate" else "SimulatedRing (pyAT)",
        state=args.state,
        range_k15=args.range_k15,
        criterion="settings until one with true beam size removing 90% of the excess removable by the first 8 knobs",
        targets=TARGETS,
        trials=trials,
        machine=machine(),
        wall_s=round(time.perf_counter() - t0, 1),
    )
    emit(result, "tuning")


if __name__ == "__main__":
    main()
