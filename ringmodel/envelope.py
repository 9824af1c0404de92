"""Equilibrium beam envelope of a radiating ring, and the linear residuals behind it.

:func:`equilibrium` is Ohmi's envelope method as in ``at.ohmi_envelope``, with
the per-element loop replaced by one ``find_m66`` call over the exits of the
radiating elements and batched numpy sums of their diffusion matrices:

    B = sum_i T_i D_i T_i^T,  T_i = M_ring M_i^-1,   R = M R M^T + B,

where ``D_i`` is element i's diffusion matrix at its exit and ``M_i`` the
transfer matrix from the start (the VBSM source point) to that exit.

:func:`mode_terms` writes the vertical mode emittance and the projected
vertical beam size at the start through quantities that vary smoothly (to
first order linearly) with the correctors.  In the gauge-fixed normal-mode
basis ``A`` (each 2x2 block rotated so that A[2k, 2k+1] = 0), averaging over
betatron phase gives

    eps_y = sum_i tr(a_i D_i a_i^T),  a_i = (A^-1 T_i)[2:4] / sqrt(2 (1 - |lambda_y|^2)),
    sigma_y^2 = beta_y eps_y + eps_x |A[2,0:2]|^2 + eps_z |A[2,4:6]|^2,

which is what the fast surrogate linearises.
"""

from __future__ import annotations

from dataclasses import dataclass

import at
import numpy as np
from at.tracking import diffusion_matrix, internal_lpass
from scipy.linalg import solve_sylvester

#: Reduced Compton wavelength-based constant C_q [m] of the quantum-excitation formulas.
CQ = 3.8319e-13


@dataclass(frozen=True)
class Envelope:
    """Equilibrium quantities at the start of the ring (the VBSM source point)."""

    orbit: np.ndarray  #: (6,) closed orbit at the start
    m66: np.ndarray  #: one-turn matrix
    r66: np.ndarray  #: equilibrium beam matrix
    mode_emittances: np.ndarray  #: (3,) normal-mode emittances [m rad], without the quantum floor
    transfers: np.ndarray  #: (n, 6, 6) T_i, from each radiating element's exit to the end
    entrance_transfers: np.ndarray  #: (n, 6, 6) the same from each radiating element's entrance
    diffusion: np.ndarray  #: (n, 6, 6) D_i


def radiating_elements(ring: at.Lattice) -> np.ndarray:
    """Indices of the elements whose pass method radiates."""
    return np.array([i for i, e in enumerate(ring) if e.PassMethod.endswith("RadPass")], dtype=int)


def orbit_along(ring: at.Lattice, orbit0: np.ndarray) -> np.ndarray:
    """(n_elements + 1, 6) closed orbit at each element entrance and at the end."""
    out = internal_lpass(ring, orbit0.copy(order="K"), refpts=at.All)
    return np.squeeze(out, axis=(1, 3)).T


def equilibrium(ring: at.Lattice, rad: np.ndarray, orbits: np.ndarray, mats: np.ndarray,
                held: tuple[np.ndarray, np.ndarray] | None = None) -> Envelope:
    """Equilibrium envelope of the radiating ``ring`` from the orbit and matrices of
    :class:`~ringmodel.orbit_solver.OrbitSolver`.

    ``held = (rows, matrices)`` takes the diffusion matrices of those rows of ``rad`` as given
    instead of computing them on the orbit.
    """
    energy, particle = ring.energy, ring.particle
    diff = np.empty((len(rad), 6, 6))
    computed = np.ones(len(rad), dtype=bool)
    if held is not None:
        diff[held[0]], computed[held[0]] = held[1], False
    for k in np.flatnonzero(computed):
        diff[k] = diffusion_matrix(ring[int(rad[k])], orbits[rad[k]], energy=energy, particle=particle)
    mring = mats[-1]
    largest = float(np.abs(np.linalg.eigvals(mring)).max())
    if largest >= 1.0:
        raise at.AtError(f"no equilibrium: a mode is not damped (|lambda| = {largest:.7f}); the beam is lost "
                         "with these settings")
    transfers = mring @ np.linalg.inv(mats[rad + 1])
    entrance_transfers = mring @ np.linalg.inv(mats[rad])
    bcum = np.einsum("nij,njk,nlk->il", transfers, diff, transfers)
    ainv = np.linalg.inv(mring)
    r66 = solve_sylvester(ainv, -mring.T, ainv @ bcum)
    r66 = 0.5 * (r66 + r66.T)
    emit = at.get_tunes_damp(mring, r66).mode_emittances
    return Envelope(orbits[0], mring, r66, np.asarray(emit), transfers, entrance_transfers, diff)


