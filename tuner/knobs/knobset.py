"""KnobSet: a basis of corrector directions with its scaling, step sizes and provenance.

A knob set maps ``n`` knob amplitudes ``k`` onto a physical corrector change
``dx = vectors @ k`` (kicks in rad, skew strengths in 1/m).  Its columns are
orthonormal in the *scaled space* ``u = dx / scales``.  ``eigenvalues`` is the
model curvature along each knob, ``d2(emittance)/dk2`` [m rad per knob unit^2]:
the Hessian eigenvalues for eigen-knobs, the Hessian diagonal in that basis for
mixed knobs and raw magnets.  ``size_hessian``, when the model gave one, is the
Hessian of the squared beam size at the beam-size monitor, what a tuning run
measures: it is not diagonal in the knobs (the monitor sees the local coupling
and dispersion as well as the emittance), and :meth:`KnobSet.size_curvature`
gives it in knob units.  The file format is described in ``docs/knobs.md``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tuner.knobs.knobfile import (FORMAT_NAME, FORMAT_VERSION, KnobFileError, names_difference, read_knob_file,
                                  write_knob_file)
from tuner.knobs.settings import StepRule

KINDS = ("eigen", "mixed", "identity")
#: Number of knobs rotated by :meth:`KnobSet.mixed`.
MIXED_COUNT = 8
SIGN_CONVENTION = ("each knob's largest-magnitude component in the scaled space is positive "
                   "(first such index on ties)")


def sylvester_hadamard(order: int) -> np.ndarray:
    """Normalised Sylvester Hadamard matrix (orthogonal, entries +-1/sqrt(order)); order a power of 2."""
    if order < 1 or order & (order - 1):
        raise ValueError(f"Hadamard order must be a power of two, got {order}")
    h = np.ones((1, 1))
    while h.shape[0] < order:
        h = np.block([[h, h], [h, -h]])
    return h / np.sqrt(order)


def fix_signs(scaled: np.ndarray) -> np.ndarray:
    """Flip columns so each one's largest-magnitude entry is positive (see ``SIGN_CONVENTION``)."""
    rows = np.argmax(np.abs(scaled), axis=0)
    signs = np.where(scaled[rows, np.arange(scaled.shape[1])] < 0, -1.0, 1.0)
    return scaled * signs


