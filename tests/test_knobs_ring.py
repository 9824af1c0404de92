"""Knobs of a real model ring: spectrum, wave shape, 15 pm rule, Gauss-Newton vs finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from tuner.knobs import KnobFileError, KnobSet
from tuner.knobs.hessian import (finite_difference_hessian, full_finite_difference_hessian, gauss_newton_hessian,
                                 squared_beam_size)
from tuner.knobs.optics import count_crests
from tuner.knobs.plots import knob_wave

VERTICAL_TUNE = 8.79


def test_names_and_shapes_follow_the_ring(ring_knobs, knobs_ring):
    assert ring_knobs.corrector_names == tuple(knobs_ring.corrector_names)
    assert ring_knobs.vectors.shape == (81, 81) and ring_knobs.phases.shape == (81,)


def test_spectrum_is_ordered_and_spans_several_decades(ring_knobs):
    spectrum = ring_knobs.spectrum
    assert np.all(np.diff(spectrum) <= 0)
    assert spectrum[0] > 0
    assert np.log10(spectrum[0] / spectrum[spectrum > 0][-1]) > 4
    assert np.count_nonzero(spectrum > 0) > 70  # only a few directions are invisible to the emittance
    assert spectrum[0] / spectrum[7] > 3  # the leading knobs are stiff


def test_vectors_orthonormal_in_scaled_space_and_mixed_span(ring_knobs):
    w = ring_knobs.scaled_vectors()
    np.testing.assert_allclose(w.T @ w, np.eye(81), atol=1e-10)
    w8, m = ring_knobs.subset(8).scaled_vectors(), ring_knobs.mixed().scaled_vectors()
    np.testing.assert_allclose(m.T @ m, np.eye(8), atol=1e-10)
    np.testing.assert_allclose(m @ m.T, w8 @ w8.T, atol=1e-10)
    np.testing.assert_allclose(np.abs(w8.T @ m), 1 / np.sqrt(8), atol=1e-10)


def test_knob1_is_a_betatron_wave_with_about_qy_crests(ring_knobs):
    turns, strength = knob_wave(ring_knobs, 0)
    assert turns[-1] - turns[0] == pytest.approx(VERTICAL_TUNE, abs=1.0)
    assert abs(count_crests(turns, strength) - VERTICAL_TUNE) <= 1


def _symmetric_increase(model, dx, read=lambda m: m.vertical_emittance()):
    """Quadratic part of the emittance change along dx: mean of +dx and -dx minus the origin."""
    origin = np.array(model.correctors())
    try:
        e0 = read(model)
        model.set_correctors(origin + dx)
        ep = read(model)
        model.set_correctors(origin - dx)
        em = read(model)
    finally:
        model.set_correctors(origin)
    return 0.5 * (ep + em) - e0


def test_15_pm_rule_holds_in_the_model(ring_knobs, knobs_surrogate, knobs_ring):
    for j in range(4):  # knobs whose k15 stays inside the surrogate's validated range
        dx = ring_knobs.k15[j] * ring_knobs.vectors[:, j]
        linear = _symmetric_increase(knobs_surrogate, dx, lambda m: m.linear_emittance())
        assert linear == pytest.approx(15e-12, rel=1e-6, abs=0)
        # the mode mixing adds 3 p / eps_0 (p0 about 9 pm here) and a little more: about 1e-3
        assert _symmetric_increase(knobs_surrogate, dx) == pytest.approx(15e-12, rel=3e-3, abs=0)
    for j in range(8):  # the full ring is not exactly quadratic: within 0.6% for seed 1 (docs/knobs.md)
        dx = ring_knobs.k15[j] * ring_knobs.vectors[:, j]
        assert _symmetric_increase(knobs_ring, dx) == pytest.approx(15e-12, rel=0.02, abs=0)
    np.testing.assert_allclose(ring_knobs.step_sizes, 2 / 7 * ring_knobs.k15)


def test_gauss_newton_matches_finite_differences_on_the_full_ring(ring_knobs, knobs_ring):
    """FD curvature matrix of the full ring in the first n GN knobs against diag(GN eigenvalues).

    Steps of k15 along each knob and along each pair (about 15 pm of emittance,
    far above numerical noise); 1 + n (n + 1) full evaluations.
    """
    n = 5
    before = np.array(knobs_ring.correctors())
    amplitude = ring_knobs.k15[:n]
    steps = ring_knobs.vectors[:, :n] * amplitude
    fd = finite_difference_hessian(knobs_ring, steps) / np.outer(amplitude, amplitude)
    np.testing.assert_array_equal(knobs_ring.correctors(), before)
    gn = np.diag(ring_knobs.eigenvalues[:n])
    assert np.linalg.norm(fd - gn) / np.linalg.norm(gn) < 0.02
    fd_values, fd_vectors = np.linalg.eigh(fd)
    np.testing.assert_allclose(fd_values[::-1], ring_knobs.eigenvalues[:n], rtol=0.02)
    # leading eigenvector: the FD one lies along GN knob 1 (unit vectors in knob space)
    assert abs(fd_vectors[0, -1]) > 0.999


def test_the_beam_size_hessian_matches_the_full_ring_and_is_not_diagonal_in_the_knobs(ring_knobs, knobs_ring):
    """The knob set's Hessian of the squared beam size (central differences on the surrogate) against
    central differences of the full ring along the first 4 knobs (steps of k15; 21 full evaluations).

    The monitor sees the local coupling and dispersion besides the emittance: the knobs that diagonalise
    the emittance leave off-diagonal curvature in the beam size (that is why BO's prior uses this matrix).
    """
    n = 4
    amplitude = ring_knobs.k15[:n]
    fd = finite_difference_hessian(knobs_ring, ring_knobs.vectors[:, :n] * amplitude,
                                   squared_beam_size) / np.outer(amplitude, amplitude)
    model = ring_knobs.size_curvature()[:n, :n]
    assert np.linalg.norm(fd - model) / np.linalg.norm(model) < 0.05
    unit = ring_knobs.subset(8).size_curvature() * np.outer(ring_knobs.k15[:8], ring_knobs.k15[:8])
    off_diagonal = np.abs(unit - np.diag(np.diag(unit))).max()
    assert off_diagonal > 0.1 * np.diag(unit).mean()
    assert np.linalg.eigvalsh(unit).min() > 0


def test_full_finite_difference_hessian_of_the_surrogate_is_gauss_newton_at_the_reference(knobs_surrogate, ring_knobs):
    """FD Hessian of the surrogate's emittance against the knobs' 2 J^T J: the rest is of higher order at the reference.

    The mixing, the feed-down and the damping change add curvature of relative order 3 p0 / eps_0 (~1e-4)
    there; they show at the edge of the range, not in the knobs.
    """
    s = knobs_surrogate
    steps = np.where(np.array(ring_knobs.corrector_units) == "rad", 2e-7, 2e-6)
    fd = full_finite_difference_hessian(s, steps)
    gn = gauss_newton_hessian(s)
    scaled = np.outer(ring_knobs.scales, ring_knobs.scales)
    difference = np.abs((fd - gn) * scaled).max() / np.abs(gn * scaled).max()
    assert 1e-6 < difference < 2e-3, difference


def test_saved_set_loads_against_the_ring_and_refuses_another(ring_knobs, knobs_ring, tmp_path):
    path = ring_knobs.save(tmp_path / "ring.npz")
    back = KnobSet.load(path, knobs_ring.corrector_names)
    np.testing.assert_array_equal(back.vectors, ring_knobs.vectors)
    with pytest.raises(KnobFileError, match="do not match the machine configuration"):
        KnobSet.load(path, list(knobs_ring.kicker_names))
