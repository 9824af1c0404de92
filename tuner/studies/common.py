"""What every study shares: its output directory, knob model, trial seeds and run description."""

from __future__ import annotations

import json
import platform
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tuner.config import load_config

from .cache import trial_key
from .executor import Execution, RunStats


@dataclass(frozen=True)
class StudyContext:
    """Shipped once to every worker: the configuration sections and the model knobs (an eigen-knob per corrector)."""

    config: Mapping[str, Any]
    knobs: Any


def trial_rngs(study_seed: int, lattice_seed: int, n: int) -> list[np.random.Generator]:
    """``n`` independent generators of one trial, fixed by the study and lattice seeds alone."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(study_seed, spawn_key=(lattice_seed,)).spawn(n)]


def config_digest(config: Mapping[str, Any], sections: tuple[str, ...]) -> str:
    """Hash of the configuration sections a trial depends on (part of every trial's cache key)."""
    full = load_config(config)
    return trial_key({name: full[name] for name in sections})


def run_facts(execution: Execution, stats: RunStats, **extra: Any) -> dict[str, Any]:
    """JSON-able account of a study run: where it ran, computed/cached trials, wall time."""
    return {"execution": execution.describe(), "computed_trials": stats.computed, "cached_trials": stats.cached,
            "wall_s": round(stats.wall_s, 1), "python": platform.python_version(), **extra}


def write_json(path: Path, data: Any) -> Path:
    """Write indented JSON with a final newline."""
    path.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")
    return path


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (imported only when plotting)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def load_sections(config: Mapping[str, Any] | str | None) -> dict[str, Any]:
    """The configuration as a plain dict of sections (picklable, shipped to workers)."""
    return load_config(config)
