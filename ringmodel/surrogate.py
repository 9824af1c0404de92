"""A fast linear-response surrogate of the ring, built from the full model.

The smooth terms of :func:`ringmodel.envelope.mode_terms` are linearised at a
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
coupling mix the modes by a hyperbolic rotation ``tanh 2 theta = |C+| / Delta+``:
the vertical mode's horizontal components grow as ``sinh theta``, its vertical
ones as ``cosh theta``.  The residual is split accordingly, ``r = c + d``, with
``c`` the part through the mode's horizontal components (``ModeTerms.r_x``) at
the reference and from the skew quadrupoles, and :func:`split_mixing` scales
``|c|^2``, ``c.d`` and ``|d|^2`` (the linear emittance is their sum).  The
kickers' horizontal part stays in ``d``: measured on the full ring it does not
grow faster than linearly, unlike the skews' (why is open, ``docs/ring.md``).

The feed-down ``f``, added to ``|c|^2``, is the kicks' own nonlinearity: a
vertical orbit change ``dy`` in a sextupole kicks horizontally by
``b2 L dy^2``, and the optics that kick makes changes how the whole change
couples (mostly the distance to the sum resonance).  The model is linearised a
second time with the sextupole kicks of a reference change (rms
``feed_down_kick_rad`` on every kicker) applied, giving ``p_fed``, and
``f = share(dk) (p_fed - p)(dx)``, where the share ``|F dk|^2`` projects a
change's own kicks ``b2 L (R dk)^2`` (``R`` the kickers' vertical orbit
response at the sextupoles) onto the reference ones.  Skews alone move no
orbit and get none.

The orbit also makes the quadrupoles radiate, which changes the vertical
damping at second order (:mod:`ringmodel.damping`); the emittance is divided by
that change, ``d_lin / (d_lin + dx.M.dx)``.  The beam size is
``sigma_y^2 = beta_y eps_y(dx) + |s0 + K dx|^2``, with the vertical mode's ``beta_y``
at the VBSM held at its value at the reference (``A[2, 2]^2`` of the gauge-fixed
normal-mode matrix: the magnet errors beat it by about 2e-3 from the design,
the correctors change it by well under 1e-3); small scale factors make both
exact at the reference point.  One evaluation is one product of a matrix with a row per
kept quadratic (about 180 for the generated ring) and a column per corrector (the quadratics of the feed-down, the split and the damping, cut by
:func:`leading_squares`) and one gathered sum of squares.

It is valid near the reference: beyond the configured corrector changes it
re-linearises (``relinearise: true``) or raises :class:`SurrogateRangeError`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ringconfig import check_keys

from .correctors import check_corrector_values
from .damping import QuadrupoleDamping
from .envelope import gauge_fixed_amatrix
from .protocol import RingModel
from .sum_resonance import StopbandError, split_mixing
from .surrogate_forms import Quadratic, SumOfSquares, leading_squares, reference_scale
from .surrogate_options import SURROGATE_DEFAULTS, range_limits
from .surrogate_responses import CorrectorResponses


class SurrogateRangeError(ValueError):
    """A corrector setting lies outside the surrogate's validated range."""


