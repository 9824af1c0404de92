"""The closed orbit in 6D with the transfer matrices along the ring: :class:`OrbitSolver`."""

from __future__ import annotations

import operator
from itertools import chain
from typing import Any

import at
import numpy as np
from at.tracking.atpass import atpass


def _structure(ring: at.Lattice) -> list[Any]:
    """The elements of ``ring`` and their attribute values, in order: what pyAT's parse reads."""
    return [*ring, *chain.from_iterable(map(dict.values, map(vars, ring)))]


class OrbitSolver:
    """Closed-orbit search in 6D that also yields the transfer matrices.

    A *full tracking* takes the reference particle and twelve offset ones (one
    step either side in each coordinate) once around the ring, recording them
    at every element: it gives the orbit everywhere and, by central
    differences, the transfer matrix from the start to every element.  The
    search ends at the first full tracking whose Newton step is below the
    tolerance and returns what that tracking gives at its start orbit.  The
    fixed-point condition is pyAT's (``find_orbit6``).

    Before that, once a search has converged, its one-turn matrix is kept as
    the Jacobian of the next: the next search first iterates with the reference
    particle alone, recorded at the end only (about a tenth of a full
    tracking), until its step is below ``QUASI_NEWTON_MARGIN`` times the
    tolerance or stops contracting, then tracks in full.  If that full
    tracking's step is not below the tolerance, Newton's iterations go on.
    A search that may ``finish`` early is Newton's alone, as before.

    pyAT parses the lattice (reads every element's attributes) before tracking,
    at about twice the cost of a full tracking.  The parse is reused while the
    lattice holds the same elements with the same attribute objects as at this
    solver's last tracking: tracking reads numpy-array attributes (``KickAngle``,
    ``PolynomA``, ...) through pointers, so in-place changes of strengths are
    seen, and pyAT itself parses again if another lattice was tracked since.
    """

    #: Offsets either side of the orbit: half of pyAT's XYStep / DPStep, as ``find_m66``
    #: uses, which keeps this and ``ohmi_envelope`` within ~3e-7 of each other.
    XY_STEP, DP_STEP = 1.5e-8, 1.5e-6
    #: The quasi-Newton iterations stop below this fraction of the tolerance, so that the
    #: full tracking that follows nearly always ends the search.
    QUASI_NEWTON_MARGIN = 1e-3

    def __init__(self, ring: at.Lattice, tolerance: float = 1e-12, max_iterations: int = 20):
        self.ring = ring
        self.tolerance, self.max_iterations = tolerance, max_iterations
        length = ring.circumference
        f_rf = ring.get_rf_frequency()
        self._harmonic = round(f_rf * length / ring.beta / at.clight)
        self._theta = np.zeros(6)
        self._theta[5] = ring.beta * at.clight * self._harmonic / f_rf - length
        self._steps = np.array([self.XY_STEP] * 4 + [self.DP_STEP] * 2)
        self._refs = np.arange(len(ring) + 1, dtype=np.uint32)
        self._end = self._refs[-1:]
        self._jacobian: np.ndarray | None = None  # one-turn matrix minus 1 of the last converged search
        self._parsed: list[Any] | None = None  # _structure at this solver's last tracking
        self._reuse = False

    def __getstate__(self) -> dict[str, Any]:
        """A copy parses its own lattice once (pyAT knows a lattice by its address only)."""
        return {**self.__dict__, "_parsed": None, "_reuse": False}

    def solve(self, guess: np.ndarray | None, df: float = 0.0,
              finish: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (orbit0, orbits (n+1, 6) at every element entrance, matrices (n+1, 6, 6)).

        ``df`` [Hz] shifts the RF frequency (for a dispersion measurement).  A Newton step below
        ``finish`` [m, rad] (and above the tolerance) is not tracked again: the orbits are moved by
        the matrices times the step, exact to second order in it, and the matrices kept (their
        change is of first order in the step).  Such a search takes no quasi-Newton iterations, so
        that the surrogate's finite differences keep the results they were measured with.
        """
        ring = self.ring
        if guess is None:
            guess, _ = at.find_orbit6(ring)
        x0 = np.array(guess, dtype=float)
        theta = self._theta.copy()
        if df:
            f_rf = ring.get_rf_frequency()
            theta[5] += ring.beta * at.clight * self._harmonic * (1.0 / (f_rf + df) - 1.0 / f_rf)
        self._reuse = self._unchanged()
        if self._jacobian is not None and not finish:
            x0 = self._quasi_newton(x0, theta, self._jacobian)
        return self._newton(x0, theta, finish)

    def _unchanged(self) -> bool:
        """Whether the lattice holds the same elements and attribute objects as at this solver's last tracking."""
        now, before = _structure(self.ring), self._parsed
        self._parsed = now
        return before is not None and len(now) == len(before) and all(map(operator.is_, now, before))

    def _track(self, parts: np.ndarray, refpts: np.ndarray) -> np.ndarray:
        """(6, particles, refpts) coordinates of ``parts`` (6, particles, left as they are) tracked once around."""
        ring = self.ring
        out = atpass(ring, np.array(parts, order="F"), 1, refpts=refpts, energy=ring.energy, particle=ring.particle,
                     reuse=self._reuse)
        self._reuse = True
        return out[:, :, :, 0]

    def _quasi_newton(self, x0: np.ndarray, theta: np.ndarray, jacobian: np.ndarray) -> np.ndarray:
        """The start orbit refined from ``x0`` by tracking the reference particle alone, with a fixed ``jacobian``.

        Stops once the step is below the tolerance times ``QUASI_NEWTON_MARGIN`` (that step taken), or before
        a step that is not at most half the previous one, or at the last orbit tracked before the particle is
        lost (the Newton search reports a loss).
        """
        step, last = None, np.inf
        for _ in range(self.max_iterations):
            end = self._track(x0[:, None], self._end)[:, 0, -1]
            if not np.all(np.isfinite(end)):
                return x0 if step is None else x0 + step
            step = np.linalg.solve(jacobian, end - x0 - theta)
            size = float(np.linalg.norm(step))
            if size > 0.5 * last:
                return x0
            x0 = x0 - step
            if size < self.tolerance * self.QUASI_NEWTON_MARGIN:
                return x0
            last = size
        return x0

    def _newton(self, x0: np.ndarray, theta: np.ndarray,
                finish: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Newton's iterations from ``x0``, each a full tracking, as :meth:`solve` returns them."""
        for _ in range(self.max_iterations):
            delta = np.diag(self._steps)
            out = self._track(np.column_stack([x0, x0[:, None] + delta, x0[:, None] - delta]), self._refs)
            if not np.all(np.isfinite(out[:, :, -1])):
                raise at.AtError("no closed orbit: the beam is lost with these settings")
            end = out[:, :, -1]
            m66 = (end[:, 1:7] - end[:, 7:]) / (2 * self._steps)
            step = np.linalg.solve(m66 - np.eye(6), end[:, 0] - x0 - theta)
            size = np.linalg.norm(step)
            if size < max(self.tolerance, finish):
                self._jacobian = m66 - np.eye(6)
                orbits = out[:, 0, :].T
                mats = np.transpose(out[:, 1:7, :] - out[:, 7:, :], (2, 0, 1)) / (2 * self._steps)
                if size >= self.tolerance:
                    return x0 - step, orbits - mats @ step, mats
                return x0, orbits, mats
            x0 = x0 - step
        raise at.AtError(f"closed orbit did not converge in {self.max_iterations} iterations")
