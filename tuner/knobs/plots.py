"""The paper's knob figures: eigenvalue spectrum (Fig. 1) and knob 1 against betatron phase (Fig. 2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tuner.knobs.knobset import KnobSet
from tuner.knobs.optics import count_crests

#: Corrector unit identifying the vertical kickers in a knob set.
KICKER_UNIT = "rad"


def kicker_mask(ks: KnobSet) -> np.ndarray:
    """Boolean mask of the kickers (correctors in rad) among ``ks.corrector_names``."""
    return np.array([u == KICKER_UNIT for u in ks.corrector_units])


def knob_wave(ks: KnobSet, knob: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(phase / 2 pi, relative kicker strength) of one knob, sorted by phase; needs stored phases."""
    if ks.phases is None or not np.all(np.isfinite(ks.phases[kicker_mask(ks)])):
        raise ValueError("this knob set has no betatron phases at the kickers "
                         "(build it from a ring, not a surrogate)")
    mask = kicker_mask(ks)
    turns = ks.phases[mask] / (2 * np.pi)
    strength = ks.vectors[mask, knob]
    order = np.argsort(turns, kind="stable")
    return turns[order], strength[order] / np.max(np.abs(strength))


def plot_spectrum(ks: KnobSet, path: Path) -> Path:
    """Fig. 1: eigenvalues normalised to the first, log scale; null (zero) eigenvalues are left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spectrum = ks.spectrum if ks.spectrum.size else ks.eigenvalues
    index = np.arange(1, spectrum.size + 1)
    keep = spectrum > 0
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogy(index[keep], spectrum[keep] / spectrum[0], "o", ms=4)
    ax.set_xlabel("eigenvalue index")
    ax.set_ylabel("eigenvalue / first eigenvalue")
    title = "Emittance Hessian spectrum"
    if not keep.all():
        title += f" ({np.count_nonzero(~keep)} null omitted)"
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_knob_phase(ks: KnobSet, path: Path, knob: int = 0) -> Path:
    """Fig. 2: kicker components of a knob against vertical betatron phase / 2 pi."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    turns, strength = knob_wave(ks, knob)
    crests = count_crests(turns, strength)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(turns, strength, "o-", ms=4, lw=1)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("vertical betatron phase / 2$\\pi$")
    ax.set_ylabel("relative kicker strength")
    ax.set_title(f"{ks.labels[knob]}: kicker components, {crests} crests")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_all(ks: KnobSet, out_dir: Path) -> list[Path]:
    """Write ``knobs_spectrum.png`` and, when phases are stored, ``knobs_knob1_phase.png`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [plot_spectrum(ks, out_dir / "knobs_spectrum.png")]
    if ks.phases is not None:
        paths.append(plot_knob_phase(ks, out_dir / "knobs_knob1_phase.png"))
    return paths
