"""The study's knob model, and the lattices tuned in each trial with their validity tracked.

Knobs come from a separate *model* lattice (``studies.model_seed``), built
once per study in the parent process, saved beside the results and shipped
to the workers; the lattices being tuned are other seeds.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tuner.config import load_config
from tuner.knobs import KnobSet
from tuner.knobs.model import load_or_build, model_key


def model_knobs_path(out_dir: Path, seed: int, state: str, config: Mapping[str, Any] | None) -> Path:
    """``<out_dir>/model_knobs_<seed>_<state>_<tag>.npz``, the tag from :func:`tuner.knobs.model.model_key`,
    so knobs built by an older ring model or configuration are never reused."""
    return Path(out_dir) / f"model_knobs_{seed}_{state}_{model_key(seed, state, config)[:10]}.npz"


def model_knobs(out_dir: Path, seed: int, state: str, config: Mapping[str, Any] | None) -> KnobSet:
    """Every eigen-knob of the model ring (``seed``, ``state``), from ``out_dir`` if already built."""
    path = model_knobs_path(out_dir, seed, state, config)
    return load_or_build(path, seed, state, config, provenance={"model_seed": seed, "model_state": state})[0]


def knob_digest(ks: KnobSet) -> str:
    """Hash of a knob set's vectors and eigenvalues, so cached trials follow the knobs they used."""
    h = hashlib.sha256(np.ascontiguousarray(ks.vectors).tobytes())
    h.update(np.ascontiguousarray(ks.eigenvalues).tobytes())
    return h.hexdigest()[:16]


class TunedLattice:
    """One misaligned ring seen by a trial: the model answering, and how far it was pushed.

    With ``model="surrogate"`` the ring's linear-response surrogate is used;
    ``validity="flag"`` lifts its range limits and records the largest
    corrector change relative to the validated range (``max_range_ratio``; the
    trial is flagged above 1), ``"relinearise"`` lets the surrogate
    re-linearise on the full ring beyond it.  ``model="full"`` uses the ring.
    """

    def __init__(self, seed: int, state: str, model: str, validity: str, config: Mapping[str, Any] | None) -> None:
        from ringmodel.ring import SimulatedRing
        from ringmodel.surrogate_options import SURROGATE_DEFAULTS, range_limits

        ring = SimulatedRing(seed, state, config=config)
        options = dict(SURROGATE_DEFAULTS, **(load_config(config)["ring"].get("surrogate") or {}))
        self.limits = range_limits(options, len(ring.kicker_names), len(ring.corrector_names))
        if model == "full":
            self.model = ring
        elif validity == "relinearise":
            self.model = ring.surrogate(relinearise=True)
        else:
            self.model = ring.surrogate(max_kick_change_rad=np.inf, max_skew_change_per_m=np.inf)
        self.start = np.array(self.model.correctors(), dtype=float)
        self.max_range_ratio = 0.0

    def set_change(self, change: np.ndarray) -> None:
        """Set the correctors to the start plus ``change`` (a value per corrector, kicks [rad], skews [1/m])."""
        self.max_range_ratio = max(self.max_range_ratio, float(np.max(np.abs(change) / self.limits)))
        self.model.set_correctors(self.start + change)

    def evaluate(self, changes: np.ndarray, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Noiseless beam sizes [m] (k,) and undulator readings [m] (k x 3) of ``changes`` (k x correctors) from the start."""
        changes = np.atleast_2d(changes)
        sizes, orbits = np.empty(len(changes)), []
        for i, change in enumerate(changes):
            self.set_change(change)
            sizes[i] = self.model.beam_size()
            orbits.append(self.model.undulator_bpm_readings(rng))
        return sizes, np.array(orbits, dtype=float)

    def beam_size(self) -> float:
        """Noiseless projected vertical beam size at the VBSM [m]."""
        return float(self.model.beam_size())

    def undulator_orbit(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Vertical readings of the three undulator BPMs [m]."""
        return np.asarray(self.model.undulator_bpm_readings(rng), dtype=float)
