"""Knobs built from a model lattice at daemon start-up, cached in the data directory.

The model is a misaligned lattice named in ``daemon.model`` (its own error
seed and correction state), never the machine.  The full knob set is kept in
``<data dir>/model-knobs/`` under the key of :func:`tuner.knobs.model.model_key`;
a restart with the same model, configuration and code loads the file instead
of spending tens of seconds building it again.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from tuner.knobs import KnobSet
from tuner.knobs.model import load_or_build, model_key

log = logging.getLogger("tuner.daemon")

CACHE_DIR = "model-knobs"


def cache_path(data_dir: Path, model: Mapping[str, Any], config: Mapping[str, Any]) -> Path:
    """The cache file of the model's knob set: ``model-knobs/model-s<seed>-<state>-<hash>.npz``."""
    digest = model_key(model["seed"], model["state"], config)[:12]
    return Path(data_dir) / CACHE_DIR / f"model-s{model['seed']}-{model['state']}-{digest}.npz"


def model_knobs(model: Mapping[str, Any], config: Mapping[str, Any], names: Sequence[str],
                data_dir: Path) -> tuple[KnobSet, str]:
    """The first ``model["count"]`` knobs of the model lattice, and a sentence saying where they came from.

    Args:
        model: the ``daemon.model`` settings (``seed``, ``state``, ``count``).
        config: the whole configuration (its ``ring`` and ``knobs`` sections shape the knobs).
        names: corrector names in setpoint order; the knobs must cover exactly these.
        data_dir: the run archive directory; the cache lives below it.
    """
    path = cache_path(data_dir, model, config)
    where = f"model lattice seed {model['seed']}, state {model['state']}, not the machine"
    if not path.is_file():
        log.info("no knob file configured: building knobs from the %s (takes a while)", where)
    knobs, built = load_or_build(path, model["seed"], model["state"], config, names=names,
                                 provenance={"built_by": "tuner daemon at start-up"})
    origin = f"built now and cached in {path}" if built else f"loaded from the cache {path}"
    knobs = knobs.subset(min(model["count"], knobs.count))
    return knobs, f"no knob file configured: {knobs.count} knobs from the {where}; {origin}"
