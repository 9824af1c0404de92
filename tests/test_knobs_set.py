"""KnobSet algebra, file format and settings, on a synthetic Hessian (no ring needed)."""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace

import numpy as np
import pytest

from tuner.config import ConfigError
from tuner.knobs import KnobFileError, KnobSet, eigen_knobs, knob_settings, sylvester_hadamard
from tuner.knobs.knobset import fix_signs
from tuner.knobs.optics import count_crests

NAMES = tuple(f"VKICK{i:02d}" for i in range(1, 58)) + tuple(f"SKQ{i:02d}" for i in range(1, 25))


@pytest.fixture(scope="module")
def settings():
    return knob_settings()


@pytest.fixture(scope="module")
def hessian():
    """A PSD Hessian in physical units with a spread spectrum, like 2 J^T J."""
    rng = np.random.default_rng(7)
    jac = rng.normal(size=(60, 81)) * np.logspace(0, -4, 60)[:, None]
    jac[:, :57] *= 1e-1 / 1e-5  # residual per rad: order 1e-1 per scaled unit
    jac[:, 57:] *= 1e-1 / 3e-5
    return 2.0 * jac.T @ jac * 1e-12


@pytest.fixture(scope="module")
def knobs(hessian, settings):
    return eigen_knobs(hessian, NAMES, settings, provenance={"model_seed": 3, "model_state": "corrected"})


def test_hadamard_is_orthonormal_with_equal_entries():
    h = sylvester_hadamard(8)
    np.testing.assert_allclose(h @ h.T, np.eye(8), atol=1e-15)
    np.testing.assert_allclose(np.abs(h), 1 / np.sqrt(8))
    with pytest.raises(ValueError, match="power of two"):
        sylvester_hadamard(6)


def test_eigen_knobs_ordered_orthonormal_and_diagonalise_the_hessian(knobs, hessian):
    assert knobs.count == 81 and knobs.kind == "eigen"
    assert np.all(np.diff(knobs.eigenvalues) <= 0)
    w = knobs.scaled_vectors()
    np.testing.assert_allclose(w.T @ w, np.eye(81), atol=1e-12)
    curvature = knobs.vectors.T @ hessian @ knobs.vectors  # physical vectors against the physical Hessian
    scale = knobs.eigenvalues[0]
    np.testing.assert_allclose(curvature / scale, np.diag(knobs.eigenvalues) / scale, atol=1e-10)


def test_sign_convention_largest_scaled_component_positive(knobs, hessian, settings):
    w = knobs.scaled_vectors()
    top = np.argmax(np.abs(w), axis=0)
    assert np.all(w[top, np.arange(81)] > 0)
    # the convention, not eigh's arbitrary signs, decides: reversing some correctors (H -> D H D) reverses
    # their rows, and each knob is flipped back to keep its largest component positive
    d = np.where(np.random.default_rng(2).random(81) < 0.5, -1.0, 1.0)
    flipped = eigen_knobs(hessian * np.outer(d, d), NAMES, settings)
    n = 40  # well-separated eigenvalues: their vectors are unique up to sign
    expected = d[:, None] * knobs.vectors[:, :n] * d[top[:n]]
    np.testing.assert_allclose(flipped.vectors[:, :n], expected, rtol=0, atol=1e-9 * np.abs(expected).max())
    # on a tie the first such index is made positive
    np.testing.assert_array_equal(fix_signs(np.array([[-0.5, 0.6], [0.5, -0.6]])), [[0.5, 0.6], [-0.5, -0.6]])


def test_scaling_maps_vectors_back_to_physical_units(knobs, hessian):
    np.testing.assert_array_equal(knobs.scales[:57], 1e-5)
    np.testing.assert_array_equal(knobs.scales[57:], 3e-5)
    assert knobs.corrector_units[:57] == ("rad",) * 57 and knobs.corrector_units[57:] == ("1/m",) * 24
    # the configured families set scales and units, and the physical vectors v = S w solve
    # H v = lambda S^-2 v (w the eigenvectors of the scaled Hessian S H S)
    custom = knob_settings({"knobs": {"families": {"kicker": {"scale": 2e-5, "unit": "radian"},
                                                   "skew": {"scale": 1e-4}}}})
    other = eigen_knobs(hessian, NAMES, custom)
    assert other.corrector_units[:57] == ("radian",) * 57 and other.corrector_units[57:] == ("1/m",) * 24
    for ks, kick, skew in ((knobs, 1e-5, 3e-5), (other, 2e-5, 1e-4)):
        scales = np.r_[np.full(57, kick), np.full(24, skew)]
        np.testing.assert_array_equal(ks.scales, scales)
        v = ks.vectors[:, :20]
        rhs = v * ks.eigenvalues[:20] / scales[:, None] ** 2
        np.testing.assert_allclose(hessian @ v, rhs, rtol=0, atol=1e-9 * np.abs(rhs).max())


