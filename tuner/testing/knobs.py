"""A knob file of the raw magnets, for daemons that need knobs without a model lattice."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

#: Scale of one knob unit of a kicker [rad] and of a skew quad [1/m].
KICKER_SCALE, SKEW_SCALE = 1e-5, 1e-4
#: The diagonal model Hessian per scaled unit squared [m rad]: k15 is 2 scaled units
#: (20 urad of a kicker, 2e-4 1/m of a skew quad).
CURVATURE = 15e-12 / 4.0
#: The vertical beta function at the beam-size monitor the file assumes [m]: the squared beam size's
#: model Hessian (BO's prior) is this times the emittance's.
MONITOR_BETA = 10.0


def raw_knob_file(path: Path, machine: Mapping[str, Any] | None = None) -> Path:
    """Write raw-magnet knobs (identity basis) with diagonal model Hessians of the emittance and of the squared
    beam size to ``path`` and return it.

    The correctors are those of ``machine`` (a ``daemon.machine`` section; the packaged one by default).
    """
    from tuner.daemon.devices import corrector_names
    from tuner.daemon.settings import daemon_settings
    from tuner.knobs import KnobSet

    machine = machine if machine is not None else daemon_settings(None)["machine"]
    n_kick, n_skew = machine["kicker_count"], machine["skew_count"]
    scales = np.array([KICKER_SCALE] * n_kick + [SKEW_SCALE] * n_skew)
    hessian = np.diag(CURVATURE / scales**2)
    knobs = KnobSet.identity(corrector_names(machine), scales, units=["rad"] * n_kick + ["1/m"] * n_skew,
                             hessian=hessian)
    return replace(knobs, size_hessian=MONITOR_BETA * hessian).save(path)
