"""The "corrected" machine state: Levenberg-Marquardt dispersion and coupling correction.

As CESR's standard low-emittance procedure, the correction minimises the
*measured* vertical dispersion and x-y coupling at the BPMs, with the 57
vertical kickers and 24 skew quadrupoles, while keeping the vertical orbit:

* vertical dispersion from the orbit change for an RF frequency shift of
  ``+-rf_shift_hz`` (energy change ``delta`` read from the orbit), read by the
  BPMs with their offsets, gains, rolls and noise;
* coupling as the vertical orbit response to two horizontal correctors about
  90 degrees apart in horizontal phase, kicked by ``+-coupling_kick_rad``;
* the vertical orbit itself.

Each observable is weighted by its expected measurement noise.  The response
matrix is that of the design model (the ideal ring, perfect BPMs), computed
once per process, as the control room's model knows nothing of the errors;
each iteration re-measures the machine with noise, so the result is limited
by BPM resolution and calibration, as on the real machine.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .config import check_keys

if TYPE_CHECKING:
    from .ring import SimulatedRing

#: Defaults of the ``ring.coupling_correction`` section.
COUPLING_DEFAULTS: dict[str, Any] = {
    "iterations": 3,
    "rf_shift_hz": 500.0,
    "coupling_kick_rad": 100e-6,
    "measurement_averages": 16,
    "weight_orbit_m": 50e-6,
    "lm_damping": 1e-3,
}


def coupling_parameters(section: dict[str, Any] | None) -> dict[str, Any]:
    """Check the ``ring.coupling_correction`` section and merge it over the defaults."""
    return check_keys(section or {}, COUPLING_DEFAULTS, "ring.coupling_correction")


def _hcor_pair(ring: SimulatedRing) -> tuple[int, int]:
    """Two horizontal correctors about 90 degrees apart in horizontal phase."""
    import at

    hc = ring.layout.hcors
    _, _, ld = at.get_optics(ring.design, refpts=hc)
    phase = ld.mu[:, 0] - ld.mu[0, 0]
    second = int(np.argmin(np.abs(np.mod(phase, 2 * np.pi) - np.pi / 2)))
    return int(hc[0]), int(hc[second])


def _observe(ring: SimulatedRing, p: dict[str, Any], hcors: tuple[int, int], rng: np.random.Generator | None) -> np.ndarray:
    """Measured (dispersion, coupling 1, coupling 2, orbit) at the BPMs, noise-weighted, stacked."""
    solver, lay, bpms = ring._solver, ring.layout, ring.errors.bpms
    res = bpms.resolution / np.sqrt(p["measurement_averages"])

    def read(df: float = 0.0) -> tuple[np.ndarray, float]:
        orbit0, orbits, _ = solver.solve(ring._orbit0, df=df)
        xy = orbits[lay.bpms][:, [0, 2]]
        noisy = bpms.read(xy, None) + (rng.normal(0.0, res, xy.shape) if rng is not None else 0.0)
        return noisy[:, 1], float(orbit0[4])

    y0, _ = read()
    yp, dp = read(p["rf_shift_hz"])
    ym, dm = read(-p["rf_shift_hz"])
    eta = (yp - ym) / (dp - dm)
    coupling = []
    for i in hcors:
        kick = ring.lattice[i].KickAngle
        base = kick[0]
        try:
            kick[0] = base + p["coupling_kick_rad"]
            yk, _ = read()
            kick[0] = base - p["coupling_kick_rad"]
            yl, _ = read()
        finally:
            kick[0] = base
        coupling.append((yk - yl) / (2 * p["coupling_kick_rad"]))
    ring._env = None
    sigma_eta = np.sqrt(2) * res / abs(dp - dm)
    sigma_c = np.sqrt(2) * res / (2 * p["coupling_kick_rad"])
    return np.concatenate([eta / sigma_eta, coupling[0] / sigma_c, coupling[1] / sigma_c, y0 / p["weight_orbit_m"]])


def _cache_dir() -> Path:
    return Path(os.environ.get("TUNER_CACHE_DIR") or Path.home() / ".cache" / "tuner")


@functools.lru_cache(maxsize=2)
def _model_response(ring_json: str) -> np.ndarray:
    """Response of the weighted observables to the 81 correctors in the ideal model.

    It takes a minute to compute, so it is kept on disk (``TUNER_CACHE_DIR``,
    default ``~/.cache/tuner``) under a hash of the configuration and code version.
    """
    from . import __version__

    key = hashlib.sha256(f"{__version__}|{ring_json}".encode()).hexdigest()[:16]
    path = _cache_dir() / f"lm_response_{key}.npy"
    try:
        return np.load(path)
    except (OSError, ValueError):
        pass
    jac = _compute_model_response(ring_json)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npy")
        np.save(tmp, jac)
        os.replace(tmp, path)
    except OSError:
        pass
    return jac


def _compute_model_response(ring_json: str) -> np.ndarray:
    from .ring import SimulatedRing

    ring_section = json.loads(ring_json)
    model = SimulatedRing(0, "ideal", config={"ring": ring_section})
    p = coupling_parameters(ring_section.get("coupling_correction"))
    hcors = _hcor_pair(model)
    x = model.correctors()
    o0 = _observe(model, p, hcors, None)
    steps = np.where(np.arange(len(x)) < len(model.kicker_names), 2e-5, 2e-4)
    jac = np.empty((len(o0), len(x)))
    for j, h in enumerate(steps):
        xp = x.copy()
        xp[j] += h
        model.set_correctors(xp)
        jac[:, j] = (_observe(model, p, hcors, None) - o0) / h
    return jac


def correct_coupling_and_dispersion(ring: SimulatedRing, rng: np.random.Generator, ring_section: dict[str, Any]) -> None:
    """Apply the damped least-squares correction to ``ring``'s 81 correctors in place.

    ``ring_section`` is the machine's whole checked ``ring`` configuration (the
    model it implies gives the response matrix).
    """
    p = coupling_parameters(ring_section.get("coupling_correction"))
    hcors = _hcor_pair(ring)
    x = ring.correctors()
    jac = _model_response(json.dumps(ring_section, sort_keys=True))
    scale = np.linalg.norm(jac, axis=0)
    jn = jac / scale
    lhs = jn.T @ jn + p["lm_damping"] * np.eye(len(x)) * np.trace(jn.T @ jn) / len(x)
    for _ in range(p["iterations"]):
        measured = _observe(ring, p, hcors, rng)
        x = x - np.linalg.solve(lhs, jn.T @ measured) / scale
        ring.set_correctors(x)