def test_k15_and_step_follow_the_15_pm_rule(knobs, hessian):
    for j in range(8):
        dx = knobs.k15[j] * knobs.vectors[:, j]
        assert 0.5 * dx @ hessian @ dx == pytest.approx(15e-12, rel=1e-9, abs=0)
    np.testing.assert_allclose(knobs.step_sizes, knobs.k15 * 2 / 7)


def test_null_directions_get_zero_eigenvalue_and_infinite_k15(knobs):
    # the synthetic Jacobian has 60 rows: 21 directions leave the emittance unchanged
    assert np.count_nonzero(knobs.eigenvalues == 0) == 21 and np.all(knobs.eigenvalues[:60] > 0)
    assert np.all(np.isinf(knobs.k15[60:])) and np.all(np.isfinite(knobs.k15[:60]))


def test_subset_and_default_count(knobs):
    first = knobs.subset()
    assert first.count == 8 and first.labels == tuple(f"K{i}" for i in range(1, 9))
    np.testing.assert_array_equal(knobs.subset(3).vectors, knobs.vectors[:, :3])
    for bad in (0, 82, 2.5, True):
        with pytest.raises(ValueError, match="subset size"):
            knobs.subset(bad)


def test_mixed_knobs_same_span_orthonormal_equal_mix(knobs, hessian):
    mixed = knobs.mixed()
    w8, m = knobs.subset(8).scaled_vectors(), mixed.scaled_vectors()
    np.testing.assert_allclose(m.T @ m, np.eye(8), atol=1e-12)
    np.testing.assert_allclose(m @ m.T, w8 @ w8.T, atol=1e-12)  # same projector: same span
    np.testing.assert_allclose(np.abs(w8.T @ m), 1 / np.sqrt(8), atol=1e-12)
    curvature = np.diag(mixed.vectors.T @ hessian @ mixed.vectors)
    np.testing.assert_allclose(mixed.eigenvalues, curvature, rtol=1e-9)
    with pytest.raises(ValueError, match="at least 8"):
        knobs.subset(4).mixed()
    with pytest.raises(ValueError, match="eigen"):
        mixed.mixed()


def test_identity_basis_for_raw_magnets(knobs, hessian):
    raw = knobs.magnets()
    assert raw.kind == "identity" and raw.labels == NAMES and raw.count == 81
    np.testing.assert_array_equal(raw.vectors, np.diag(knobs.scales))
    np.testing.assert_allclose(raw.eigenvalues, np.diag(hessian) * knobs.scales**2)
    np.testing.assert_allclose(raw.corrector_change(np.eye(81)[3]), knobs.scales * np.eye(81)[3])
    bare = KnobSet.identity(NAMES, knobs.scales)
    assert np.all(np.isnan(bare.step_sizes))
    with pytest.raises(ValueError, match="scales"):
        KnobSet.identity(NAMES, knobs.scales[:5])


def test_corrector_change_checks_shape(knobs):
    sub = knobs.subset(8)
    np.testing.assert_allclose(sub.corrector_change(np.ones(8)), sub.vectors.sum(axis=1))
    with pytest.raises(ValueError, match="dimension 8"):
        sub.corrector_change(np.ones(7))


def test_round_trip_keeps_everything(knobs, tmp_path):
    path = knobs.save(tmp_path / "k.npz")
    back = KnobSet.load(path, NAMES)
    assert back.corrector_names == NAMES and back.labels == knobs.labels and back.kind == "eigen"
    for attr in ("vectors", "eigenvalues", "scales", "spectrum", "hessian", "k15", "step_sizes"):
        np.testing.assert_array_equal(getattr(back, attr), getattr(knobs, attr))
    assert back.provenance == knobs.provenance and back.default_count == 8
    meta = json.loads(str(np.load(path)["metadata"]))
    assert meta["format"] == "tuner.knobset" and meta["format_version"] == 1
    assert meta["provenance"]["model_seed"] == 3 and "sign_convention" in meta
    mixed = KnobSet.load(knobs.mixed().save(tmp_path / "m.npz"))
    np.testing.assert_array_equal(mixed.vectors, knobs.mixed().vectors)


def test_load_refuses_other_corrector_names(knobs, tmp_path):
    path = knobs.save(tmp_path / "k.npz")
    with pytest.raises(KnobFileError, match=r"not in the file: \['SKQ99'\]; not in the machine: \['SKQ24'\]"):
        KnobSet.load(path, NAMES[:-1] + ("SKQ99",))
    with pytest.raises(KnobFileError, match="81 names in the file, 80 expected"):
        KnobSet.load(path, NAMES[:-1])
    with pytest.raises(KnobFileError, match="another order: position 0"):
        KnobSet.load(path, NAMES[1:2] + NAMES[:1] + NAMES[2:])


