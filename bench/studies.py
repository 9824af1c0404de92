"""Benchmark: ga-genes trials per second on 1 and 2 local Dask workers, and the full Table II estimate.

Each measurement runs the narrow range only (the five gene sets, SPEA2 30 x 30,
surrogate model) on ``--lattices`` fresh lattices with an empty trial cache;
the wall time includes starting the local cluster and each worker's first
(design-lattice) build.  ``table2_estimated_s`` is 179 trials at the 2-worker rate;
``table2_steady_state_s`` is 179 times the mean trial time over 2 workers (no start-up).

Run: ``.venv/bin/python bench/studies.py [--lattices 16]`` (about 2.5 minutes; fewer lattices overweight the start-up).
Prints the JSON and writes ``bench/results/studies.json``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
for _key in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_key, "1")

from report import emit  # bench/report.py (scripts run from bench/)

from tuner.config import load_config
from tuner.studies import ga_genes
from tuner.studies.executor import Execution

PAPER_TRIALS = 179
TARGET_S = 600


def measure(workers: int, lattices: int, first: int) -> dict:
    """Wall time and rates of ``lattices`` narrow-range trials on ``workers`` local Dask workers."""
    cfg = load_config(None)
    cfg["studies"]["ga_genes"].update(lattices=lattices, first_lattice=first)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        data = ga_genes.run(cfg, Path(out), Execution(workers=workers, progress=False), ranges=["narrow"])
        wall = time.perf_counter() - t0
    return {"wall_s": round(wall, 1), "trials": lattices, "trials_per_s": lattices / wall,
            "mean_trial_s": data["facts"]["mean_trial_s"], "mean_model_s": data["facts"]["mean_model_s"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lattices", type=int, default=16, help="trials per measurement")
    args = parser.parse_args()
    load_start = os.getloadavg()[0]
    runs = {str(w): measure(w, args.lattices, 1) for w in (1, 2)}
    rate2 = runs["2"]["trials_per_s"]
    result = {
        "trials_per_s": {w: round(r["trials_per_s"], 4) for w, r in runs.items()},
        "table2_estimated_s": round(PAPER_TRIALS / rate2, 1),
        "table2_steady_state_s": round(PAPER_TRIALS * runs["2"]["mean_trial_s"] / 2, 1),
        "target_s": TARGET_S,
        "target_met": PAPER_TRIALS / rate2 < TARGET_S,
        "runs": runs,
        "what": "ga-genes narrow range, 5 gene sets, SPEA2 30x30, surrogate; per trial: ring + surrogate build "
                "(mean_model_s) and 5 GA runs; wall time includes cluster start-up",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "load_avg_1min_at_start": round(load_start, 2),
                    "load_avg_1min_at_end": round(os.getloadavg()[0], 2)},
    }
    emit(result, "studies")


if __name__ == "__main__":
    main()
