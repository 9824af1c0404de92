"""A fast linear-response surrogate of the ring, built from the full model.

The smooth terms of :func:`iocsim.envelope.mode_terms` are linearised at a
reference setting of the correctors by central finite differences (two full
evaluations per corrector): the principal residual ``r = r0 + J dx``, the
vertical-mode rows ``a_i = a_i0 + G_i dx`` (the diffusion remainders S_i held
at the reference), and the beam-size residual ``s = s0 + K dx``.  That makes
the *linear* vertical emittance, the part of eps_y of second order in the
coupling and vertical dispersion the correctors drive, an exact quadratic

    p(dx) = p0 + 2 g.dx + dx.H.dx,   H = J^T J + sum_i G_i^T S_i G_i,

written as ``|c + R dx|^2 + rest`` with ``R = Lambda^1/2 V^T`` from the
eigen-decomposition of H (negative eigenvalues, all tiny, set to zero), so the
Gauss-Newton Hessian is ``2 R^T R``.

Near the sum resonance (Qx + Qy = 20.08) the single-resonance picture has the
coupling mix the modes by a hyperbolic rotation ``tanh 2 theta = |C+| / Delta+``,
and the vertical mode take ``eps_y = eps_0 sinh^2 theta`` of the uncoupled
horizontal emittance ``eps_0 = eps_a - eps_b``.  The linear residual is the
first term ``eps_0 u^2 / 4`` (``u = tanh 2 theta``) of

    eps_y = (eps_0 / 2) ((1 - 4 p / eps_0)^-1/2 - 1) = p + 3 p^2 / eps_0 + ...,

which :func:`~iocsim.sum_resonance.mode_mixing` applies.  It halves the error
at the edge of the range for changes of all correctors, as an average: the
measured excess is smaller for skews alone and larger for kicks alone, whose
vertical orbit in the sextupoles is the nonlinear part (``docs/ring.md``).  The beam size is
``sigma_y^2 = beta_y eps_y(dx) + |s0 + K dx|^2``, with the vertical mode's ``beta_y``
at the VBSM held at its value at the reference (``A[2, 2]^2`` of the gauge-fixed
normal-mode matrix: the magnet errors beat it by about 2e-3 from the design,
the correctors change it by well under 1e-3); small scale factors make both
exact at the reference point.  One evaluation is a few 81x81 products.

It is valid near the reference: beyond the configured corrector changes it
re-linearises (``relinearise: true``) or raises :class:`SurrogateRangeError`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from tuner.config import check_keys

from .envelope import gauge_fixed_amatrix, mode_terms
from .ring import check_corrector_values
from .sum_resonance import StopbandError, mode_mixing, unmix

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


def range_limits(options: Mapping[str, Any], n_kickers: int, n_correctors: int) -> np.ndarray:
    """Per-corrector validated change from the ``ring.surrogate`` options: kicks [rad] first, then skews [1/m]."""
    return np.where(np.arange(n_correctors) < n_kickers, options["max_kick_change_rad"],
                    options["max_skew_change_per_m"]).astype(float)


class SurrogateRangeError(ValueError):
    """A corrector setting lies outside the surrogate's validated range."""


class SumOfSquares:
    """``|c + R dx|^2 + rest``: a convex quadratic in sum-of-squares form."""

    def __init__(self, e0: float, grad_half: np.ndarray, hess_half: np.ndarray):
        """From ``e0 + 2 g.dx + dx.H.dx`` (``grad_half`` = g, ``hess_half`` = H)."""
        w, v = np.linalg.eigh(0.5 * (hess_half + hess_half.T))
        keep = w > max(w.max(), 0.0) * 1e-14
        w = np.where(keep, w, 0.0)
        self.r = np.sqrt(w)[:, None] * v.T
        proj = v.T @ grad_half
        self.c = np.where(keep, proj / np.where(keep, np.sqrt(w), 1.0), 0.0)
        self.rest = float(e0 - self.c @ self.c)


