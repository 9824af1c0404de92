"""Benchmark: time to build the knobs from a model ring (prints JSON, writes bench/results/knobs.json).

Times the ring construction, the surrogate (linear response) build, the
Gauss-Newton Hessian with its eigendecomposition, and a save/load round trip,
for a few seeds: wall seconds, and under ``cpu_s`` the process's CPU seconds, which a
shared machine's load changes much less.  With ``--full-fd`` it also computes the full corrector x corrector
central finite-difference Hessian of the first seed's full ring (about 6600
evaluations, minutes) and compares it with Gauss-Newton.
Run: ``.venv/bin/python bench/knobs.py [--seeds 1 2] [--state corrected] [--full-fd]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

for _key in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_key, "1")

import numpy as np
from report import emit  # bench/report.py (scripts run from bench/)

from ringmodel.ring import SimulatedRing
from tuner.knobs import KnobSet, build_knobs, eigen_knobs, knob_settings
from tuner.knobs.hessian import (
    finite_difference_hessian,
    full_finite_difference_hessian,
    gauss_newton_hessian,
)
from tuner.knobs.optics import corrector_phases, count_crests
from tuner.knobs.plots import knob_wave


def _clocks() -> tuple[float, float]:
    """Wall and this process's CPU time [s]."""
    return time.perf_counter(), time.process_time()


def measure(seed: int, state: str) -> dict:
    """Timings [s] and a few facts for one model ring."""
    marks = [_clocks()]
    ring = SimulatedRing(seed=seed, state=state)
    marks.append(_clocks())
    surrogate = ring.surrogate()
    marks.append(_clocks())
    settings = knob_settings()
    names = tuple(surrogate.corrector_names)
    ks = eigen_knobs(gauss_newton_hessian(surrogate), names, settings,
                     phases=corrector_phases(ring))
    marks.append(_clocks())
    full = build_knobs(ring)  # the library entry point, surrogate included
    marks.append(_clocks())
    with tempfile.TemporaryDirectory() as tmp:
        path = ks.save(Path(tmp) / "k.npz")
        KnobSet.load(path, names)
    marks.append(_clocks())
    steps = ("ring_construction_s", "surrogate_s", "hessian_eig_phases_s", "build_knobs_s", "save_load_s")
    wall = {k: b[0] - a[0] for k, a, b in zip(steps, marks, marks[1:])}
    cpu = {k: b[1] - a[1] for k, a, b in zip(steps, marks, marks[1:])}  # this process's CPU: steadier under load
    # the stiff knobs are reproducible; deep in the sloppy tail near-degenerate vectors may rotate
    np.testing.assert_allclose(full.vectors[:, :8], ks.vectors[:, :8], atol=1e-4 * np.abs(ks.vectors[:, :8]).max())
    turns, strength = knob_wave(ks, 0)
    positive = ks.spectrum[ks.spectrum > 0]
    kick = np.array([u == "rad" for u in ks.corrector_units])
    diag = np.diag(ks.hessian)
    return {
        "seed": seed,
        "state": state,
        **wall,
        "cpu_s": cpu,
        "decades": float(np.log10(positive[0] / positive[-1])),
        "null_eigenvalues": int(ks.spectrum.size - positive.size),
        "knob1_crests": count_crests(turns, strength),
        "eigenvalues_first8_pm": (ks.eigenvalues[:8] * 1e12).tolist(),
        "kicker_share_first8_pct": (100 * (ks.scaled_vectors()[kick, :8] ** 2).sum(axis=0)).tolist(),
        "skew_to_kick_scale_for_equal_mean_curvature": float(np.sqrt(diag[kick].mean() / diag[~kick].mean())),
        "mean_hessian_diagonal": {"kicker_m_rad_per_rad2": float(diag[kick].mean()),
                                  "skew_m_rad_per_inv_m2": float(diag[~kick].mean())},
        "skew_scale_scan": scale_scan(ks),
        "rule_15pm_full_ring_first8": rule_check(ring, ks, 8),
        "fd_projected_first5": projected_check(ring, ks, 5),
    }


