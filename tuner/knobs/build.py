"""Knobs from a model ring: Hessian in the scaled space, its eigendecomposition, sign fixing."""

from __future__ import annotations

import datetime as _dt
import subprocess
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

import tuner
from tuner.knobs.hessian import full_finite_difference_hessian, gauss_newton_hessian, squared_beam_size
from tuner.knobs.knobset import KnobSet, fix_signs
from tuner.knobs.optics import corrector_phases
from tuner.knobs.settings import KnobSettings, knob_settings

#: Eigenvalues below this fraction of the largest are round-off: stored as exactly 0 (null directions).
NULL_FRACTION = 1e-12


def code_version() -> str:
    """Package version, plus the git commit when running from a checkout (not from an installed copy)."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():  # site-packages: a repository around it would give a wrong commit
        return tuner.__version__
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=5, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return tuner.__version__
    return f"{tuner.__version__}+g{commit}"


def eigen_knobs(hessian: np.ndarray, corrector_names: Sequence[str], settings: KnobSettings, *,
                phases: np.ndarray | None = None, provenance: Mapping[str, Any] | None = None) -> KnobSet:
    """All eigen-knobs of a physical Hessian (m x m), in descending eigenvalue order.

    The Hessian is taken to the scaled space ``H_s = S H S`` (``S`` the diagonal
    of per-family scales), symmetrised and diagonalised; eigenvectors get the
    sign convention of :func:`fix_signs` and map back as ``v = S w``.
    Eigenvalues below ``NULL_FRACTION`` of the largest are set to 0 (their
    k15 is then infinite): directions the model cannot see.
    """
    names = tuple(corrector_names)
    hessian = np.asarray(hessian, dtype=float)
    if hessian.shape != (len(names), len(names)) or not np.all(np.isfinite(hessian)):
        raise ValueError(f"hessian must be a finite {len(names)} x {len(names)} array, got shape {hessian.shape}")
    scales = settings.scales(names)
    scaled = hessian * np.outer(scales, scales)
    values, vectors = np.linalg.eigh(0.5 * (scaled + scaled.T))
    order = np.argsort(values, kind="stable")[::-1]
    values, vectors = values[order], fix_signs(vectors[:, order])
    values = np.where(values > NULL_FRACTION * max(values[0], 0.0), values, 0.0)
    return KnobSet(names, settings.units(names), scales, scales[:, None] * vectors, values, "eigen",
                   tuple(f"K{i + 1}" for i in range(len(names))), settings.step_rule, spectrum=values,
                   hessian=hessian, phases=phases, provenance=dict(provenance or {}),
                   default_count=settings.count)


def build_knobs(model: Any, *, config: Mapping[str, Any] | str | None = None,
                provenance: Mapping[str, Any] | None = None, surrogate: Any = None) -> KnobSet:
    """Eigen-knobs of the Gauss-Newton emittance Hessian of a ring or its surrogate, with the surrogate's
    Hessian of the squared beam size (central differences, the ``knobs.families`` steps) as ``size_hessian``.

    Args:
        model: a ``SimulatedRing`` (its ``surrogate()`` is used, and its lattice
            gives the corrector phases) or a surrogate with ``jacobian``.
        config: configuration source for the ``knobs:`` section.
        provenance: extra facts stored with the set (e.g. model seed and state).
        surrogate: ``model.surrogate()`` if already built (saves building it again).
    """
    if surrogate is None:
        surrogate = model.surrogate() if hasattr(model, "surrogate") else model
    settings = knob_settings(config).with_roles(surrogate.kicker_names, surrogate.skew_names)
    names = tuple(surrogate.corrector_names)
    phases = corrector_phases(model) if hasattr(model, "kicker_indices") else None
    facts: dict[str, Any] = {
        "model_seed": getattr(model, "seed", None),
        "model_state": getattr(model, "state", None),
        "method": "gauss-newton",
        "model_emittance_m_rad": float(surrogate.vertical_emittance()),
        "code_version": code_version(),
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }
    facts.update(provenance or {})
    knobs = eigen_knobs(gauss_newton_hessian(surrogate), names, settings, phases=phases, provenance=facts)
    size = full_finite_difference_hessian(surrogate, settings.fd_steps(names), squared_beam_size)
    return replace(knobs, size_hessian=0.5 * (size + size.T))