class LinearSurrogate:
    """Linear-response model of ``ring`` around its current correctors.

    Has the reading methods of :class:`~iocsim.ring.SimulatedRing`.  The
    linear emittance is ``|residual0 + jacobian @ dx|^2 + linear_offset`` with
    ``jacobian`` (81 x 81), so its Gauss-Newton Hessian is
    ``2 jacobian.T @ jacobian``; the vertical emittance is its
    :func:`mode_mixing` (larger by ``3 p / eps_0``, under 1e-3 near the
    reference) plus the quantum floor.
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
        self._limits = range_limits(self.options, self._nk, len(self.corrector_names))
        self._linearise()

    def _probe(self) -> tuple[Any, np.ndarray, np.ndarray]:
        ring = self._ring
        return mode_terms(ring.envelope()), ring.bpm_readings(), ring.undulator_bpm_readings()

    def _linearise(self) -> None:
        """Build the model at the ring's current correctors (2 x 81 full evaluations)."""
        ring = self._ring
        x_ref = ring.correctors()
        env0 = ring.envelope()
        t0, b0, u0 = self._probe()
        steps = np.where(np.arange(len(x_ref)) < self._nk, self.options["kick_step_rad"],
                         self.options["skew_step_per_m"])
        jr, ga, js, jb, ju = [], [], [], [], []
        try:
            with ring._solver.parsed_once():
                for j, h in enumerate(steps):
                    x = x_ref.copy()
                    x[j] += h
                    ring.set_correctors(x)
                    tp, bp, up = self._probe()
                    x[j] -= 2 * h
                    ring.set_correctors(x)
                    tm, bm, um = self._probe()
                    jr.append((tp.r - tm.r) / (2 * h))
                    ga.append((tp.a - tm.a) / (2 * h))
                    js.append((tp.s - tm.s) / (2 * h))
                    jb.append((bp - bm) / (2 * h))
                    ju.append((up - um) / (2 * h))
        finally:
            ring.set_correctors(x_ref)
        jr_, js_ = np.column_stack(jr), np.column_stack(js)
        g = np.stack(ga)  # (81, n, 2, 6)
        srest = t0.s_rest
        rest0 = float(np.einsum("nij,njk,nik->", t0.a, srest, t0.a))
        grad = jr_.T @ t0.r + np.einsum("jnab,nbc,nac->j", g, srest, t0.a, optimize=True)
        hess = jr_.T @ jr_ + np.einsum("jnab,nbc,knac->jk", g, srest, g, optimize=True)
        eps_a, emit0 = float(env0.mode_emittances[0]), float(env0.mode_emittances[1])
        self.uncoupled_emittance = eps_a - emit0
        scale = unmix(emit0, self.uncoupled_emittance) / (float(t0.r @ t0.r) + rest0)
        self._emit = SumOfSquares(scale * (float(t0.r @ t0.r) + rest0), scale * grad, scale * hess)
        self.jacobian, self.residual0 = self._emit.r, self._emit.c
        self.linear_offset = self._emit.rest
        self._beta_y = float(gauge_fixed_amatrix(env0.m66)[0][2, 2] ** 2)
        size2 = float(env0.r66[2, 2])
        other = size2 - self._beta_y * emit0
        self._s_scale = other / float(t0.s @ t0.s) if t0.s @ t0.s > 0 else 1.0
        self._size_floor = ring.beam_size() ** 2 - size2
        self._bpm0, self._jbpm, self._und0, self._jund = b0, np.column_stack(jb), u0, np.column_stack(ju)
        self._n_emit = len(self._emit.c)
        self._stack = np.vstack([self._emit.r, js_])
        self._offsets = np.concatenate([self._emit.c, t0.s])
        self.reference = x_ref
        self._x, self._dx = x_ref.copy(), np.zeros_like(x_ref)
        self._linear = float(self._emit.c @ self._emit.c) + self.linear_offset
        self._emittance, self._size = emit0, ring.beam_size()

    # -- corrector access ---------------------------------------------------
    def correctors(self) -> np.ndarray:
        """Current corrector values (kicks [rad], skew strengths [1/m])."""
        return self._x.copy()

    def check_range(self, values: np.ndarray) -> None:
        """Raise :class:`SurrogateRangeError` if ``values`` leave the validated range."""
        d = np.abs(values - self.reference)
        bad = np.flatnonzero(d > self._limits)
        if bad.size:
            j = int(bad[np.argmax(d[bad] / self._limits[bad])])
            raise SurrogateRangeError(
                f"{self.corrector_names[j]} moved {d[j]:.3g} from the linearisation point, beyond the "
                f"surrogate's validated {self._limits[j]:.3g} ({bad.size} correctors out of range)"
            )

    def set_correctors(self, values: Any) -> None:
        """Set all 81 correctors; re-linearise or refuse outside the validated range."""
        n = len(self.corrector_names)
        v = check_corrector_values(values, n, finite=False)  # NaN and inf are caught below, off the common path
        dx = v - self.reference
        if (np.abs(dx) > self._limits).any():
            check_corrector_values(v, n)  # a non-finite value is refused as such, not as out of range
            try:
                self.check_range(v)
            except SurrogateRangeError:
                if not self.options["relinearise"]:
                    raise
                self._ring.set_correctors(v)
                self._linearise()
                dx = v - self.reference
        u = self._offsets + self._stack @ dx
        principal, size = u[: self._n_emit], u[self._n_emit :]
        linear = float(principal @ principal) + self.linear_offset
        if not math.isfinite(linear):  # NaN passes the range test; it ends here
            check_corrector_values(v, n)
        try:
            emittance = mode_mixing(linear, self.uncoupled_emittance)
        except StopbandError as exc:
            raise SurrogateRangeError(str(exc)) from exc
        size2 = self._beta_y * emittance + self._s_scale * float(size @ size)
        self._x, self._dx, self._linear, self._emittance = v, dx, linear, emittance
        self._size = math.sqrt(max(size2, 0.0) + self._size_floor)

    # -- readings -----------------------------------------------------------
    def linear_emittance(self) -> float:
        """The vertical emittance to lowest order in the coupling [m rad]: ``|c + R dx|^2 + rest``."""
        return self._linear

    def vertical_emittance(self) -> float:
        """Vertical emittance [m rad]: :func:`mode_mixing` of the linear one, plus the quantum floor."""
        return self._emittance + self.quantum_floor

    def beam_size(self) -> float:
        """Projected vertical beam size at the VBSM [m]."""
        return self._size

    def bpm_readings(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Vertical readings of the ring BPMs [m]."""
        out = self._bpm0 + self._jbpm @ self._dx
        return out if rng is None else out + rng.normal(0.0, self._bpm_resolution, out.shape)

    def undulator_bpm_readings(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Vertical readings of the 3 undulator BPMs [m]."""
        out = self._und0 + self._jund @ self._dx
        return out if rng is None else out + rng.normal(0.0, self._bpm_resolution, out.shape)
