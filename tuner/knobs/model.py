"""Knob sets built from a model lattice, kept in a file keyed by everything that shapes them.

A model is a misaligned ring of its own error seed and correction state
(never the machine).  Building its knobs takes tens of seconds, so the
daemon and the studies keep them on disk; the key hashes the seed, the state,
the ``ring`` and ``knobs`` configuration sections and the source of the code
that builds them (``iocsim``, ``tuner.knobs``), so a changed model is never
served from an old file.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import tuner
from ringmodel.cache import source_fingerprint
from tuner.config import load_config
from tuner.knobs.knobfile import KnobFileError
from tuner.knobs.knobset import KnobSet

log = logging.getLogger(__name__)


def model_key(seed: int, state: str, config: str | Path | Mapping[str, Any] | None) -> str:
    """16-hex-digit hash of what shapes the model's knobs (seed, state, configuration, code)."""
    cfg = load_config(config)
    shaping = {"seed": seed, "state": state, "ring": cfg.get("ring") or {}, "knobs": cfg.get("knobs") or {},
               "version": tuner.__version__, "code": source_fingerprint("ringmodel", "tuner.knobs")}
    return hashlib.sha256(json.dumps(shaping, sort_keys=True, default=str).encode()).hexdigest()[:16]


def load_or_build(path: Path, seed: int, state: str, config: str | Path | Mapping[str, Any] | None, *,
                  names: Sequence[str] | None = None, provenance: Mapping[str, Any] | None = None
                  ) -> tuple[KnobSet, bool]:
    """The model's knob set from ``path``, or built from the model and saved there; and whether it was built.

    An unreadable file, or one whose corrector names differ from ``names``,
    is logged and replaced.
    """
    path = Path(path)
    if path.is_file():
        try:
            return KnobSet.load(path, names), False
        except KnobFileError as exc:
            log.warning("ignoring unreadable model knob file %s: %s", path, exc)
    from ringmodel.ring import SimulatedRing
    from tuner.knobs.build import build_knobs

    ring = SimulatedRing(seed, state, config=config)
    knobs = build_knobs(ring, config=config, provenance=provenance)
    if names is not None:
        knobs.check_corrector_names(names, "model knobs")
    path.parent.mkdir(parents=True, exist_ok=True)
    knobs.save(path)
    return knobs, True
