"""A readable text summary of a knob set (``tuner knobs show``)."""

from __future__ import annotations

import numpy as np

from tuner.knobs.knobset import KnobSet
from tuner.knobs.plots import kicker_mask


def summary(ks: KnobSet, rows: int | None = None) -> str:
    """Header with provenance and scaling, then one row per knob (first ``rows``, default all)."""
    rows = ks.count if rows is None else max(0, min(rows, ks.count))
    prov = ks.provenance
    kick = kicker_mask(ks)
    unit_of = np.array(ks.corrector_units)
    scaling = ", ".join(
        f"{u}: {', '.join(f'{s:g}' for s in sorted(set(ks.scales[unit_of == u])))}" for u in sorted(set(unit_of))
    )
    lines = [
        (f"knob set: {ks.kind}, {ks.count} knobs over {len(ks.corrector_names)} correctors "
         f"({int(kick.sum())} kickers, {int((~kick).sum())} others); default count {ks.default_count}"),
        (f"model: seed {prov.get('model_seed')}, state {prov.get('model_state')}, method {prov.get('method')}, "
         f"emittance {_pm(prov.get('model_emittance_m_rad'))} pm"),
        f"code {prov.get('code_version')}, created {prov.get('created')}",
        (f"scaled unit per family [{scaling}]; step rule: k15 raises emittance by "
         f"{ks.step_rule.emittance_increase * 1e12:g} pm, step = {ks.step_rule.step_fraction:.4g} * k15"),
    ]
    if ks.spectrum.size and ks.spectrum[0] > 0:
        positive = ks.spectrum[ks.spectrum > 0]
        decades = np.log10(positive[0] / positive[-1])
        lines.append(f"spectrum: {positive.size} non-zero eigenvalues spanning {decades:.1f} decades, "
                     f"{ks.spectrum.size - positive.size} null")
    size = ks.subset().size_curvature()
    if size is None:
        lines.append("beam-size Hessian: none (BO:PRIOR MODEL is refused with this set; rebuild it from a model)")
    else:
        diagonal = np.diag(size)
        off = np.abs(size - np.diag(diagonal))
        lines.append(f"beam-size Hessian (BO's model prior): largest off-diagonal / mean diagonal "
                     f"{off.max() / diagonal.mean():.2g} over the first {ks.default_count} knobs")
    lines.append("")
    lines.append(f"{'knob':>6} {'curvature':>11} {'rel.':>9} {'k15':>9} {'step':>9} {'kick %':>7}  "
                 "largest component")
    lines.append(f"{'':>6} {'[pm/u^2]':>11} {'':>9} {'[u]':>9} {'[u]':>9} {'':>7}  "
                 "(u: one knob unit, a unit step along the knob in the scaled space)")
    scaled = ks.scaled_vectors()
    first = ks.eigenvalues[0]
    for j in range(rows):
        w2 = scaled[:, j] ** 2
        share = 100 * w2[kick].sum() / w2.sum()
        top = int(np.argmax(np.abs(scaled[:, j])))
        rel = ks.eigenvalues[j] / first if np.isfinite(first) and first != 0 else np.nan
        lines.append(
            f"{ks.labels[j]:>6} {ks.eigenvalues[j] * 1e12:11.4g} {rel:9.3g} {ks.k15[j]:9.3g} "
            f"{ks.step_sizes[j]:9.3g} {share:7.1f}  "
            f"{ks.corrector_names[top]} {ks.vectors[top, j]:+.3g} {ks.corrector_units[top]}/u"
        )
    return "\n".join(lines)


def _pm(value: object) -> str:
    return f"{value * 1e12:.3f}" if isinstance(value, (int, float)) else "?"
