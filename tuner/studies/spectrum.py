"""Spectrum study (paper Figs. 1 and 2) for the study's model lattice, drawn by the knob plots."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from tuner.knobs.optics import count_crests
from tuner.knobs.plots import knob_wave, plot_knob_phase, plot_spectrum

from .common import load_sections, write_json
from .model import model_knobs
from .settings import study_settings

#: The paper's facts: eigenvalues decay exponentially; knob 1 has 9 crests for a vertical tune of 8.79.
PAPER_CRESTS = 9


def run(config: Mapping[str, Any] | str | None, out_dir: Path | None, state: str = "uncorrected") -> dict[str, Any]:
    """Write ``study_spectrum.png``, ``study_knob1_phase.png``, ``spectrum.json/.csv`` and ``spectrum.md``."""
    settings = study_settings(config)
    out = Path(out_dir or settings["out_dir"]) / "spectrum"
    out.mkdir(parents=True, exist_ok=True)
    ks = model_knobs(out, settings["model_seed"], state, load_sections(config))
    plot_spectrum(ks, out / "study_spectrum.png")
    plot_knob_phase(ks, out / "study_knob1_phase.png")
    spectrum = ks.spectrum if ks.spectrum.size else ks.eigenvalues
    positive = spectrum[spectrum > 0]
    crests = count_crests(*knob_wave(ks, 0))
    kick_share = float(np.sum((ks.scaled_vectors()[:, 0] ** 2)[np.array(ks.corrector_units) == "rad"]))
    data = {"model_seed": settings["model_seed"], "state": state, "eigenvalues": spectrum.tolist(),
            "null_eigenvalues": int(np.sum(spectrum <= 0)), "decades": float(np.log10(positive[0] / positive[-1])),
            "knob1_crests": int(crests), "knob1_kicker_share": round(kick_share, 4)}
    write_json(out / "spectrum.json", data)
    np.savetxt(out / "spectrum.csv", np.column_stack([np.arange(1, spectrum.size + 1), spectrum]),
               delimiter=",", header="index,eigenvalue_m_rad_per_scaled_unit2", comments="", fmt=["%d", "%.6e"])
    (out / "spectrum.md").write_text(report(data))
    return data


def report(d: dict[str, Any]) -> str:
    """Markdown: the two figures and the comparison with the paper's statements."""
    return "\n".join([
        "# Spectrum study (paper Figs. 1 and 2)", "",
        f"Model lattice seed {d['model_seed']}, {d['state']} state.", "",
        "![Fig. 1](study_spectrum.png)", "", "![Fig. 2](study_knob1_phase.png)", "",
        "| quantity | this model | paper |", "|---|---|---|",
        f"| decades spanned by the non-zero eigenvalues | {d['decades']:.1f} | exponential decay (Fig. 1) |",
        f"| null (round-off) eigenvalues | {d['null_eigenvalues']} | not stated |",
        f"| crests of knob 1 against vertical phase | {d['knob1_crests']} | {PAPER_CRESTS} (tune 8.79) |",
        (f"| kicker share of knob 1 (scaled units) | {d['knob1_kicker_share']:.2f} | skew quads small in the "
        "first knobs |"), "",
        (f"Knob 1 {'agrees' if d['knob1_crests'] == PAPER_CRESTS else 'differs'} with the paper's betatron wave "
        "of 9 crests; the spectrum falls over several decades as in Fig. 1 (our ring is a CESR-like model, so the "
        "exact eigenvalues differ)."), ""])