def amplitude_for_increase(curvature: np.ndarray, increase: float) -> np.ndarray:
    """Knob amplitude k with 0.5 * curvature * k^2 = increase; inf where curvature <= 0, NaN if unknown."""
    curvature = np.asarray(curvature, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.sqrt(2.0 * increase / curvature)
    k[curvature <= 0] = np.inf
    return k


@dataclass(frozen=True, eq=False)
class KnobSet:
    """Knob directions over a fixed, ordered list of correctors.

    Attributes:
        corrector_names: correctors in order (rows of ``vectors``).
        corrector_units: physical unit of each corrector ("rad", "1/m").
        scales: physical size of one scaled unit of each corrector [its unit].
        vectors: (m, n) physical corrector change per unit knob.
        eigenvalues: (n,) curvature of the model emittance along each knob [m rad per knob unit^2].
        kind: "eigen", "mixed" or "identity".
        labels: one short name per knob ("K1", "M1", or the magnet name).
        step_rule: emittance increase defining k15 and the step fraction.
        spectrum: full eigenvalue spectrum of the scaled Hessian it came from (empty if none).
        hessian: (m, m) model Hessian in physical units [m rad per unit^2], or None.
        size_hessian: (m, m) model Hessian of the squared beam size at the beam-size monitor
            [m^2 per unit^2], or None.
        phases: (m,) vertical betatron phase at each corrector [rad] (NaN where unknown), or None.
        provenance: JSON-able facts about the model and code it came from.
        default_count: knobs taken by ``subset()`` without an argument (config ``knobs.count``).
    """

    corrector_names: tuple[str, ...]
    corrector_units: tuple[str, ...]
    scales: np.ndarray
    vectors: np.ndarray
    eigenvalues: np.ndarray
    kind: str
    labels: tuple[str, ...]
    step_rule: StepRule = StepRule()
    spectrum: np.ndarray = field(default_factory=lambda: np.zeros(0))
    hessian: np.ndarray | None = None
    phases: np.ndarray | None = None
    provenance: Mapping[str, Any] = field(default_factory=dict)
    default_count: int = MIXED_COUNT
    size_hessian: np.ndarray | None = None

    def __post_init__(self) -> None:
        m = len(self.corrector_names)
        names, units = tuple(self.corrector_names), tuple(self.corrector_units)
        object.__setattr__(self, "corrector_names", names)
        object.__setattr__(self, "corrector_units", units)
        object.__setattr__(self, "labels", tuple(self.labels))
        for attr in ("scales", "vectors", "eigenvalues", "spectrum"):
            object.__setattr__(self, attr, np.array(getattr(self, attr), dtype=float))
        for attr in ("hessian", "size_hessian", "phases"):
            if getattr(self, attr) is not None:
                object.__setattr__(self, attr, np.array(getattr(self, attr), dtype=float))
        if len(set(names)) != m or m == 0:
            raise ValueError("corrector_names must be a non-empty list of unique names")
        if len(units) != m:
            raise ValueError(f"corrector_units has {len(units)} entries, expected {m}")
        if self.scales.shape != (m,) or not np.all(np.isfinite(self.scales)) or np.any(self.scales <= 0):
            raise ValueError(f"scales must be {m} positive finite numbers")
        if self.vectors.ndim != 2 or self.vectors.shape[0] != m or self.vectors.shape[1] < 1:
            raise ValueError(f"vectors must have shape ({m}, n) with n >= 1, got {self.vectors.shape}")
        if not np.all(np.isfinite(self.vectors)):
            raise ValueError("vectors contain NaN or inf")
        n = self.vectors.shape[1]
        if self.eigenvalues.shape != (n,):
            raise ValueError(f"eigenvalues must have shape ({n},), got {self.eigenvalues.shape}")
        if len(self.labels) != n:
            raise ValueError(f"labels has {len(self.labels)} entries, expected {n}")
        object.__setattr__(self, "default_count", min(int(self.default_count), n))
        if self.default_count < 1:
            raise ValueError(f"default_count must be at least 1, got {self.default_count}")
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        for attr in ("hessian", "size_hessian"):
            value = getattr(self, attr)
            if value is not None and value.shape != (m, m):
                raise ValueError(f"{attr} must have shape ({m}, {m}), got {value.shape}")
            if value is not None and not np.all(np.isfinite(value)):
                raise ValueError(f"{attr} must be finite")
        if self.phases is not None and self.phases.shape != (m,):
            raise ValueError(f"phases must have shape ({m},), got {self.phases.shape}")
        for arr in (self.scales, self.vectors, self.eigenvalues, self.spectrum, self.hessian, self.size_hessian,
                    self.phases):
            if arr is not None:
                arr.flags.writeable = False

    # -- derived quantities -------------------------------------------------
    @property
    def count(self) -> int:
        """Number of knobs n."""
        return self.vectors.shape[1]

    @property
    def k15(self) -> np.ndarray:
        """Knob amplitude raising the model emittance by ``step_rule.emittance_increase`` [knob units]."""
        return amplitude_for_increase(self.eigenvalues, self.step_rule.emittance_increase)

    @property
    def step_sizes(self) -> np.ndarray:
        """Scan step per knob: ``step_rule.step_fraction * k15`` [knob units]."""
        return self.step_rule.step_fraction * self.k15

    def scaled_vectors(self) -> np.ndarray:
        """(m, n) knob vectors in the scaled space, where they are orthonormal."""
        return self.vectors / self.scales[:, None]

    def size_curvature(self) -> np.ndarray | None:
        """(n, n) model Hessian of the squared beam size in knob amplitudes [m^2 per knob unit^2], or None."""
        if self.size_hessian is None:
            return None
        h = self.vectors.T @ self.size_hessian @ self.vectors
        return 0.5 * (h + h.T)

    def corrector_change(self, amplitudes: np.ndarray) -> np.ndarray:
        """Physical corrector change for knob amplitudes of shape (n,) or (k, n) -> (m,) or (k, m)."""
        amplitudes = np.asarray(amplitudes, dtype=float)
        if amplitudes.shape[-1:] != (self.count,):
            raise ValueError(f"knob amplitudes must end in dimension {self.count}, got shape {amplitudes.shape}")
        return amplitudes @ self.vectors.T

    # -- derived sets -------------------------------------------------------
    def subset(self, n: int | None = None) -> KnobSet:
        """The first ``n`` knobs (``default_count`` when n is None)."""
        n = self.default_count if n is None else n
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= self.count:
            raise ValueError(f"subset size must be an integer in 1..{self.count}, got {n!r}")
        return replace(self, vectors=self.vectors[:, :n], eigenvalues=self.eigenvalues[:n], labels=self.labels[:n])

    def mixed(self) -> KnobSet:
        """The first 8 eigen-knobs rotated by a normalised Hadamard matrix.

        The result is orthonormal in the scaled space and spans the same space;
        each mixed knob has components of equal magnitude 1/sqrt(8) on the
        eight eigen-knobs, and its curvature is the mean of their eigenvalues.
        """
        if self.kind != "eigen" or self.count < MIXED_COUNT:
            raise ValueError(f"mixed() needs an eigen knob set with at least {MIXED_COUNT} knobs; "
                             f"this one is {self.kind!r} with {self.count}")
        q = sylvester_hadamard(MIXED_COUNT)
        return replace(
            self,
            vectors=self.vectors[:, :MIXED_COUNT] @ q,
            eigenvalues=(q**2).T @ self.eigenvalues[:MIXED_COUNT],
            kind="mixed",
            labels=tuple(f"M{i + 1}" for i in range(MIXED_COUNT)),
        )

    def magnets(self) -> KnobSet:
        """Raw magnets as knobs (identity basis) with this set's scales, Hessian and provenance."""
        raw = KnobSet.identity(self.corrector_names, self.scales, units=self.corrector_units,
                               hessian=self.hessian, step_rule=self.step_rule)
        return replace(raw, spectrum=self.spectrum, phases=self.phases, provenance=self.provenance,
                       size_hessian=self.size_hessian)

    @classmethod
    def identity(cls, corrector_names: Sequence[str], scales: Sequence[float] | np.ndarray, *,
                 units: Sequence[str] | None = None, hessian: np.ndarray | None = None,
                 step_rule: StepRule = StepRule()) -> KnobSet:
        """Raw magnets: knob j moves corrector j by ``scales[j]`` per unit.

        With a ``hessian`` (physical units) the curvatures, k15 and step sizes
        follow from its diagonal; without one they are NaN.
        """
        scales = np.asarray(scales, dtype=float)
        names = tuple(corrector_names)
        if scales.shape != (len(names),):
            raise ValueError(f"scales must have shape ({len(names)},), got {scales.shape}")
        curvature = np.full(len(names), np.nan) if hessian is None else np.diag(np.asarray(hessian)) * scales**2
        return cls(names, tuple(units) if units is not None else ("",) * len(names), scales, np.diag(scales),
                   curvature, "identity", names, step_rule, hessian=hessian, default_count=len(names))

    # -- checks -------------------------------------------------------------
    def check_corrector_names(self, expected: Sequence[str], source: str = "knob set") -> None:
        """Raise KnobFileError unless the corrector names equal ``expected`` in order."""
        expected = tuple(expected)
        if self.corrector_names != expected:
            raise KnobFileError(f"{source}: corrector names do not match the machine configuration: "
                                f"{names_difference(self.corrector_names, expected)}")

    # -- file I/O -----------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        """The JSON metadata entry written to the file."""
        return {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "kind": self.kind,
            "labels": list(self.labels),
            "corrector_names": list(self.corrector_names),
            "corrector_units": list(self.corrector_units),
            "units": {
                "scales": "corrector unit per scaled unit",
                "vectors": "corrector unit per knob unit",
                "eigenvalues": "m rad per knob unit^2",
                "spectrum": "m rad per scaled unit^2",
                "k15": "knob unit",
                "step_sizes": "knob unit",
                "hessian": "m rad per (corrector unit)^2",
                "size_hessian": "m^2 per (corrector unit)^2",
                "phases": "rad",
            },
            "scaling": "knob vectors are orthonormal in u = dx / scales",
            "sign_convention": SIGN_CONVENTION,
            "step_rule": {"emittance_increase_m_rad": self.step_rule.emittance_increase,
                          "step_fraction": self.step_rule.step_fraction},
            "default_count": self.default_count,
            "provenance": dict(self.provenance),
        }

    def save(self, path: str | Path) -> Path:
        """Write the set to ``path`` (an ``.npz`` archive with a JSON ``metadata`` entry) atomically."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "metadata": np.array(json.dumps(self.metadata(), indent=1)),
            "scales": self.scales, "vectors": self.vectors, "eigenvalues": self.eigenvalues,
            "k15": self.k15, "step_sizes": self.step_sizes, "spectrum": self.spectrum,
        }
        if self.hessian is not None:
            arrays["hessian"] = self.hessian
        if self.size_hessian is not None:
            arrays["size_hessian"] = self.size_hessian
        if self.phases is not None:
            arrays["phases"] = self.phases
        return write_knob_file(path, arrays)

    @classmethod
    def load(cls, path: str | Path, corrector_names: Sequence[str] | None = None) -> KnobSet:
        """Read a knob-set file; with ``corrector_names``, refuse a file for other correctors.

        Raises:
            KnobFileError: unreadable file, unknown format or version, inconsistent
                content, or corrector names different from ``corrector_names``.
        """
        path = Path(path)
        meta, arrays = read_knob_file(path)
        try:
            rule = meta["step_rule"]
            ks = cls(meta["corrector_names"], meta["corrector_units"], arrays["scales"], arrays["vectors"],
                     arrays["eigenvalues"], meta["kind"], meta["labels"],
                     StepRule(rule["emittance_increase_m_rad"], rule["step_fraction"]),
                     arrays["spectrum"], arrays.get("hessian"), arrays.get("phases"), meta["provenance"],
                     meta["default_count"], arrays.get("size_hessian"))
        except KeyError as exc:
            raise KnobFileError(f"{path}: missing entry {exc}") from exc
        except (TypeError, ValueError) as exc:
            raise KnobFileError(f"{path}: inconsistent content: {exc}") from exc
        for key in ("k15", "step_sizes"):
            if key not in arrays or not np.allclose(arrays[key], getattr(ks, key), rtol=1e-12, equal_nan=True):
                raise KnobFileError(f"{path}: stored {key} missing or inconsistent with eigenvalues and step rule")
        if corrector_names is not None:
            ks.check_corrector_names(corrector_names, str(path))
        return ks
