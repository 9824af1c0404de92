"""Benchmark: time to build the knobs from a model ring (prints JSON, writes bench/results/knobs.json).

Times the ring construction, the surrogate (linear response) build, the
Gauss-Newton Hessian with its eigendecomposition, and a save/load round trip,
for a few seeds.  Run: ``.venv/bin/python bench/knobs.py [--seeds 1 2] [--state corrected]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

for _key in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_key, "1")

import numpy as np  # noqa: E402

from iocsim.ring import SimulatedRing  # noqa: E402
from tuner.knobs import KnobSet, build_knobs, eigen_knobs, knob_settings  # noqa: E402
from tuner.knobs.hessian import gauss_newton_hessian  # noqa: E402
from tuner.knobs.optics import corrector_phases, count_crests  # noqa: E402
from tuner.knobs.plots import knob_wave  # noqa: E402


def measure(seed: int, state: str) -> dict:
    """Timings [s] and a few facts for one model ring."""
    t0 = time.perf_counter()
    ring = SimulatedRing(seed=seed, state=state)
    t1 = time.perf_counter()
    surrogate = ring.surrogate()
    t2 = time.perf_counter()
    settings = knob_settings()
    names = tuple(surrogate.corrector_names)
    ks = eigen_knobs(gauss_newton_hessian(surrogate), names, settings,
                     phases=corrector_phases(ring.lattice, names))
    t3 = time.perf_counter()
    full = build_knobs(ring)  # the library entry point, surrogate included
    t4 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        path = ks.save(Path(tmp) / "k.npz")
        KnobSet.load(path, names)
    t5 = time.perf_counter()
    np.testing.assert_allclose(full.vectors, ks.vectors, atol=1e-9)
    turns, strength = knob_wave(ks, 0)
    positive = ks.spectrum[ks.spectrum > 0]
    return {
        "seed": seed,
        "state": state,
        "ring_construction_s": t1 - t0,
        "surrogate_s": t2 - t1,
        "hessian_eig_phases_s": t3 - t2,
        "build_knobs_s": t4 - t3,
        "save_load_s": t5 - t4,
        "decades": float(np.log10(positive[0] / positive[-1])),
        "knob1_crests": count_crests(turns, strength),
        "eigenvalues_first8_pm": (ks.eigenvalues[:8] * 1e12).tolist(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--state", default="corrected", choices=["uncorrected", "corrected"])
    args = parser.parse_args()
    runs = [measure(seed, args.state) for seed in args.seeds]
    result = {
        "benchmark": "knobs",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "omp_threads": os.environ.get("OMP_NUM_THREADS")},
        "runs": runs,
        "build_knobs_s_max": max(r["build_knobs_s"] for r in runs),
    }
    text = json.dumps(result, indent=2)
    print(text)
    out = Path(__file__).resolve().parent / "results" / "knobs.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(text + "\n")


if __name__ == "__main__":
    main()
