"""Benchmark: machine settings needed by RCDS and the knob scan to tune the simulated ring.

For each seed, a ``SimulatedRing(seed, state)`` is built, with its knobs
(``tuner.knobs.build_knobs``); the methods then tune a model of it in-process
with VBSM noise on (``iocsim.vbsm.VBSMNoise``, the ``ioc`` section's
defaults) and the paper's averaging rule for every measurement:

* ``rcds_knobs8``    - RCDS over the first 8 knobs (conjugate directions = the genes);
* ``rcds_magnets81`` - RCDS over the 81 raw correctors (identity directions);
* ``scan_knobs8``    - the paper's one-pass scan of the first 8 knobs (step 2/7 of k15).

Genes are bounded to +-``range_k15`` x k15 per gene (k15 of a magnet from the
Hessian diagonal).  The objective noise handed to RCDS and the scan is the
standard deviation of ``noise_repeats`` averaged measurements at the start
setting (re-measurements of one setting, not counted as settings).

Criterion: the *excess* is the start beam size minus the smallest noiseless
beam size reachable with the first 8 knobs (found by a Newton step on the
model emittance polished by L-BFGS-B on the beam size).  A method's count is
the number of machine settings it had asked for when the first setting whose
true (noiseless) beam size removes 90 % of the excess was applied; runs stop
there or at the budget (then the count is ``null`` and the median treats it
as infinite).

Run: ``.venv/bin/python bench/tuning.py [--seeds 1 ... 10] [--state uncorrected] [--model ring|surrogate]`` (default ring: the full pyAT model, ~4 min on 2 cores).
Prints the JSON and writes ``bench/results/tuning.json``.
"""

from __future__ import annotations

import argparse
import json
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

import numpy as np
from report import emit  # bench/report.py (scripts run from bench/)
from scipy.optimize import minimize

from iocsim.ring import SimulatedRing
from iocsim.surrogate import SURROGATE_DEFAULTS, range_limits
from iocsim.vbsm import VBSMNoise
from tuner.algorithms import RCDS, KnobScan, Problem, measure_beam_size
from tuner.algorithms.config import algorithm_settings
from tuner.config import load_config
from tuner.knobs import KnobSet, build_knobs

METHODS = ("rcds_knobs8", "rcds_magnets81", "scan_knobs8")


class Machine:
    """The model ring seen as a machine: genes of a knob set in, averaged noisy beam size out."""

    def __init__(self, model: Any, knobs: KnobSet, vbsm: VBSMNoise, rng: np.random.Generator,
                 measurement: dict[str, Any]) -> None:
        self.model, self.knobs, self.vbsm, self.rng, self.measurement = model, knobs, vbsm, rng, measurement
        self.start = np.array(model.correctors(), dtype=float)
        self.settings = 0

    def true_size(self, genes: np.ndarray) -> float:
        """Apply the genes and return the noiseless beam size [m] (counts one setting)."""
        self.model.set_correctors(self.start + self.knobs.corrector_change(genes))
        self.settings += 1
        return float(self.model.beam_size())

    def measure(self, size: float) -> float:
        """Averaged noisy measurement of a beam of true size ``size`` [m]."""
        return measure_beam_size(lambda n: self.vbsm.sample(self.rng, size, n), **self.measurement).mean

    def restore(self) -> None:
        self.model.set_correctors(self.start)


def smallest_size(model: Any, knobs: KnobSet) -> tuple[float, np.ndarray]:
    """Smallest noiseless beam size over the knobs' amplitudes, and the amplitudes."""
    start = np.array(model.correctors(), dtype=float)
    n = knobs.count

    def emittance(a: np.ndarray) -> float:
        model.set_correctors(start + knobs.corrector_change(a))
        return float(model.vertical_emittance())

    def size(a: np.ndarray) -> float:
        model.set_correctors(start + knobs.corrector_change(a))
        return float(model.beam_size()) * 1e6

    h = knobs.k15 * 0.1
    grad = np.array([(emittance(h[i] * np.eye(n)[i]) - emittance(-h[i] * np.eye(n)[i])) / (2 * h[i])
                     for i in range(n)])
    newton = -grad / knobs.eigenvalues  # knobs diagonalise the model Hessian; eigenvalues are curvatures
    best = minimize(size, newton, method="L-BFGS-B", options={"maxiter": 500})
    value, amplitudes = (best.fun, best.x) if best.fun <= size(newton) else (size(newton), newton)
    model.set_correctors(start)
    return value * 1e-6, amplitudes


def run_method(opt: Any, machine: Machine, threshold: float, budget: int) -> int | None:
    """Drive ``opt`` until a setting reaches ``threshold``; its setting count, or None."""
    machine.settings = 0
    try:
        while not opt.done and machine.settings < budget:
            genes = opt.ask()[0]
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


