"""Radiation damping of the vertical mode in the quadrupoles, where the orbit makes them radiate.

A quadrupole on the axis does not radiate; on an orbit (x, y) its field is
``K (y, x)`` and, in pyAT's radiating pass, a particle loses the energy
``C_rad (1 + delta)^2 K^2 (x^2 + y^2) L`` (``C_rad = C_gamma E^3 / 2 pi``).
A vertical orbit changes the vertical mode's damping per turn,
``d = 1 - |lambda_y|^2``, in two ways.  The loss depends on the particle's own
height, ``-2 C_rad K^2 y L`` per metre of it, which couples the vertical motion
to the energy through the mode's path-length component and, with the vertical
dispersion the orbit itself makes, *lowers* the damping; and the loss reduces
the vertical momentum, which raises it.  To first order in the radiation
(``d = -sum a_2^T (P^T S + S P) a_3`` over the elements' non-symplectic parts P,
with a_2, a_3 the mode's columns of the normal-mode matrix A)

    d = d_dipoles + sum_q C_rad K_q^2 L_q (2 y_q w_q + s_q y_q^2),
    w = A[2, 2] A[5, 3] - A[2, 3] A[5, 2],   s = det A[2:4, 2:4]  (~1),

at the quadrupoles' entrances and exits (averaged).  ``y`` and ``w`` are both of
first order in the kicks, so this part of ``d`` is of second order: a
linearisation misses it, and at the edge of the surrogate's range it moves the
vertical emittance, ``eps_y ~ 1 / d``, by up to 1.5%.  Sextupoles and
correctors do not radiate here (``Lattice.enable_6d`` gives them no radiating pass).
"""

from __future__ import annotations

import math

import at
import numpy as np
from at.constants import Cgamma

from .envelope import Envelope, gauge_fixed_amatrix


def radiation_constant(energy: float) -> float:
    """``C_rad = C_gamma E^3 / 2 pi`` [m] of pyAT's radiating passes, ``E`` in eV."""
    return float(Cgamma * energy**3 / (2.0 * math.pi))


class QuadrupoleDamping:
    """The vertical mode's damping terms at the radiating quadrupoles of ``lattice``."""

    def __init__(self, lattice: at.Lattice, radiating: np.ndarray):
        rows = [k for k, i in enumerate(radiating) if isinstance(lattice[int(i)], at.Quadrupole)]
        self.rows = np.array(rows, dtype=int)  #: their positions among the radiating elements
        self.elements = np.asarray(radiating)[self.rows]  #: their lattice indices
        length = np.array([lattice[int(i)].Length for i in self.elements])
        k1 = np.array([lattice[int(i)].K for i in self.elements])
        #: ``C_rad K^2 L`` per quadrupole [1/m^2]
        self.weights = radiation_constant(lattice.energy) * k1**2 * length

    def terms(self, env: Envelope, orbits: np.ndarray) -> np.ndarray:
        """``(y, w, s)`` at each quadrupole, concatenated, from the envelope and the orbit along the ring."""
        amat, _ = gauge_fixed_amatrix(env.m66)
        ends = np.concatenate([env.entrance_transfers[self.rows], env.transfers[self.rows]])
        b = np.linalg.solve(ends, np.broadcast_to(amat, ends.shape))[:, :, 2:4]  # T_i A_i = A
        w = b[:, 2, 0] * b[:, 5, 1] - b[:, 2, 1] * b[:, 5, 0]
        s = b[:, 2, 0] * b[:, 3, 1] - b[:, 3, 0] * b[:, 2, 1]
        y = np.concatenate([orbits[self.elements, 2], orbits[self.elements + 1, 2]])
        ends = np.stack([y, w, s]).reshape(3, 2, len(self.rows))  # (y, w, s) x (entrance, exit) x quadrupole
        return ends.mean(axis=1).ravel()

    def second_order(self, terms0: np.ndarray, response: np.ndarray) -> np.ndarray:
        """Symmetric M with ``d(dx) - d(0) - grad.dx = dx.M.dx`` from :meth:`terms` and its response (3n x correctors)."""
        n = len(self.rows)
        ry, rw = response[:n], response[n : 2 * n]
        s0 = terms0[2 * n :]
        a = self.weights[:, None]
        cross = ry.T @ (a * rw)
        return cross + cross.T + ry.T @ (a * s0[:, None] * ry)