def scale_scan(ks: KnobSet) -> dict:
    """Kicker share of knobs 1-8 [%] and knob-1 crests for a few skew scales, from the same Hessian."""
    out = {}
    for scale in (1e-5, 3e-5, 6e-5, 1e-4):
        settings = knob_settings({"knobs": {"families": {"skew": {"scale": scale}}}})
        other = eigen_knobs(ks.hessian, ks.corrector_names, settings, phases=ks.phases)
        kick = np.array([u == "rad" for u in other.corrector_units])
        share = 100 * (other.scaled_vectors()[kick, :8] ** 2).sum(axis=0)
        crests = count_crests(*knob_wave(other, 0))
        out[f"{scale:g}"] = {"kicker_share_first8_pct": share.tolist(), "knob1_crests": crests}
    return out


def rule_check(ring: SimulatedRing, ks: KnobSet, n: int) -> list[float]:
    """Quadratic emittance change at +-k15 along each of the first n knobs, over 15 pm (full ring)."""
    origin = ring.correctors()
    e0 = ring.vertical_emittance()
    ratios = []
    for j in range(n):
        dx = ks.k15[j] * ks.vectors[:, j]
        ring.set_correctors(origin + dx)
        ep = ring.vertical_emittance()
        ring.set_correctors(origin - dx)
        ratios.append((0.5 * (ep + ring.vertical_emittance()) - e0) / ks.step_rule.emittance_increase)
    ring.set_correctors(origin)
    return ratios


def projected_check(ring: SimulatedRing, ks: KnobSet, n: int) -> dict:
    """Full-ring FD curvature matrix along the first n knobs (steps k15) against diag(eigenvalues)."""
    out = {}
    for fraction in (1.0, 0.1):
        a = fraction * ks.k15[:n]
        fd = finite_difference_hessian(ring, ks.vectors[:, :n] * a) / np.outer(a, a)
        gn = np.diag(ks.eigenvalues[:n])
        values, vectors = np.linalg.eigh(fd)
        out[f"step_{fraction:g}_k15"] = {
            "frobenius_rel": float(np.linalg.norm(fd - gn) / np.linalg.norm(gn)),
            "eigenvalue_ratio_fd_over_gn": (values[::-1] / ks.eigenvalues[:n]).tolist(),
            "leading_eigenvector_overlap": float(abs(vectors[0, -1])),
        }
    return out


def full_fd_check(seed: int, state: str) -> dict:
    """Time the full finite-difference Hessian and compare it with Gauss-Newton in the scaled space."""
    ring = SimulatedRing(seed=seed, state=state)
    settings = knob_settings()
    names = tuple(ring.corrector_names)
    gn_knobs = build_knobs(ring)
    t0 = time.perf_counter()
    fd = full_finite_difference_hessian(ring, settings.fd_steps(names))
    elapsed = time.perf_counter() - t0
    fd_knobs = eigen_knobs(fd, names, settings)
    scaled = np.outer(gn_knobs.scales, gn_knobs.scales)
    overlaps = np.abs(np.sum(gn_knobs.scaled_vectors()[:, :8] * fd_knobs.scaled_vectors()[:, :8], axis=0))
    return {
        "seed": seed,
        "state": state,
        "evaluations": 1 + len(names) * (len(names) + 1),
        "full_fd_s": elapsed,
        "frobenius_rel_scaled": float(np.linalg.norm((fd - gn_knobs.hessian) * scaled)
                                      / np.linalg.norm(gn_knobs.hessian * scaled)),
        "eigenvalue_ratio_fd_over_gn_first8": (fd_knobs.eigenvalues[:8] / gn_knobs.eigenvalues[:8]).tolist(),
        "eigenvector_overlap_first8": overlaps.tolist(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--state", default="uncorrected", choices=["uncorrected", "corrected"])
    parser.add_argument("--full-fd", action="store_true", help="also time the full finite-difference Hessian")
    args = parser.parse_args()
    runs = [measure(seed, args.state) for seed in args.seeds]
    result = {
        "benchmark": "knobs",
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                    "omp_threads": os.environ.get("OMP_NUM_THREADS")},
        "runs": runs,
        "build_knobs_s_max": max(r["build_knobs_s"] for r in runs),
    }
    if args.full_fd:
        result["full_fd"] = full_fd_check(args.seeds[0], args.state)
    emit(result, "knobs")


if __name__ == "__main__":
    main()