def trial(seed: int, args: argparse.Namespace, cfg: dict[str, Any]) -> dict[str, Any]:
    """All three methods on one seed's ring."""
    t0 = time.perf_counter()
    ring = SimulatedRing(seed, args.state)
    if args.model == "surrogate":
        validated = dict(SURROGATE_DEFAULTS, **load_config(None)["ring"].get("surrogate", {}))
        model = ring.surrogate(max_kick_change_rad=np.inf, max_skew_change_per_m=np.inf)
    else:
        model = ring
    knobs = build_knobs(model)
    knobs8, magnets = knobs.subset(8), knobs.magnets()
    vbsm = VBSMNoise(load_config(None)["ioc"])
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence([seed, 2026]).spawn(len(METHODS) + 1)]
    s0 = float(model.beam_size())
    s_min, a_min = smallest_size(model, knobs8)
    threshold = s0 - 0.9 * (s0 - s_min)
    probe = Machine(model, knobs8, vbsm, rngs[-1], cfg["measurement"])
    noise = float(np.std([probe.measure(s0) for _ in range(args.noise_repeats)], ddof=1))
    out: dict[str, Any] = {"seed": seed, "start_size_m": s0, "best8_size_m": s_min, "threshold_m": threshold,
                           "noise_m": noise, "optimum_in_k15": (np.abs(a_min) / knobs8.k15).max().round(2).item()}
    for name, rng in zip(METHODS, rngs):
        ks = magnets if name == "rcds_magnets81" else knobs8
        problem = Problem.symmetric(args.range_k15 * ks.k15)
        if args.model == "surrogate":
            limits = range_limits(validated, len(ring.kicker_names), ks.vectors.shape[0])
            out[name + "_box_over_validated"] = round(float((box_excursion(ks, np.asarray(problem.upper)) / limits).max()), 2)
        x0 = np.zeros(ks.count)
        if name.startswith("rcds"):
            opt = RCDS(problem, x0, noise=noise, **dict(cfg["rcds"], max_eval=args.budget))
        else:
            opt = KnobScan(problem, x0, ks.step_sizes, noise=noise, **cfg["scan"])
        t = time.perf_counter()
        out[name] = run_method(opt, Machine(model, ks, vbsm, rng, cfg["measurement"]), threshold, args.budget)
        out[name + "_s"] = round(time.perf_counter() - t, 2)
    out["trial_s"] = round(time.perf_counter() - t0, 2)
    print(json.dumps(out), flush=True)
    return out


def summarise(counts: list[int | None], budget: int) -> dict[str, Any]:
    """Median (None counted as infinite), the counts, and how many reached the target."""
    values = np.array([np.inf if c is None else c for c in counts], dtype=float)
    median = float(np.median(values))
    return {"median_settings": None if not np.isfinite(median) else median, "settings": counts,
            "reached": int(np.isfinite(values).sum()), "budget": budget}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=list(range(1, 11)))
    parser.add_argument("--state", default="uncorrected", choices=["uncorrected", "corrected"])
    parser.add_argument("--model", default="ring", choices=["surrogate", "ring"])
    parser.add_argument("--budget", type=int, default=3000, help="settings at most per method and seed")
    parser.add_argument("--range-k15", type=float, default=2.0, help="gene bounds in units of k15")
    parser.add_argument("--noise-repeats", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2, help="processes (results do not depend on it)")
    args = parser.parse_args()
    cfg = algorithm_settings(load_config(None)["algorithms"])
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        trials = list(pool.map(trial, args.seeds, [args] * len(args.seeds), [cfg] * len(args.seeds)))
    result: dict[str, Any] = {name: summarise([t[name] for t in trials], args.budget) for name in METHODS}
    knobs8, magnets = result["rcds_knobs8"]["median_settings"], result["rcds_magnets81"]["median_settings"]
    result.update(
        seeds=args.seeds,
        model=("SimulatedRing.surrogate(): linear response at the start setting, validity limits lifted "
               "(see *_box_over_validated)") if args.model == "surrogate" else "SimulatedRing (pyAT)",
        state=args.state,
        range_k15=args.range_k15,
        criterion="settings until one with true beam size removing 90% of the excess removable by the first 8 knobs",
        magnets_over_knobs8=None if knobs8 is None or magnets is None else magnets / knobs8,
        targets={"rcds_knobs8_median_at_most": 60, "magnets_over_knobs8_at_least": 3},
        trials=trials,
        machine={"python": platform.python_version(), "cpus": os.cpu_count()},
        wall_s=round(time.perf_counter() - t0, 1),
    )
    emit(result, "tuning")


if __name__ == "__main__":
    main()