def _rewrite(src, dst, **changes):
    with np.load(src) as data:
        arrays = {k: data[k] for k in data.files}
    arrays.update(changes)
    with open(dst, "wb") as fh:
        np.savez(fh, **arrays)
    return dst


def test_load_refuses_bad_files(knobs, tmp_path):
    path = knobs.save(tmp_path / "k.npz")
    meta = json.loads(str(np.load(path)["metadata"]))
    with pytest.raises(KnobFileError, match="format version 2"):
        newer = np.array(json.dumps({**meta, "format_version": 2}))
        KnobSet.load(_rewrite(path, tmp_path / "v.npz", metadata=newer))
    with pytest.raises(KnobFileError, match="step_sizes"):
        KnobSet.load(_rewrite(path, tmp_path / "s.npz", step_sizes=np.ones(81)))
    with pytest.raises(KnobFileError, match="vectors must have shape"):
        KnobSet.load(_rewrite(path, tmp_path / "b.npz", vectors=np.ones((80, 81))))
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(KnobFileError, match="cannot read"):
        KnobSet.load(tmp_path / "junk.npz")
    with pytest.raises(KnobFileError, match="cannot read"):
        KnobSet.load(tmp_path / "absent.npz")
    with zipfile.ZipFile(tmp_path / "other.npz", "w") as zf:
        zf.writestr("x.npy", b"")
    with pytest.raises(KnobFileError):
        KnobSet.load(tmp_path / "other.npz")


def test_settings_refuse_bad_keys_and_values():
    with pytest.raises(ConfigError, match="knobs.families.skew.scael"):
        knob_settings({"knobs": {"families": {"skew": {"scael": 1}}}})
    with pytest.raises(ConfigError, match="knobs.families.kicker.scale must be a positive"):
        knob_settings({"knobs": {"families": {"kicker": {"scale": -1}}}})
    with pytest.raises(ConfigError, match="knobs.count"):
        knob_settings({"knobs": {"count": 0}})
    custom = knob_settings({"knobs": {"families": {"skew": {"scale": 1e-3}}, "count": 4}})
    assert custom.count == 4 and custom.scales(["SKQ01", "VKICK01"]).tolist() == [1e-3, 1e-5]
    with pytest.raises(ConfigError, match="'HKICK1' matches no family"):
        custom.scales(["HKICK1"])


def test_count_crests_counts_positive_lobes_around_the_ring():
    phase = np.sort(np.random.default_rng(2).uniform(0, 2 * np.pi * 8.79, 57))
    wave = np.cos(phase * 9 / 8.79 + 0.3)  # a closed betatron-like wave with 9 periods around the ring
    assert count_crests(phase, wave) == 9
    assert count_crests(phase[::-1], wave[::-1]) == 9  # input order does not matter
    assert count_crests(phase, wave * (2 + np.sin(phase))) == 9  # positive weights do not matter
    assert count_crests(np.arange(4.0), np.array([1.0, -1.0, 1.0, -1.0])) == 2
    assert count_crests(np.arange(5.0), np.array([1.0, -1.0, 1.0, -1.0, 1.0])) == 2  # ends join
    assert count_crests(np.arange(3.0), -np.ones(3)) == 0
    assert count_crests(np.arange(3.0), np.ones(3)) == 1


def test_size_hessian_is_carried_through_derived_sets_and_the_file(knobs, hessian, tmp_path):
    assert knobs.size_curvature() is None  # a set built without a model of the beam size has none
    rng = np.random.default_rng(11)
    size = hessian * 30.0 + 1e-3 * np.diag(rng.random(81)) * np.abs(hessian).max()  # another PSD matrix
    ks = replace(knobs, size_hessian=size)
    full = ks.size_curvature()
    tol = 1e-12 * np.abs(full).max()
    np.testing.assert_allclose(full, ks.vectors.T @ size @ ks.vectors, rtol=1e-10, atol=tol)
    np.testing.assert_allclose(ks.subset(8).size_curvature(), full[:8, :8], rtol=1e-12, atol=tol)
    q = sylvester_hadamard(8)
    np.testing.assert_allclose(ks.mixed().size_curvature(), q.T @ full[:8, :8] @ q, rtol=1e-9, atol=tol)
    magnets = size * np.outer(ks.scales, ks.scales)
    np.testing.assert_allclose(ks.magnets().size_curvature(), magnets, rtol=1e-10, atol=1e-12 * np.abs(magnets).max())
    back = KnobSet.load(ks.save(tmp_path / "size.npz"), NAMES)
    np.testing.assert_array_equal(back.size_hessian, size)
    with pytest.raises(ValueError, match="size_hessian must have shape"):
        replace(knobs, size_hessian=size[:80, :80])
    with pytest.raises(ValueError, match="size_hessian must be finite"):
        replace(knobs, size_hessian=np.full((81, 81), np.nan))
