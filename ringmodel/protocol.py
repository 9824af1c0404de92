"""What the corrections and the surrogate need of a ring model: a structural type, so they import no ring.

:class:`~ringmodel.ring.SimulatedRing` satisfies it; :mod:`ringmodel.surrogate` and
:mod:`ringmodel.coupling_correction` are typed against it, so the ring module imports them
and nothing imports the ring module back.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

import at
import numpy as np

from .envelope import Envelope
from .errors import MachineErrors
from .layout import RingLayout
from .orbit_solver import OrbitSolver


class RingModel(Protocol):
    """A radiating lattice with errors whose tuning correctors can be set and whose equilibrium can be read."""

    lattice: at.Lattice
    layout: RingLayout
    errors: MachineErrors
    solver: OrbitSolver
    radiating: Any
    quantum_floor: float
    kicker_indices: np.ndarray
    skew_indices: np.ndarray
    corrector_names: Sequence[str]
    kicker_names: Sequence[str]
    skew_names: Sequence[str]
    bpm_names: Sequence[str]
    undulator_bpm_names: Sequence[str]

    @property
    def start_orbit(self) -> np.ndarray | None: ...

    def correctors(self) -> np.ndarray: ...

    def set_correctors(self, values: Any) -> None: ...

    def solve(self, guess: np.ndarray | None, *, finish: float = 0.0,
              held: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray: ...

    def invalidate(self) -> None: ...

    def envelope(self) -> Envelope: ...

    def closed_orbit(self) -> np.ndarray: ...

    def beam_size(self) -> float: ...

    def bpm_readings(self, rng: np.random.Generator | None = None, plane: str = "y") -> np.ndarray: ...

    def undulator_bpm_readings(self, rng: np.random.Generator | None = None, plane: str = "y") -> np.ndarray: ...