def gauge_fixed_amatrix(m66: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normal-mode matrix A of ``m66`` with a fixed phase per mode, and the eigenvalues.

    Each 2x2 column block k is rotated so that A[2k, 2k+1] = 0 and A[2k, 2k] > 0,
    which removes the arbitrary phase an eigen-solver returns.
    """
    a, lam = at.a_matrix(m66)
    a = a.copy()
    for k in range(3):
        c = slice(2 * k, 2 * k + 2)
        phi = np.arctan2(a[2 * k, 2 * k + 1], a[2 * k, 2 * k])
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        a[:, c] = a[:, c] @ rot
        if a[2 * k, 2 * k] < 0:
            a[:, c] = -a[:, c]
    return a, lam


#: The symplectic form of one plane, and of the three (x, px, y, py, delta, ct).
SYMPLECTIC_2 = np.array([[0.0, 1.0], [-1.0, 0.0]])
SYMPLECTIC_6 = np.kron(np.eye(3), SYMPLECTIC_2)


@dataclass(frozen=True)
class ModeTerms:
    """The pieces of the vertical emittance and beam size that vary smoothly with the correctors.

    With a_i = (A^-1 T_i)[2:4] / sqrt(2 (1 - |lambda_y|^2)) (the vertical-mode rows,
    gauge-fixed A) and the diffusion split as D_i = l_i l_i^T + S_i, where
    l_i = D_i[:, 4] / sqrt(D_i[4, 4]) carries the energy kick,

        eps_y  = sum_i |a_i l_i|^2 + sum_i tr(a_i S_i a_i^T),
        sigma_y^2 ~ beta_y eps_y + |s|^2,  s = (sqrt(eps_x) A[2, 0:2], sqrt(eps_z) A[2, 4:6]).

    ``r`` = (a_i l_i) flattened is nearly linear in the correctors; ``a`` is
    kept for the indefinite remainder S_i, which pyAT's fourth-order
    integrator (negative weights) leaves in the diffusion matrices.

    ``r_x`` is the part of ``r`` that reaches the vertical mode through its
    horizontal components (the coupling of the horizontal dispersion), the rest
    is the vertical dispersion: with A_i = T_i^-1 A the normal-mode matrix at
    element i, a_i l_i = -S_2 A_i[:, 2:4]^T S l_i, where the energy kick reaches
    the mode through its path-length row, A_i[5, 2:4] ~ A_i[0:4, 2:4]^T S_4 eta_i,
    whose horizontal rows are kept.
    """

    r: np.ndarray  #: (2 n,) principal emittance residual
    a: np.ndarray  #: (n, 2, 6) scaled vertical-mode rows
    s_rest: np.ndarray  #: (n, 6, 6) the remainder S_i
    s: np.ndarray  #: (4,) beam-size residual of the other two modes
    r_x: np.ndarray  #: (2 n,) the part of r through the vertical mode's horizontal components
    decrement: float  #: 1 - |lambda_y|^2, the vertical mode's radiation damping per turn


def mode_terms(env: Envelope) -> ModeTerms:
    """Split the envelope at the start into the smooth terms of :class:`ModeTerms`."""
    amat, lam = gauge_fixed_amatrix(env.m66)
    decrement = 1.0 - abs(lam[1]) ** 2
    norm = np.sqrt(2.0 * decrement)
    a = (np.linalg.inv(amat) @ env.transfers)[:, 2:4, :] / norm
    d = env.diffusion
    d44 = d[:, 4, 4]
    radiates = d44 > 0  # an element of (nearly) zero length radiates nothing: no energy kick to split off
    lvec = np.where(radiates[:, None], d[:, :, 4] / np.sqrt(np.where(radiates, d44, 1.0))[:, None], 0.0)
    rest = d - lvec[:, :, None] * lvec[:, None, :]
    r = np.einsum("nij,nj->ni", a, lvec).ravel()
    # horizontal part: A_i = T_i^-1 A; the dispersion from its longitudinal columns, A_i[0:4, 4:6] = eta A_i[4, 4:6]
    a_i = np.linalg.solve(env.transfers, np.broadcast_to(amat, env.transfers.shape))
    z = a_i[:, 4, 4:6]
    eta_x = np.einsum("nij,nj->ni", a_i[:, 0:2, 4:6], z) / np.sum(z * z, axis=1)[:, None]
    sl = lvec @ SYMPLECTIC_6.T
    through_x = sl[:, 0:2] + (eta_x @ SYMPLECTIC_2.T) * sl[:, 5:6]
    r_x = -np.einsum("ij,nkj,nk->ni", SYMPLECTIC_2, a_i[:, 0:2, 2:4], through_x).ravel() / norm
    ex, _, ez = np.clip(env.mode_emittances, 0.0, None)
    s = np.concatenate([np.sqrt(ex) * amat[2, 0:2], np.sqrt(ez) * amat[2, 4:6]])
    return ModeTerms(r, a, rest, s, r_x, float(decrement))


def quantum_floor(ring4: at.Lattice) -> tuple[float, float]:
    """Vertical emittance floor from the photon opening angle, and beta_y at the start.

    eps_y,min = 13/55 * C_q / J_y * <beta_y |G|^3> / <G^2>, with J_y = 1 and G = 1/rho,
    integrated over the dipoles of the 4D lattice ``ring4``.
    """
    bends = np.array([i for i, e in enumerate(ring4) if isinstance(e, at.Dipole) and e.Length > 0
                      and e.BendingAngle != 0], dtype=int)
    refpts = np.unique(np.concatenate([[0], bends, bends + 1]))
    _, _, ld = at.get_optics(ring4, refpts=refpts)
    at_ref = ld.beta[:, 1]
    beta_y = 0.5 * (at_ref[np.searchsorted(refpts, bends)] + at_ref[np.searchsorted(refpts, bends + 1)])
    length = np.array([ring4[i].Length for i in bends])
    g = np.array([ring4[i].BendingAngle for i in bends]) / length
    floor = 13.0 / 55.0 * CQ * np.sum(beta_y * np.abs(g) ** 3 * length) / np.sum(g**2 * length)
    return float(floor), float(at_ref[0])
