"""The fast linear-response surrogate against the full model."""

from __future__ import annotations

import numpy as np
import pytest

from iocsim.surrogate import SurrogateRangeError


def _random_change(rng, kick, skew):
    return np.concatenate([rng.uniform(-kick, kick, 57), rng.uniform(-skew, skew, 24)])


def test_exact_at_the_linearisation_point(ring_seed1, ring_surrogate):
    s = ring_surrogate
    s.set_correctors(ring_seed1.correctors())
    assert s.vertical_emittance() == pytest.approx(ring_seed1.vertical_emittance(), rel=1e-5)
    assert s.beam_size() == pytest.approx(ring_seed1.beam_size(), rel=1e-6)
    np.testing.assert_allclose(s.undulator_bpm_readings(), ring_seed1.undulator_bpm_readings(), atol=1e-12)


# At the edge the emittance is not within 1% in every draw (docs/ring.md); the beam size is.
@pytest.mark.parametrize("kick, skew, emit_tol, size_tol, orbit_tol",
                         [(20e-6, 2e-4, 0.005, 0.005, 2e-7), (50e-6, 5e-4, 0.02, 0.01, 1e-6)])
def test_within_tolerance_of_the_full_model(ring_seed1, ring_surrogate, kick, skew, emit_tol, size_tol, orbit_tol):
    ring, s = ring_seed1, ring_surrogate
    x0 = ring.correctors()
    rng = np.random.default_rng(42)
    errors = []
    try:
        for _ in range(4):
            x = x0 + _random_change(rng, kick, skew)
            ring.set_correctors(x)
            s.set_correctors(x)
            errors.append([s.vertical_emittance() / ring.vertical_emittance() - 1, s.beam_size() / ring.beam_size() - 1])
            np.testing.assert_allclose(s.undulator_bpm_readings(), ring.undulator_bpm_readings(), atol=orbit_tol)
    finally:
        ring.set_correctors(x0)
    errors = np.abs(errors)
    assert errors[:, 0].max() < emit_tol and errors[:, 1].max() < size_tol


def test_hessian_is_the_gauss_newton_form(ring_surrogate):
    j = ring_surrogate.jacobian
    assert j.shape == (81, 81)
    dx = np.r_[np.full(57, 3e-6), np.zeros(24)]
    s = ring_surrogate
    x0 = s.reference
    s.set_correctors(x0 + dx)
    e_plus = s.vertical_emittance()
    s.set_correctors(x0 - dx)
    e_minus = s.vertical_emittance()
    s.set_correctors(x0)
    curvature = (e_plus + e_minus - 2 * s.vertical_emittance()) / 1.0
    assert curvature == pytest.approx(2 * (j @ dx) @ (j @ dx), rel=1e-8)


def test_refuses_outside_the_validated_range_and_keeps_its_state(ring_surrogate):
    s = ring_surrogate
    x = s.reference.copy()
    s.set_correctors(x)
    before = s.vertical_emittance()
    x[3] += 80e-6
    with pytest.raises(SurrogateRangeError, match="VKICK04 moved 8e-05"):
        s.set_correctors(x)
    assert s.vertical_emittance() == before
    np.testing.assert_array_equal(s.correctors(), s.reference)


def test_relinearises_when_asked(ring_seed1):
    ring = ring_seed1
    x0 = ring.correctors()
    s = ring.surrogate(relinearise=True)
    x = x0.copy()
    x[10] += 120e-6
    try:
        s.set_correctors(x)
        np.testing.assert_array_equal(s.reference, x)
        assert s.vertical_emittance() == pytest.approx(ring.vertical_emittance(), rel=1e-5)
    finally:
        ring.set_correctors(x0)
