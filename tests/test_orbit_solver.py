"""OrbitSolver's quasi-Newton search and reused parse give a cold Newton search's results."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from ringmodel.envelope import equilibrium
from ringmodel.orbit_solver import OrbitSolver

#: Moving the start orbit by 1e-16 m moves the vertical emittance by up to 1.5e-5 relative at the
#: larger change below (5e-7 at the smaller), the round-off of the central-difference matrices: two
#: searches that converge by different paths agree to this, and exactly at the same orbit.
NOISE_REL = 5e-5


def _change(ring, scale: float = 1.0) -> np.ndarray:
    rng = np.random.default_rng(11)
    nk, ns = len(ring.kicker_names), len(ring.skew_names)
    return ring.correctors() + scale * np.r_[rng.normal(0, 2e-6, nk), rng.normal(0, 2e-5, ns)]


def _cold(ring, guess=None):
    """A new solver's Newton search (a fresh parse, no kept Jacobian) and its emittances."""
    orbit0, orbits, mats = OrbitSolver(ring.lattice).solve(guess)
    return orbit0, orbits, mats, equilibrium(ring.lattice, ring.radiating, orbits, mats)


@pytest.fixture
def ring(ring_seed1):
    x0 = ring_seed1.correctors()
    ring_seed1.envelope()
    yield ring_seed1
    ring_seed1.set_correctors(x0)


@pytest.mark.parametrize("scale", [1.0, 30.0])
def test_quasi_newton_gives_a_cold_newton_search_result(ring, scale):
    assert ring.solver._jacobian is not None  # the next search starts quasi-Newton
    ring.set_correctors(_change(ring, scale))
    env, orbits = ring.envelope(), ring.closed_orbit()
    _, _, _, cold = _cold(ring)
    np.testing.assert_allclose(env.orbit, cold.orbit, rtol=0, atol=1e-12)
    np.testing.assert_allclose(env.mode_emittances[:2], cold.mode_emittances[:2], rtol=NOISE_REL)
    assert env.r66[2, 2] == pytest.approx(cold.r66[2, 2], rel=NOISE_REL, abs=0)
    # exactly a full tracking at the orbit it returns, with a fresh parse
    orbit0, orbits_again, mats, _ = _cold(ring, env.orbit)
    np.testing.assert_array_equal(orbit0, env.orbit)
    np.testing.assert_array_equal(orbits_again, orbits)
    np.testing.assert_array_equal(mats[-1], env.m66)


def test_a_wrong_jacobian_falls_back_to_newton(ring, monkeypatch):
    tracked = []
    track = ring.solver._track
    monkeypatch.setattr(ring.solver, "_track", lambda parts, refpts: tracked.append(parts.shape[1]) or track(parts, refpts))
    ring.set_correctors(_change(ring))
    ring.solver._jacobian = -10.0 * np.eye(6)  # quasi-Newton steps that do not contract
    env = ring.envelope()
    assert tracked[0] == 1 and tracked.count(13) >= 2  # Newton's iterations took over
    orbit0, _, mats, cold = _cold(ring, env.orbit)
    np.testing.assert_array_equal(orbit0, env.orbit)  # converged: a fresh search stops where it starts
    np.testing.assert_array_equal(mats[-1], env.m66)
    np.testing.assert_array_equal(ring.solver._jacobian, env.m66 - np.eye(6))  # kept from the converged search


def test_a_new_array_or_another_lattice_tracked_is_parsed_again(ring):
    ring.set_correctors(_change(ring))
    ring.envelope()
    other = copy.deepcopy(ring.lattice)
    other[int(ring.skew_indices[0])].PolynomA[1] += 1e-2
    OrbitSolver(other).solve(None)  # pyAT's last parse is another lattice's
    np.testing.assert_array_equal(_cold(ring, ring.start_orbit)[3].m66, ring.envelope().m66)
    skew = ring.lattice[int(ring.skew_indices[0])]
    saved = skew.PolynomA
    skew.PolynomA = saved + np.r_[0.0, 1e-3, np.zeros(len(saved) - 2)]  # a new array, not seen by an old parse
    ring.invalidate()
    try:
        env = ring.envelope()
        np.testing.assert_array_equal(_cold(ring, env.orbit)[3].m66, env.m66)
    finally:
        skew.PolynomA = saved
        ring.invalidate()


def test_a_copy_parses_its_own_lattice(ring):
    twin = ring.copy()
    assert twin.solver._parsed is None and twin.solver.ring is twin.lattice
    x = _change(ring)
    ring.set_correctors(x)
    twin.set_correctors(x)
    np.testing.assert_array_equal(twin.envelope().m66, ring.envelope().m66)
