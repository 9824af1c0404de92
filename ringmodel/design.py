"""The design ring of a configuration: generated (:mod:`ringmodel.lattice`) or read from a file.

:func:`design_parameters` checks the ``ring.lattice`` and ``ring.families`` sections without building
anything; :func:`design_ring` returns the 4D design lattice (element 0 at the VBSM) and its layout,
kept in the on-disk cache; :func:`check_design` finds the 6D closed orbit and the equilibrium of the
ideal ring, so a lattice that cannot store a beam is refused before any model is built on it.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
from collections.abc import Mapping
from typing import Any

import at
import numpy as np

from ringconfig import ConfigError

from .cache import cached
from .envelope import equilibrium, radiating_elements
from .lattice import LATTICE_DEFAULTS, build_design_lattice, lattice_parameters
from .lattice_file import design_from_file, file_digest, file_parameters
from .layout import GENERATED_FAMILIES, RingLayout
from .orbit_solver import OrbitSolver
from .roles import apply_roles, check_families


def design_parameters(ring_section: Mapping[str, Any]) -> dict[str, Any]:
    """The checked ``{"lattice": ..., "families": ...}`` of a ``ring`` section (reads a lattice file's bytes only).

    Raises:
        ConfigError: a bad ``ring.lattice`` or ``ring.families`` key or value, named in the message.
    """
    section = ring_section.get("lattice") or {}
    if not isinstance(section, Mapping):
        raise ConfigError("ring.lattice must be a mapping")
    families = ring_section.get("families") or None
    if "file" in section:
        if families is None:
            raise ConfigError("ring.families is needed with ring.lattice.file: name the elements of each role "
                              "(docs/rings.md)")
        lattice = file_parameters(section, LATTICE_DEFAULTS)
    else:
        lattice = lattice_parameters(dict(section))
    families = GENERATED_FAMILIES if families is None else families
    check_families(families)
    return {"lattice": lattice, "families": families}


def _build(params: Mapping[str, Any]) -> tuple[at.Lattice, dict[str, np.ndarray]]:
    selectors = check_families(params["families"])
    if "file" in params["lattice"]:
        return design_from_file(params["lattice"], selectors)
    ring = build_design_lattice(dict(params["lattice"]))
    return apply_roles(ring, selectors)


@functools.lru_cache(maxsize=4)
def _design(params_json: str) -> tuple[at.Lattice, dict[str, np.ndarray]]:
    return cached("design_ring", params_json, lambda: _build(json.loads(params_json)))


def design_ring(params: Mapping[str, Any]) -> tuple[at.Lattice, RingLayout]:
    """The 4D design lattice of checked ``params`` (shared: do not change it) and its layout.

    Raises:
        ConfigError: a role selects nothing or the wrong elements, or a file cannot be used.
    """
    key = dict(params)
    if "file" in params["lattice"]:
        key["file_sha256"] = file_digest(params["lattice"]["file"])
    ring, roles = _design(json.dumps(key, sort_keys=True))
    return ring, RingLayout.of(ring, roles)


def design_fingerprint(params: Mapping[str, Any]) -> str:
    """A hash of every design magnet strength (keys caches of results derived from the design)."""
    ring4 = design_ring(params)[0]
    digest = hashlib.sha256()
    for e in ring4:
        for attr in ("Length", "PolynomB", "PolynomA", "BendingAngle"):
            if hasattr(e, attr):
                digest.update(np.asarray(getattr(e, attr), dtype=float).tobytes())
    return digest.hexdigest()[:16]


def check_design(params: Mapping[str, Any]) -> None:
    """Refuse a design ring without a stable 6D closed orbit or without an equilibrium envelope.

    Raises:
        ConfigError: which of the two is missing, and pyAT's or the envelope's reason.
    """
    ring4, _ = design_ring(params)
    where = params["lattice"].get("file", "the generated ring")
    ring6 = copy.deepcopy(ring4)
    ring6.enable_6d()
    try:
        _, orbits, mats = OrbitSolver(ring6).solve(None)
    except Exception as exc:  # pyAT raises AtError, or LinAlgError on a singular one-turn matrix
        raise ConfigError(f"{where}: the ideal ring has no stable closed orbit ({type(exc).__name__}: {exc})") from exc
    try:
        equilibrium(ring6, radiating_elements(ring6), orbits, mats)
    except Exception as exc:
        raise ConfigError(f"{where}: the ideal ring has no equilibrium envelope ({type(exc).__name__}: {exc})") from exc
