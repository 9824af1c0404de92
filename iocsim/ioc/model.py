"""The ring model behind the IOC, evaluated on one worker thread.

All calls into the ring go through :class:`ModelWorker`, whose single worker
thread serialises them; the server's event loop only awaits the results, so
Channel Access traffic keeps flowing while pyAT recomputes.  Recomputation
requests that arrive while one is running are coalesced: only the newest
magnet values are evaluated next.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Snapshot:
    """Noiseless state of the machine after one recomputation (SI units)."""

    beam_size: float
    emittance: float
    count: int


class ModelWorker:
    """Owns the ring and evaluates it off the event loop.

    Args:
        ring: a :class:`iocsim.ring.SimulatedRing` (or its surrogate).
        seed: seeds the BPM noise stream.
    """

    def __init__(self, ring: Any, seed: int) -> None:
        self.ring = ring
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="iocsim-physics")
        self._bpm_rng = np.random.default_rng([seed, 2])
        self._pending: np.ndarray | None = None
        self._wake = asyncio.Event()
        self._count = 0
        self._running = False
        self.snapshot = self._evaluate(np.asarray(ring.correctors(), dtype=float))

    def _evaluate(self, values: np.ndarray) -> Snapshot:
        self.ring.set_correctors(values)
        self._count += 1
        return Snapshot(float(self.ring.beam_size()), float(self.ring.vertical_emittance()), self._count)

    def read_orbit(self) -> tuple[np.ndarray, np.ndarray]:
        """Noisy ring and undulator BPM readings [m], on the calling thread (use before serving)."""
        return (np.asarray(self.ring.bpm_readings(self._bpm_rng), dtype=float),
                np.asarray(self.ring.undulator_bpm_readings(self._bpm_rng), dtype=float))

    def request(self, values: np.ndarray) -> None:
        """Ask for the machine to be recomputed with magnet ``values`` [SI]."""
        self._pending = np.array(values, dtype=float)
        self._wake.set()

    async def run(self, on_snapshot: Callable[[Snapshot], Awaitable[None]]) -> None:
        """Serve recomputation requests forever, calling ``on_snapshot`` after each.

        A model that fails (e.g. no closed orbit for extreme magnet values)
        gives a snapshot of NaNs: the beam is lost until the magnets change.
        """
        loop = asyncio.get_running_loop()
        while True:
            await self._wake.wait()
            self._wake.clear()
            values, self._pending = self._pending, None
            if values is None:
                continue
            self._running = True
            try:
                self.snapshot = await loop.run_in_executor(self._executor, self._evaluate, values)
            except Exception:
                log.exception("ring model failed for the present magnet values")
                self.snapshot = Snapshot(float("nan"), float("nan"), self._count)
            finally:
                self._running = False
            await on_snapshot(self.snapshot)

    @property
    def idle(self) -> bool:
        """Whether no recomputation is pending or running."""
        return self._pending is None and not self._running

    async def orbit(self) -> tuple[np.ndarray, np.ndarray]:
        """Noisy ring and undulator BPM readings [m]."""
        return await asyncio.get_running_loop().run_in_executor(self._executor, self.read_orbit)

    def close(self) -> None:
        """Stop the worker thread after the running evaluation."""
        self._executor.shutdown(wait=True, cancel_futures=True)
