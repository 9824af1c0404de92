"""The "corrected" machine state: Levenberg-Marquardt dispersion and coupling correction.

As in CESR's standard low-emittance procedure, the correction minimises the
*measured* vertical dispersion and x-y coupling at the BPMs, with the ring's
vertical kickers and skew quadrupoles, while keeping the vertical orbit:

* vertical dispersion from the orbit change for an RF frequency shift of
  ``+-rf_shift_hz`` (energy change ``delta`` read from the orbit), read by the
  BPMs with their offsets, gains, rolls and noise;
* local coupling at each BPM, as phase-resolved (turn-by-turn) BPM data give
  it: the amplitude of each betatron mode in the other plane, seen through
  the BPM gains and rolls, with noise ``coupling_noise``;
* the vertical orbit itself.

Each observable is weighted by its expected measurement noise.  The response
matrix is that of the design model (the ideal ring, perfect BPMs), kept in
the on-disk cache (:mod:`ringmodel.cache`), as the control room's model knows nothing of the errors;
each iteration re-measures the machine with noise, so the result is limited
by BPM resolution and calibration, as on the real machine.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from typing import Any

import numpy as np

from ringconfig import check_keys

from .cache import cached
from .envelope import gauge_fixed_amatrix
from .protocol import RingModel
from .surrogate_options import SURROGATE_DEFAULTS, finite_difference_steps


#: Defaults of the ``ring.coupling_correction`` section.
COUPLING_DEFAULTS: dict[str, Any] = {
    "iterations": 3,
    "rf_shift_hz": 500.0,
    "coupling_noise": 5e-3,
    "measurement_averages": 4,
    "weight_orbit_m": 50e-6,
    "lm_damping": 1e-3,
}


def coupling_parameters(section: dict[str, Any] | None) -> dict[str, Any]:
    """Check the ``ring.coupling_correction`` section and merge it over the defaults."""
    return check_keys(section or {}, COUPLING_DEFAULTS, "ring.coupling_correction")


def _local_coupling(mats: np.ndarray, bpms: np.ndarray, read: Any) -> np.ndarray:
    """Phase-resolved coupling seen by the BPMs: (n, 4) dimensionless.

    At each BPM the normal-mode matrix is ``A_b = M_b A_0``; the BPMs see its x
    and y rows through their gains and rolls.  With each mode's phase fixed
    locally (x-mode x-row and y-mode y-row real), the y-mode amplitude in x
    over the y-mode amplitude in y, and the x-mode amplitude in y over that
    in x, are the two complex coupling coefficients (like Cbar_12, Cbar_22).
    """
    a0, _ = gauge_fixed_amatrix(mats[-1])
    rows = (mats[bpms] @ a0)[:, [0, 2], :4]  # (n, 2, 4): x and y rows of the betatron modes
    c, s = np.cos(read.roll), np.sin(read.roll)
    seen = np.empty_like(rows)
    seen[:, 0] = read.gain[:, :1] * (c[:, None] * rows[:, 0] + s[:, None] * rows[:, 1])
    seen[:, 1] = read.gain[:, 1:] * (-s[:, None] * rows[:, 0] + c[:, None] * rows[:, 1])
    phx = np.arctan2(seen[:, 0, 1], seen[:, 0, 0])
    phy = np.arctan2(seen[:, 1, 3], seen[:, 1, 2])

    def rotate(v: np.ndarray, ph: np.ndarray) -> np.ndarray:
        return np.stack([v[:, 0] * np.cos(ph) + v[:, 1] * np.sin(ph), -v[:, 0] * np.sin(ph) + v[:, 1] * np.cos(ph)], 1)

    y_in_x = rotate(seen[:, 0, 2:4], phy) / np.hypot(seen[:, 1, 2], seen[:, 1, 3])[:, None]
    x_in_y = rotate(seen[:, 1, 0:2], phx) / np.hypot(seen[:, 0, 0], seen[:, 0, 1])[:, None]
    return np.concatenate([y_in_x, x_in_y], axis=1)


def _observe(ring: RingModel, p: dict[str, Any], rng: np.random.Generator | None) -> np.ndarray:
    """Measured (dispersion, local coupling, orbit) at the BPMs, noise-weighted, stacked."""
    solver, lay, bpms = ring.solver, ring.layout, ring.errors.bpms
    res = bpms.resolution / np.sqrt(p["measurement_averages"])

    def noise(shape: tuple[int, ...], sigma: float) -> np.ndarray | float:
        return rng.normal(0.0, sigma, shape) if rng is not None else 0.0

    def read(df: float = 0.0) -> tuple[np.ndarray, float, np.ndarray]:
        orbit0, orbits, mats = solver.solve(ring.start_orbit, df=df)
        xy = orbits[lay.bpms][:, [0, 2]]
        return bpms.read(xy, None)[:, 1] + noise((len(xy),), res), float(orbit0[4]), mats

    y0, _, mats = read()
    yp, dp, _ = read(p["rf_shift_hz"])
    ym, dm, _ = read(-p["rf_shift_hz"])
    eta = (yp - ym) / (dp - dm)
    sigma_c = p["coupling_noise"]
    coupling = _local_coupling(mats, lay.bpms, bpms) + noise((len(lay.bpms), 4), sigma_c)
    sigma_eta = np.sqrt(2) * res / abs(dp - dm)
    return np.concatenate([eta / sigma_eta, coupling.ravel() / sigma_c, y0 / p["weight_orbit_m"]])


#: Builds the ideal model ring of a ``ring`` section given as JSON (the caller's, so this module needs no ring).
ModelFactory = Callable[[str], RingModel]


@functools.lru_cache(maxsize=2)
def _model_response(ring_json: str, design_key: str, model: ModelFactory) -> np.ndarray:
    """Response of the weighted observables to the tuning correctors in the ideal model.

    It takes a minute to compute, so it is kept in the on-disk cache under the
    configuration and ``design_key``, a fingerprint of the design magnets.
    """
    return cached("lm_response", f"{design_key}|{ring_json}", lambda: _compute_model_response(ring_json, model))


def _compute_model_response(ring_json: str, build: ModelFactory) -> np.ndarray:
    ring_section = json.loads(ring_json)
    model = build(ring_json)
    model.envelope()  # its closed orbit starts every search below (instead of pyAT's find_orbit6 each time)
    p = coupling_parameters(ring_section.get("coupling_correction"))
    x = model.correctors()
    o0 = _observe(model, p, None)
    options = check_keys(ring_section.get("surrogate") or {}, SURROGATE_DEFAULTS, "ring.surrogate")
    steps = finite_difference_steps(options, len(model.kicker_names), len(x))
    jac = np.empty((len(o0), len(x)))
    for j, h in enumerate(steps):
        xp = x.copy()
        xp[j] += h
        model.set_correctors(xp)
        jac[:, j] = (_observe(model, p, None) - o0) / h
    return jac


def correct_coupling_and_dispersion(
    ring: RingModel, rng: np.random.Generator, ring_section: dict[str, Any], *, design_key: str,
    model: ModelFactory,
) -> None:
    """Apply the damped least-squares correction to ``ring``'s tuning correctors in place.

    ``ring_section`` is the machine's whole checked ``ring`` configuration; the
    ideal ring ``model`` builds from it gives the response matrix, cached under
    the design fingerprint ``design_key``.
    """
    p = coupling_parameters(ring_section.get("coupling_correction"))
    x = ring.correctors()
    jac = _model_response(json.dumps(ring_section, sort_keys=True), design_key, model)
    scale = np.linalg.norm(jac, axis=0)
    jn = jac / scale
    lhs = jn.T @ jn + p["lm_damping"] * np.eye(len(x)) * np.trace(jn.T @ jn) / len(x)
    for _ in range(p["iterations"]):
        measured = _observe(ring, p, rng)
        x = x - np.linalg.solve(lhs, jn.T @ measured) / scale
        ring.set_correctors(x)
