"""The full ring's finite-difference responses over its correctors, which the surrogate is linearised from."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
from at.tracking import internal_epass

from .damping import QuadrupoleDamping
from .envelope import mode_terms
from .protocol import RingModel
from .surrogate_options import finite_difference_steps


class CorrectorResponses:
    """Finite differences of the full ``ring`` over its correctors, the steps from the ``ring.surrogate``
    ``options``: its mode terms, BPMs, undulator BPMs, vertical orbit at the sextupoles and the quadrupoles'
    damping terms (``quads``)."""

    #: Newton steps below this [m, rad] finish the finite differences' orbit searches without another
    #: tracking (:meth:`~ringmodel.orbit_solver.OrbitSolver.solve`).  Started from the orbit the reference
    #: predicts, the first step is up to 2e-7 for a step up (one more tracking), 2e-9 for the step down
    #: (its second order known from the step up) and 1e-10 in the feed-down's forward differences.
    NEWTON_FINISH = 1e-8

    def __init__(self, ring: RingModel, options: Mapping[str, Any], quads: QuadrupoleDamping):
        self._ring = ring
        self._options = options
        self._nk = len(ring.kicker_names)
        self.sexts = np.asarray(ring.layout.sexts)
        self._quads = quads

    def _solve(self, guess: np.ndarray | None, held: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Evaluate the ring at its current correctors, the Newton search from the start orbit ``guess`` and
        the diffusion rows ``held`` fixed (:func:`~ringmodel.envelope.equilibrium`), as the ring's own state.

        Returns the transfer matrices from the start to every element entrance.
        """
        return self._ring.solve(guess, finish=self.NEWTON_FINISH if held else 0.0, held=held)

    def _probe(self) -> tuple[Any, ...]:
        ring = self._ring
        orbit = ring.closed_orbit()
        env = ring.envelope()
        y_sext = 0.5 * (orbit[self.sexts, 2] + orbit[self.sexts + 1, 2])  # at the sextupoles' centres
        return (mode_terms(env), ring.bpm_readings(), ring.undulator_bpm_readings(), y_sext,
                self._quads.terms(env, orbit))

    def _steps(self, n: int) -> np.ndarray:
        """The finite-difference step of each of the ``n`` correctors (kicks [rad] first, then skews [1/m])."""
        return finite_difference_steps(self._options, self._nk, n)

    def _orbit_steps(self, x_ref: np.ndarray, mats: np.ndarray) -> np.ndarray:
        """First-order change of the start orbit by each corrector's step (correctors x 6), the Newton searches' starts.

        A step's kick ``dz`` on the reference orbit through its element, carried to the end by
        ``T = M mats[exit]^-1``, moves the closed orbit at the start by ``(1 - M)^-1 T dz``.
        """
        ring = self._ring
        orbits, m = ring.closed_orbit(), mats[-1]
        loop = np.linalg.inv(np.eye(6) - m)
        out = np.empty((len(x_ref), 6))
        try:
            for j, (i, h) in enumerate(zip(np.r_[ring.kicker_indices, ring.skew_indices], self._steps(len(x_ref)))):
                x = x_ref.copy()
                x[j] += h
                ring.set_correctors(x)
                z = internal_epass(ring.lattice[i], np.asfortranarray(orbits[i][:, None]), energy=ring.lattice.energy,
                                   particle=ring.lattice.particle)
                out[j] = loop @ (m @ np.linalg.solve(mats[i + 1], z[:, 0] - orbits[i + 1]))
        finally:
            ring.set_correctors(x_ref)
        return out

    def _held_diffusion(self) -> tuple[np.ndarray, np.ndarray]:
        """The quadrupoles' diffusion matrices at the current setting, held during finite differences.

        On the closed orbit of a few hundred micrometres they carry about 1e-4 of the vertical
        excitation, and their change over a step is of higher order still.
        """
        return self._quads.rows, self._ring.envelope().diffusion[self._quads.rows].copy()

    def responses(self, x_ref: np.ndarray) -> tuple[tuple[Any, ...], list[list[Any]], list[list[Any]], np.ndarray,
                                                     np.ndarray]:
        """The probe at ``x_ref``, the central differences over the tuning correctors of what it holds, the
        forward differences of r and a, and the start orbit's change by each step (correctors x 6) found and predicted
        to first order.

        The central differences, in order: r, a, s, r_x, the decrement, the BPMs, the undulator BPMs, y at
        the sextupoles, the quadrupoles' damping terms.
        """
        ring = self._ring
        steps = self._steps(len(x_ref))
        mats = self._solve(ring.start_orbit)
        ref, orbit0, held = self._probe(), ring.start_orbit.copy(), self._held_diffusion()
        predicted = self._orbit_steps(x_ref, mats)
        diffs: list[list[Any]] = [[] for _ in range(9)]
        forward: list[list[Any]] = [[], []]
        moved = np.empty_like(predicted)
        try:
            for j, h in enumerate(steps):
                x = x_ref.copy()
                x[j] += h
                ring.set_correctors(x)
                self._solve(orbit0 + predicted[j], held)
                tp, *plus = self._probe()
                moved[j] = ring.start_orbit - orbit0
                forward[0].append((tp.r - ref[0].r) / h)
                forward[1].append((tp.a - ref[0].a) / h)
                x[j] -= 2 * h
                ring.set_correctors(x)
                self._solve(orbit0 + moved[j] - 2.0 * predicted[j], held)  # -linear + its second order
                tm, *minus = self._probe()
                pairs = [(tp.r, tm.r), (tp.a, tm.a), (tp.s, tm.s), (tp.r_x, tm.r_x),
                         (tp.decrement, tm.decrement), *zip(plus, minus)]
                for out, (a, b) in zip(diffs, pairs):
                    out.append((a - b) / (2 * h))
        finally:
            ring.set_correctors(x_ref)
        return ref, diffs, forward, moved, predicted

    def forward_responses(self, x_ref: np.ndarray, second: np.ndarray) -> tuple[Any, list[list[Any]]]:
        """The mode terms at ``x_ref`` and the forward differences of r and a (one evaluation per corrector),
        each Newton search started from the first-order orbit change plus ``second``, its second order."""
        ring = self._ring
        mats = self._solve(ring.start_orbit)
        ref, orbit0, held = mode_terms(ring.envelope()), ring.start_orbit.copy(), self._held_diffusion()
        start = orbit0 + self._orbit_steps(x_ref, mats) + second
        forward: list[list[Any]] = [[], []]
        try:
            for j, h in enumerate(self._steps(len(x_ref))):
                x = x_ref.copy()
                x[j] += h
                ring.set_correctors(x)
                self._solve(start[j], held)
                t = mode_terms(ring.envelope())
                forward[0].append((t.r - ref.r) / h)
                forward[1].append((t.a - ref.a) / h)
        finally:
            ring.set_correctors(x_ref)
        return ref, forward

    @contextlib.contextmanager
    def sextupole_kicks(self, kicks: np.ndarray) -> Iterator[None]:
        """Within this block the sextupoles also kick horizontally by ``kicks`` [rad] (a dipole term)."""
        lattice, ring = self._ring.lattice, self._ring
        saved = [float(lattice[i].PolynomB[0]) for i in self.sexts]
        try:
            for i, k, b0 in zip(self.sexts, kicks, saved):
                lattice[i].PolynomB[0] = b0 - k / lattice[i].Length
            ring.invalidate()
            yield
        finally:
            for i, b0 in zip(self.sexts, saved):
                lattice[i].PolynomB[0] = b0
            ring.invalidate()
