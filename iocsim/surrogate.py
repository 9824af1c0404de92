"""A fast linear-response surrogate of the ring, built from the full model.

The residual vectors of :func:`iocsim.envelope.residuals` are linearised at a
reference setting of the correctors by central finite differences (two full
evaluations per corrector).  With ``r(x) = r0 + J (x - x_ref)``

    eps_y = kappa_y |r(x)|^2 + floor,         sigma_y^2 = kappa_s |s(x)|^2 + floor * beta_y,

where ``kappa`` (close to 1) makes the surrogate exact at the reference point.
Each residual is compressed by a QR factorisation to 81 rows, so one
evaluation is two 81x81 matrix-vector products.  BPM readings are linear
responses.  The model is valid near the reference: beyond the configured
corrector changes it re-linearises (``relinearise=True``) or refuses.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .config import check_keys
from .envelope import residuals

if TYPE_CHECKING:
    from .ring import SimulatedRing

#: Defaults of the ``ring.surrogate`` section.
SURROGATE_DEFAULTS: dict[str, Any] = {
    "kick_step_rad": 2e-5,
    "skew_step_per_m": 2e-4,
    "max_kick_change_rad": 50e-6,
    "max_skew_change_per_m": 5e-4,
    "relinearise": False,
}


class SurrogateRangeError(ValueError):
    """A corrector setting lies outside the surrogate's validated range."""


class _Quadratic:
    """|c + R dx|^2 + rest, the compressed form of |r0 + J dx|^2 (times kappa)."""

    def __init__(self, r0: np.ndarray, jac: np.ndarray, kappa: float):
        q, rmat = np.linalg.qr(jac)
        c = q.T @ r0
        self.rest = kappa * max(float(r0 @ r0 - c @ c), 0.0)
        self.c, self.r = np.sqrt(kappa) * c, np.sqrt(kappa) * rmat

    def __call__(self, dx: np.ndarray) -> float:
        v = self.c + self.r @ dx
        return float(v @ v) + self.rest


class LinearSurrogate:
    """Linear-response model of ``ring`` around its current correctors.

    Has the same reading methods as :class:`~iocsim.ring.SimulatedRing`.
    ``jacobian`` (81 x 81, compressed) and ``residual0`` define the emittance
    residual, so that ``vertical_emittance = |residual0 + jacobian dx|^2 +
    emittance_offset`` and the Hessian is ``2 jacobian.T @ jacobian``.
    """

    def __init__(self, ring: SimulatedRing, **options: Any):
        self.options = check_keys(options, SURROGATE_DEFAULTS, "ring.surrogate")
        self._ring = ring
        self.corrector_names = list(ring.corrector_names)
        self.kicker_names, self.skew_names = list(ring.kicker_names), list(ring.skew_names)
        self.bpm_names, self.undulator_bpm_names = list(ring.bpm_names), list(ring.undulator_bpm_names)
        self.quantum_floor = ring.quantum_floor
        self._nk = len(ring.kicker_names)
        self._bpm_resolution = ring.errors.bpms.resolution
        self._linearise()

    def _probe(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ring = self._ring
        r_y, s = residuals(ring.envelope())
        return r_y, s, ring.bpm_readings(), ring.undulator_bpm_readings()

    def _linearise(self) -> None:
        """Build the Jacobians at the ring's current correctors (2 x 81 full evaluations)."""
        ring = self._ring
        x_ref = ring.correctors()
        r0, s0, b0, u0 = self._probe()
        steps = np.where(np.arange(len(x_ref)) < self._nk, self.options["kick_step_rad"], self.options["skew_step_per_m"])
        cols: list[list[np.ndarray]] = [[], [], [], []]
        try:
            for j, h in enumerate(steps):
                plus, minus = x_ref.copy(), x_ref.copy()
                plus[j] += h
                minus[j] -= h
                ring.set_correctors(plus)
                p = self._probe()
                ring.set_correctors(minus)
                m = self._probe()
                for k in range(4):
                    cols[k].append((p[k] - m[k]) / (2 * h))
        finally:
            ring.set_correctors(x_ref)
        jr, js, jb, ju = (np.column_stack(c) for c in cols)
        env = ring.envelope()
        kappa_y = float(env.mode_emittances[1]) / float(r0 @ r0)
        kappa_s = float(env.r66[2, 2]) / float(s0 @ s0)
        self._emit = _Quadratic(r0, jr, kappa_y)
        self._size2 = _Quadratic(s0, js, kappa_s)
        self.jacobian, self.residual0 = self._emit.r, self._emit.c
        self.emittance_offset = self._emit.rest + self.quantum_floor
        self._size_floor = ring.beam_size() ** 2 - env.r66[2, 2]
        self._bpm0, self._jbpm, self._und0, self._jund = b0, jb, u0, ju
        self.reference = x_ref
        self._x = x_ref.copy()

    # -- corrector access ---------------------------------------------------
    def correctors(self) -> np.ndarray:
        """Current corrector values (kicks [rad], skew strengths [1/m])."""
        return self._x.copy()

    def check_range(self, values: np.ndarray) -> None:
        """Raise :class:`SurrogateRangeError` if ``values`` leave the validated range."""
        d = np.abs(values - self.reference)
        limits = np.where(np.arange(len(d)) < self._nk, self.options["max_kick_change_rad"],
                          self.options["max_skew_change_per_m"])
        bad = np.flatnonzero(d > limits * (1 + 1e-9))
        if bad.size:
            j = int(bad[np.argmax(d[bad] / limits[bad])])
            raise SurrogateRangeError(
                f"{self.corrector_names[j]} moved {d[j]:.3g} from the linearisation point, beyond the "
                f"surrogate's validated {limits[j]:.3g} ({bad.size} correctors out of range)"
            )

    def set_correctors(self, values: Any) -> None:
        """Set all 81 correctors; re-linearise or refuse outside the validated range."""
        from .ring import check_corrector_values

        v = check_corrector_values(values, len(self.corrector_names))
        try:
            self.check_range(v)
        except SurrogateRangeError:
            if not self.options["relinearise"]:
                raise
            self._ring.set_correctors(v)
            self._linearise()
        self._x = v

    # -- readings -----------------------------------------------------------
    def vertical_emittance(self) -> float:
        """Vertical emittance [m rad] from the linear residual."""
        return self._emit(self._x - self.reference) + self.quantum_floor

    def beam_size(self) -> float:
        """Projected vertical beam size at the VBSM [m]."""
        return float(np.sqrt(self._size2(self._x - self.reference) + self._size_floor))

    def bpm_readings(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Vertical readings of the ring BPMs [m]."""
        out = self._bpm0 + self._jbpm @ (self._x - self.reference)
        return out if rng is None else out + rng.normal(0.0, self._bpm_resolution, out.shape)

    def undulator_bpm_readings(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Vertical readings of the 3 undulator BPMs [m]."""
        out = self._und0 + self._jund @ (self._x - self.reference)
        return out if rng is None else out + rng.normal(0.0, self._bpm_resolution, out.shape)