class LinearSurrogate:
    """Linear-response model of ``ring`` around its current correctors.

    Has the reading methods of :class:`~ringmodel.ring.SimulatedRing`.  The
    linear emittance is ``|residual0 + jacobian @ dx|^2 + linear_offset`` with
    ``jacobian`` (correctors x correctors), so its Gauss-Newton Hessian is
    ``2 jacobian.T @ jacobian``; the vertical emittance is its
    :func:`split_mixing` (larger by about ``3 p / eps_0``, under 1e-3 near the
    reference) with the feed-down ``|share_rows @ dx|^2 (feed_down0 + O(dx))``
    added to the coupling part, times the quadrupoles' change of the vertical
    damping, plus the quantum floor.  Building takes three full evaluations per corrector.
    """

    def __init__(self, ring: RingModel, **options: Any):
        self.options = check_keys(options, SURROGATE_DEFAULTS, "ring.surrogate")
        self._ring = ring
        self.corrector_names = list(ring.corrector_names)
        self.kicker_names, self.skew_names = list(ring.kicker_names), list(ring.skew_names)
        self.bpm_names, self.undulator_bpm_names = list(ring.bpm_names), list(ring.undulator_bpm_names)
        self.quantum_floor = ring.quantum_floor
        self._nk = len(ring.kicker_names)
        self._bpm_resolution = ring.errors.bpms.resolution
        self._limits = range_limits(self.options, self._nk, len(self.corrector_names))
        self._quads = QuadrupoleDamping(ring.lattice, ring.radiating)
        self._differences = CorrectorResponses(ring, self.options, self._quads)
        self._b2l = np.array([ring.lattice[i].PolynomB[2] * ring.lattice[i].Length for i in self._differences.sexts])
        self._linearise()

    def _emittance_parts(self, t0: Any, jr: np.ndarray, g: np.ndarray,
                         jc: np.ndarray) -> tuple[Quadratic, Quadratic, Quadratic]:
        """The linear emittance p, its mixed coupling part ``|c|^2`` and the cross term ``c.d`` (``r = c + d``).

        ``c`` is the part of the residual through the vertical mode's horizontal components at the
        reference and from the skew quadrupoles.  The kickers' part of it goes to ``d``: measured, it does
        not grow as ``sinh theta`` (``docs/ring.md``).  ``jr``, ``g`` and ``jc`` are the responses of r, a
        and r_x.
        """
        jc = jc.copy()
        jc[:, : self._nk] = 0.0
        c0, d0, jd = t0.r_x, t0.r - t0.r_x, jr - jc
        cross = jc.T @ jd
        return (self._linear_emittance(t0, jr, g),
                Quadratic(float(c0 @ c0), jc.T @ c0, jc.T @ jc),
                Quadratic(float(c0 @ d0), 0.5 * (jc.T @ d0 + jd.T @ c0), 0.5 * (cross + cross.T)))

    @staticmethod
    def _linear_emittance(t0: Any, jr: np.ndarray, g: np.ndarray) -> Quadratic:
        """The linear emittance p from the mode terms and the responses of r (2n x m) and a (m x n x 2 x 6), m correctors."""
        srest = t0.s_rest
        rest0 = float(np.einsum("nij,njk,nik->", t0.a, srest, t0.a))
        grad = jr.T @ t0.r + np.einsum("jnab,nbc,nac->j", g, srest, t0.a, optimize=True)
        hess = jr.T @ jr + np.einsum("jnab,nbc,knac->jk", g, srest, g, optimize=True)
        return Quadratic(float(t0.r @ t0.r) + rest0, grad, hess)


    def _linearise(self) -> None:
        """Build the model at the ring's current correctors (three full evaluations per corrector)."""
        ring = self._ring
        x_ref = ring.correctors()
        env0 = ring.envelope()
        (t0, b0, u0, _, q0), diffs, forward, moved, predicted = self._differences.responses(x_ref)
        eps_a, emit0 = float(env0.mode_emittances[0]), float(env0.mode_emittances[1])
        self.uncoupled_emittance = eps_a - emit0
        jr, g = np.column_stack(diffs[0]), np.stack(diffs[1])  # (2n, m), (m, n, 2, 6) for m correctors
        p, coupling, cross = self._emittance_parts(t0, jr, g, np.column_stack(diffs[3]))
        scale = reference_scale(p, coupling, cross, emit0, self.uncoupled_emittance)
        e = SumOfSquares(p.scaled(scale))
        self.jacobian, self.residual0, self.linear_offset = e.r, e.c, e.rest
        # Feed-down: a vertical orbit change dy in a sextupole kicks horizontally by b2 L dy^2.  The optics
        # that kick makes changes how the whole change couples; it is linearised once more with the kicks
        # of a reference change (rms feed_down_kick_rad on every kicker) applied, and scaled per change by
        # the projection of its own kicks onto those.
        orbit_sext = np.column_stack(diffs[7][: self._nk])  # (n_sext, n_kickers) vertical response
        mean_square = self.options["feed_down_kick_rad"] ** 2
        reference_kicks = self._b2l * (orbit_sext**2 @ np.full(self._nk, mean_square))
        # Its responses are the central ones plus the change of the forward ones, whose O(step) errors cancel.
        with self._differences.sextupole_kicks(reference_kicks):
            t1, forward1 = self._differences.forward_responses(x_ref, moved - predicted)
        jr1 = jr + np.column_stack(forward1[0]) - np.column_stack(forward[0])
        g1 = g + np.stack(forward1[1]) - np.stack(forward[1])
        fed = SumOfSquares(self._linear_emittance(t1, jr1, g1).scaled(scale))
        self._beta_y = float(gauge_fixed_amatrix(env0.m66)[0][2, 2] ** 2)
        size2 = float(env0.r66[2, 2])
        other = size2 - self._beta_y * emit0
        self._s_scale = other / float(t0.s @ t0.s) if t0.s @ t0.s > 0 else 1.0
        self._size_floor = ring.beam_size() ** 2 - size2
        self._bpm0, self._jbpm, self._und0, self._jund = b0, np.column_stack(diffs[5]), u0, np.column_stack(diffs[6])
        # fed - p = f0 + 2 g.dx + dx.H.dx, H nearly of rank one (the distance to the sum resonance).  The
        # share of a change dk is edge.(b2 L (R dk)^2) / |edge|^2 = |F dk|^2 (its weights b2^2 L^2 are >= 0).
        n = len(x_ref)
        self.feed_down0 = float(fed.c @ fed.c) + fed.rest - float(e.c @ e.c) - e.rest
        fed_signs, fed_rows = leading_squares(fed.r.T @ fed.r - e.r.T @ e.r)
        weights = reference_kicks * self._b2l / float(reference_kicks @ reference_kicks)
        _, share_rows = leading_squares(orbit_sext.T @ (weights[:, None] * orbit_sext))
        self.share_rows = np.hstack([share_rows, np.zeros((len(share_rows), n - self._nk))])
        # The split of p for the mixing, and the quadrupoles' second-order change of the vertical damping.
        coupling, cross = coupling.scaled(scale), cross.scaled(scale)
        self.coupling0, self.cross0 = coupling.e0, cross.e0
        self.decrement0 = t0.decrement
        damping = self._quads.second_order(q0, np.column_stack(diffs[8]))
        squares = [leading_squares(q) for q in (coupling.h, cross.h, damping)]
        linear = [(fed.r.T @ fed.c - e.r.T @ e.c), coupling.g, cross.g, np.array(diffs[4])]
        blocks = [e.r, np.column_stack(diffs[2]), fed_rows, self.share_rows, *(rows for _, rows in squares),
                  np.vstack(linear)]
        ends = np.cumsum([len(b) for b in blocks])
        self._stack = np.vstack(blocks)
        self._offsets = np.concatenate([e.c, t0.s, np.zeros(ends[-1] - ends[1])])
        # One product gives the sums of squares (residual, size residual, signed feed-down rows, share,
        # signed coupling, cross and damping rows) and the four linear terms (the last rows).
        signs = [np.ones(len(e.r)), np.ones(len(t0.s)), fed_signs, np.ones(len(share_rows)),
                 *(sign for sign, _ in squares)]
        self._gather = np.zeros((len(signs), ends[-1]))
        for k, sign in enumerate(signs):
            self._gather[k, ends[k] - len(sign) : ends[k]] = sign
        self._linear_rows = slice(int(ends[-2]), int(ends[-1]))
        self.reference = x_ref
        self._x, self._dx = x_ref.copy(), np.zeros_like(x_ref)
        self._linear = float(e.c @ e.c) + e.rest
        self._feed_down, self._damping = 0.0, 1.0
        self._coupling, self._cross, self._decrement = self.coupling0, self.cross0, self.decrement0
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
        """Set all tuning correctors; re-linearise or refuse outside the validated range."""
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
        linear, size_sq, fed_sq, share, coupling_sq, cross_sq, damping_sq = (self._gather @ (u * u)).tolist()
        fed_g, coupling_g, cross_g, decrement_g = u[self._linear_rows].tolist()
        linear += self.linear_offset
        feed_down = share * (self.feed_down0 + 2.0 * fed_g + fed_sq)
        if not math.isfinite(linear + feed_down):  # NaN passes the range test; it ends here
            check_corrector_values(v, n)
        coupling = self.coupling0 + 2.0 * coupling_g + coupling_sq
        cross = self.cross0 + 2.0 * cross_g + cross_sq
        decrement = self.decrement0 + decrement_g  # the linear part is in the residual's normalisation
        damped = decrement + damping_sq
        if not damped > 0.0:
            raise SurrogateRangeError(
                f"the modelled vertical damping vanishes ({damped / self.decrement0:.3g} of the reference's): "
                "no equilibrium, far outside the validated range")
        damping = decrement / damped
        try:
            emittance = damping * split_mixing(coupling + feed_down, cross, linear - coupling - 2.0 * cross,
                                               self.uncoupled_emittance)
        except StopbandError as exc:
            raise SurrogateRangeError(str(exc)) from exc
        size2 = self._beta_y * emittance + self._s_scale * size_sq
        self._x, self._dx, self._linear, self._feed_down = v, dx, linear, feed_down
        self._coupling, self._cross, self._decrement = coupling, cross, damped
        self._damping, self._emittance = damping, emittance
        self._size = math.sqrt(max(size2, 0.0) + self._size_floor)

    # -- readings -----------------------------------------------------------
    def linear_emittance(self) -> float:
        """The vertical emittance to lowest order in the coupling [m rad]: ``|c + R dx|^2 + rest``."""
        return self._linear

    def feed_down_emittance(self) -> float:
        """The sextupoles' feed-down of the kicks' orbit, added to the linear emittance [m rad]."""
        return self._feed_down

    def coupling_emittance(self) -> float:
        """The mixed part of the linear emittance, ``|c|^2`` [m rad] (see :meth:`_emittance_parts`)."""
        return self._coupling

    def cross_emittance(self) -> float:
        """The cross term ``c.d`` of the linear emittance [m rad]."""
        return self._cross

    def vertical_decrement(self) -> float:
        """The vertical mode's damping per turn, ``1 - |lambda_y|^2``, with the quadrupoles' second order."""
        return self._decrement

    def damping_factor(self) -> float:
        """The factor on the emittance from the quadrupoles' second-order change of the vertical damping."""
        return self._damping

    def vertical_emittance(self) -> float:
        """Vertical emittance [m rad]: the mixed linear emittance and feed-down, damped, plus the quantum floor."""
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
