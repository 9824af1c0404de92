"""Map per-trial functions over local processes or a Dask cluster, skipping cached trials.

``run_trials(fn, params_list, context, cache, execution)`` calls
``fn(params, context)`` for every parameter set not already in ``cache`` and
returns all results in the order of ``params_list``.  Each trial seeds its own
random generators from its parameters, so the results do not depend on where
or in which order trials run.  Results are written to the cache as each trial
finishes, so an interrupted study resumes where it stopped.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any

from .cache import TrialCache

Trial = Callable[[Mapping[str, Any], Any], dict[str, Any]]

#: BLAS threading off for the physics in every worker (physics-notes: 10x slower otherwise).
_SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass(frozen=True)
class Execution:
    """Where trials run.

    Attributes:
        processes: local worker processes (0: in this process, serially); used without Dask.
        workers: start a local Dask cluster with this many single-threaded worker processes.
        scheduler: address of an existing Dask scheduler (takes precedence over ``workers``).
        progress: draw a progress bar on stderr.
    """

    processes: int = max(os.cpu_count() or 1, 1)
    workers: int | None = None
    scheduler: str | None = None
    progress: bool = True

    def describe(self) -> str:
        """Short human description, for reports."""
        if self.scheduler:
            return f"Dask cluster at {self.scheduler}"
        if self.workers:
            return f"local Dask cluster, {self.workers} workers"
        return f"{self.processes} local processes" if self.processes else "in-process"


@dataclass
class RunStats:
    """How many trials were computed and how many came from the cache, and the wall time [s]."""

    computed: int = 0
    cached: int = 0
    wall_s: float = 0.0


class Progress:
    """A one-line progress bar on stderr."""

    def __init__(self, label: str, total: int, done: int, enabled: bool) -> None:
        self.label, self.total, self.done, self.enabled = label, total, done, enabled
        self.start = time.perf_counter()
        self.draw()

    def step(self) -> None:
        self.done += 1
        self.draw()

    def draw(self) -> None:
        if not self.enabled or self.total == 0:
            return
        width = 30
        filled = int(width * self.done / self.total)
        elapsed = time.perf_counter() - self.start
        sys.stderr.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] "
                         f"{self.done}/{self.total} trials, {elapsed:.0f} s")
        if self.done == self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run_trials(fn: Trial, params_list: Sequence[Mapping[str, Any]], context: Any, cache: TrialCache,
               execution: Execution, label: str = "trials") -> tuple[list[dict[str, Any]], RunStats]:
    """Results of ``fn(params, context)`` for every entry of ``params_list``, in order, and run statistics."""
    t0 = time.perf_counter()
    results: list[dict[str, Any] | None] = [cache.load(p) for p in params_list]
    todo = [i for i, r in enumerate(results) if r is None]
    stats = RunStats(computed=len(todo), cached=len(params_list) - len(todo))
    progress = Progress(label, len(params_list), stats.cached, execution.progress)

    def finish(i: int, result: dict[str, Any]) -> None:
        cache.save(params_list[i], result)
        results[i] = result
        progress.step()

    if todo:
        for key, value in _SINGLE_THREAD.items():
            os.environ.setdefault(key, value)
        if execution.scheduler or execution.workers:
            _run_dask(fn, params_list, todo, context, execution, finish)
        elif execution.processes == 0:
            for i in todo:
                finish(i, fn(params_list[i], context))
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=min(execution.processes, len(todo)), mp_context=ctx) as pool:
                futures = {pool.submit(fn, params_list[i], context): i for i in todo}
                for future in as_completed(futures):
                    finish(futures[future], future.result())
    stats.wall_s = time.perf_counter() - t0
    return [r for r in results if r is not None], stats


def _run_dask(fn: Trial, params_list: Sequence[Mapping[str, Any]], todo: list[int], context: Any,
              execution: Execution, finish: Callable[[int, dict[str, Any]], None]) -> None:
    from dask.distributed import Client, LocalCluster
    from dask.distributed import as_completed as dask_completed

    cluster = None
    if execution.scheduler:
        client = Client(execution.scheduler)
    else:
        cluster = LocalCluster(n_workers=execution.workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        shared = client.scatter(context, broadcast=True)
        futures = {client.submit(fn, params_list[i], shared, pure=False): i for i in todo}
        for future in dask_completed(list(futures)):
            finish(futures[future], future.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
