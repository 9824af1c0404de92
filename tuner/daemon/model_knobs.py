"""Knobs built from a model lattice at daemon start-up, cached in the data directory.

The model is a misaligned lattice named in ``daemon.model`` (its own error
seed and correction state), never the machine.  Building it takes tens of
seconds, so the full knob set is kept in ``<data dir>/model-knobs/`` under a
key made of the model seed, state and a hash of everything that shapes the
knobs (the ``ring`` and ``knobs`` configuration sections and the source of
the model and knob code, ``iocsim`` and ``tuner.knobs``); a restart with the
same model, configuration and code loads the file instead.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import tuner
from iocsim.cache import source_fingerprint

log = logging.getLogger("tuner.daemon")

CACHE_DIR = "model-knobs"


def code_fingerprint() -> str:
    """A hash of the source files that build model knobs (``iocsim/*.py``, ``tuner/knobs/*.py``)."""
    return source_fingerprint("iocsim", "tuner.knobs")


def cache_path(data_dir: Path, model: Mapping[str, Any], config: Mapping[str, Any]) -> Path:
    """The cache file of the model's knob set: ``model-knobs/model-s<seed>-<state>-<hash>.npz``."""
    shaping = {"seed": model["seed"], "state": model["state"], "ring": config.get("ring") or {},
               "knobs": config.get("knobs") or {}, "version": tuner.__version__, "code": code_fingerprint()}
    digest = hashlib.sha256(json.dumps(shaping, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return Path(data_dir) / CACHE_DIR / f"model-s{model['seed']}-{model['state']}-{digest}.npz"


def model_knobs(model: Mapping[str, Any], config: Mapping[str, Any], names: Sequence[str],
                data_dir: Path) -> tuple[Any, str]:
    """The first ``model["count"]`` knobs of the model lattice, and a sentence saying where they came from.

    Args:
        model: the ``daemon.model`` settings (``seed``, ``state``, ``count``).
        config: the whole configuration (its ``ring`` and ``knobs`` sections shape the knobs).
        names: corrector names in setpoint order; the knobs must cover exactly these.
        data_dir: the run archive directory; the cache lives below it.
    """
    from tuner.knobs import KnobFileError, KnobSet, build_knobs

    path = cache_path(data_dir, model, config)
    where = f"model lattice seed {model['seed']}, state {model['state']}, not the machine"
    knobs = None
    if path.is_file():
        try:
            knobs = KnobSet.load(path, names)
            origin = f"loaded from the cache {path}"
        except KnobFileError as exc:
            log.warning("ignoring unreadable model knob cache %s: %s", path, exc)
    if knobs is None:
        from iocsim.ring import SimulatedRing

        log.info("no knob file configured: building knobs from the %s (takes a while)", where)
        ring = SimulatedRing(seed=model["seed"], state=model["state"], config=config)
        knobs = build_knobs(ring, config=config, provenance={"built_by": "tuner daemon at start-up"})
        knobs.check_corrector_names(names, "model knobs")
        path.parent.mkdir(parents=True, exist_ok=True)
        knobs.save(path)
        origin = f"built now and cached in {path}"
    knobs = knobs.subset(min(model["count"], knobs.count))
    return knobs, f"no knob file configured: {knobs.count} knobs from the {where}; {origin}"
