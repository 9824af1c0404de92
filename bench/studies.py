"""Benchmark: ga-genes trials per second on Dask, local and external, and the full Table II estimate.

Each measurement runs the narrow range only (the five gene sets, SPEA2 30 x 30,
surrogate model) on ``--lattices`` fresh lattices with an empty trial cache, on
a local Dask cluster of 1 and of 2 workers and on an external one: a ``dask
scheduler`` and two ``dask worker`` processes started separately on loopback.
The wall time includes starting the local cluster (not the external one) and
each worker's first (design-lattice) build.

Keys: ``trials_per_s`` (local, by worker count), ``trials_per_s_external_2``;
``table2_estimated_s``, the 2-worker run's wall time (start-up included, paid once as a real
run pays it) plus the trials it did not run of the 179 at its mean trial wall time over 2
workers; ``table2_steady_state_s``, 179 times the mean trial wall time over 2 workers;
``table2_cpu_s``, 179 times the mean trial CPU time over 2 workers, what the study takes on 2
otherwise idle cores (the wall figures grow with the load others put on the machine, reported
with each run).  With ``--table2`` it also runs the 179 trials on 2 local workers:
``table2_measured_s``, the wall time the estimate stands for.

Run: ``.venv/bin/python bench/studies.py [--lattices 16] [--table2]`` (about 4 minutes on an idle
machine, 7 more with ``--table2``).  Prints the JSON and writes ``bench/results/studies.json``.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
for _key in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_key, "1")

from report import emit, machine  # bench/report.py (scripts run from bench/)

from tuner.config import load_config
from tuner.studies import ga_genes
from tuner.studies.executor import Execution

PAPER_TRIALS = 179
TARGET_S = 600


def measure(execution: Execution, lattices: int) -> dict:
    """Wall time and rates of ``lattices`` narrow-range trials (seeds 1..lattices) on ``execution``."""
    cfg = load_config(None)
    cfg["studies"]["ga_genes"].update(lattices=lattices, first_lattice=1)
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        data = ga_genes.run(cfg, Path(out), execution, ranges=["narrow"])
        wall = time.perf_counter() - t0
    facts = data["facts"]
    return {"wall_s": round(wall, 1), "trials": lattices, "trials_per_s": lattices / wall,
            "mean_trial_s": facts["mean_trial_s"], "mean_model_s": facts["mean_model_s"],
            "mean_cpu_s": facts["mean_cpu_s"], "load_avg_1min": [round(load, 2), round(os.getloadavg()[0], 2)]}


def table2_estimate(run: dict) -> float:
    """Wall time of the 179 trials from ``run`` (2 workers): its wall time plus the trials it did not run at
    its mean trial wall time over the 2 workers (a run's start-up is paid once, not per trial)."""
    return run["wall_s"] + max(PAPER_TRIALS - run["trials"], 0) * run["mean_trial_s"] / 2


def external_cluster(port: int, workers: int) -> list[subprocess.Popen]:
    """A ``dask scheduler`` on 127.0.0.1:``port`` and ``workers`` single-threaded ``dask worker`` processes."""
    dask = str(Path(sys.executable).with_name("dask"))
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parent.parent))
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "env": env}
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], **quiet)]
    procs += [subprocess.Popen([dask, "worker", f"tcp://127.0.0.1:{port}", "--nthreads", "1", "--nworkers", "1",
                                "--host", "127.0.0.1", "--no-dashboard"], **quiet) for _ in range(workers)]
    return procs


def measure_external(lattices: int, workers: int = 2) -> dict:
    """:func:`measure` on an external scheduler with ``workers`` workers, once they have all connected."""
    from dask.distributed import Client

    with socket.socket() as probe:  # a free loopback port for the scheduler
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    procs = external_cluster(port, workers)
    try:
        with Client(f"tcp://127.0.0.1:{port}", timeout=120) as client:
            client.wait_for_workers(workers, timeout=300)
        return measure(Execution(scheduler=f"tcp://127.0.0.1:{port}", progress=False), lattices)
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            proc.wait(timeout=30)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lattices", type=int, default=16, help="trials per measurement")
    parser.add_argument("--table2", action="store_true", help="also run the 179 trials on 2 local workers")
    args = parser.parse_args()
    runs = {str(w): measure(Execution(workers=w, progress=False), args.lattices) for w in (1, 2)}
    external = measure_external(args.lattices)
    estimate = table2_estimate(runs["2"])
    result = {
        "trials_per_s": {w: round(r["trials_per_s"], 4) for w, r in runs.items()},
        "trials_per_s_external_2": round(external["trials_per_s"], 4),
        "table2_estimated_s": round(estimate, 1),
        "table2_steady_state_s": round(PAPER_TRIALS * runs["2"]["mean_trial_s"] / 2, 1),
        "table2_cpu_s": round(PAPER_TRIALS * runs["2"]["mean_cpu_s"] / 2, 1),
        "target_s": TARGET_S,
        "target_met": estimate <= TARGET_S,
        "runs": {**runs, "external_2": external},
        "what": "ga-genes narrow range, 5 gene sets, SPEA2 30x30, surrogate; per trial: ring + surrogate build "
                "(mean_model_s) and 5 GA runs; local wall time includes cluster start-up",
        "machine": machine(),
    }
    if args.table2:
        table2 = result["runs"]["table2"] = measure(Execution(workers=2, progress=False), PAPER_TRIALS)
        result["table2_measured_s"] = table2["wall_s"]
    emit(result, "studies")


if __name__ == "__main__":
    main()
