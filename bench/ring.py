"""Benchmark: speed and accuracy of the simulated ring's physics.

Measured in one run on one machine (figures vary ~30% with load):

* ``elements``, ``correctors``: the ring's size and its tuning correctors (kickers and skew quads);
* ``model_build_s``: with a cold cache, the corrected model ring, its surrogate, the Hessian and the
  knobs (what the daemon builds at its first start), and ``model_build_parts_s`` its split into
  ``corrected_state`` (the errors, orbit and coupling corrections with their ideal-ring response),
  ``surrogate`` and ``hessian_knobs``;
* ``full_eval_ms``: median ms of one full evaluation (set the tuning correctors,
  6D closed orbit, equilibrium envelope, vertical emittance and beam size);
* ``ohmi_eval_ms``: the same through pyAT's ``at.ohmi_envelope`` (with its own
  ``find_orbit6``), and ``speedup_vs_ohmi`` = ohmi / full;
* ``surrogate_eval_us``: median us of one surrogate evaluation (set, emittance,
  beam size), ``surrogate_speedup`` = full / surrogate;
* ``surrogate_build_s``: time to build the surrogate from the full model;
* ``surrogate_rel_error``: max and median relative error of the surrogate's
  vertical emittance and beam size over random corrector changes drawn
  uniformly within +-(kick, skew) for each range in ``ranges``.

Run: ``.venv/bin/python bench/ring.py [--seed 1] [--repeats 40] [--config FILE]``.  Prints the
JSON and writes ``bench/results/ring.json``, or ``ring_<ring>.json`` for ``--config`` (``<ring>`` the
folder of a ``ring.yaml``, else the file's stem).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import at
import numpy as np
from report import emit, machine  # bench/report.py (scripts run from bench/)

from ringconfig import load_config
from ringmodel.ring import SimulatedRing
from tuner.knobs.build import build_knobs


def _short(x: float) -> str:
    """``5e-06``, ``3.5e-05``: e-notation without trailing zeros (the JSON keys of the error ranges)."""
    return f"{x:.1e}".replace(".0e", "e")


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--config", type=Path, default=None,
                        help="configuration of the ring (default: the packaged generated ring)")
    args = parser.parse_args(argv)
    config = load_config(args.config)

    build_parts_s = _cold_model_build(args.seed, config)
    ring = SimulatedRing(args.seed, config=config)
    nk, ns = len(ring.kicker_names), len(ring.skew_names)
    x0 = ring.correctors()
    rng = np.random.default_rng(0)
    changes = [np.r_[rng.normal(0, 1e-6, nk), rng.normal(0, 1e-5, ns)] for _ in range(args.repeats)]
    it = iter(range(10**9))

    def full() -> None:
        ring.set_correctors(x0 + changes[next(it) % len(changes)])
        ring.vertical_emittance()
        ring.beam_size()

    def ohmi() -> None:
        ring.set_correctors(x0 + changes[next(it) % len(changes)])
        at.ohmi_envelope(ring.lattice)

    full()
    full_s = _median_time(full, args.repeats)
    ohmi_s = _median_time(ohmi, max(args.repeats // 2, 5))
    ring.set_correctors(x0)

    t0 = time.perf_counter()
    sur = ring.surrogate()
    sur_build_s = time.perf_counter() - t0

    def fast() -> None:
        sur.set_correctors(x0 + changes[next(it) % len(changes)])
        sur.vertical_emittance()
        sur.beam_size()

    for _ in range(100):
        fast()
    sur_s = _median_time(fast, 2000)

    errors = {}
    for kick, skew in ((5e-6, 5e-5), (20e-6, 2e-4), (35e-6, 3.5e-4), (50e-6, 5e-4)):
        e_emit, e_size = [], []
        for _ in range(10):
            x = x0 + np.r_[rng.uniform(-kick, kick, nk), rng.uniform(-skew, skew, ns)]
            ring.set_correctors(x)
            sur.set_correctors(x)
            e_emit.append(abs(sur.vertical_emittance() / ring.vertical_emittance() - 1))
            e_size.append(abs(sur.beam_size() / ring.beam_size() - 1))
        errors[f"{_short(kick)}rad_{_short(skew)}per_m"] = {
            "emittance_max": float(np.max(e_emit)), "emittance_median": float(np.median(e_emit)),
            "beam_size_max": float(np.max(e_size)), "beam_size_median": float(np.median(e_size)),
        }
    ring.set_correctors(x0)

    result = {
        "seed": args.seed,
        "config": str(args.config) if args.config else None,
        "elements": len(ring.lattice),
        "correctors": nk + ns,
        "model_build_s": sum(build_parts_s.values()),
        "model_build_parts_s": build_parts_s,
        "full_eval_ms": full_s * 1e3,
        "ohmi_eval_ms": ohmi_s * 1e3,
        "speedup_vs_ohmi": ohmi_s / full_s,
        "surrogate_eval_us": sur_s * 1e6,
        "surrogate_speedup": full_s / sur_s,
        "surrogate_build_s": sur_build_s,
        "surrogate_rel_error": errors,
        "machine": machine(),
    }
    emit(result, "ring" if args.config is None else f"ring_{_ring_name(args.config)}")
    return result


def _ring_name(config: Path) -> str:
    return config.resolve().parent.name if config.name == "ring.yaml" else config.stem


def _cold_model_build(seed: int, config: dict) -> dict[str, float]:
    """Seconds to build the corrected model, its surrogate, and the Hessian and knobs with an empty model cache."""
    with tempfile.TemporaryDirectory(prefix="tuner-cold-cache-") as cold:
        before = os.environ.get("TUNER_CACHE_DIR")
        os.environ["TUNER_CACHE_DIR"] = cold
        try:
            t0 = time.perf_counter()
            model = SimulatedRing(seed, "corrected", config=config)
            t1 = time.perf_counter()
            surrogate = model.surrogate()
            t2 = time.perf_counter()
            build_knobs(model, config=config, surrogate=surrogate)
            t3 = time.perf_counter()
            return {"corrected_state": t1 - t0, "surrogate": t2 - t1, "hessian_knobs": t3 - t2}
        finally:
            if before is None:
                os.environ.pop("TUNER_CACHE_DIR")
            else:
                os.environ["TUNER_CACHE_DIR"] = before


if __name__ == "__main__":
    main()
