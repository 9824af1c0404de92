"""The simulated misaligned ring: errors, machine state, and its physics.

:class:`SimulatedRing` owns a radiating pyAT lattice with the errors of one
seed and the corrections of one machine state, and answers for any setting
of the tuning correctors (the vertical correctors [rad], then the skew
quadrupoles, integrated strength [1/m], as ``ring.families`` selects them):
the closed orbit, BPM readings, the normal-mode vertical emittance and the
projected vertical beam size at the VBSM.  The lattice is generated or read
from a file (:mod:`ringmodel.design`).  It knows nothing of EPICS.
"""

from __future__ import annotations

import copy
import functools
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import at
import numpy as np

from ringconfig import check_keys, load_config

from .cache import cached
from .correctors import check_corrector_values
from .coupling_correction import correct_coupling_and_dispersion, coupling_parameters
from .envelope import Envelope, equilibrium, orbit_along, quantum_floor, radiating_elements
from .errors import BPMErrors, MachineErrors, apply_errors, error_parameters, perfect_bpms
from .design import design_fingerprint, design_parameters, design_ring
from .layout import RingLayout, role_names
from .orbit_correction import correct_orbit, orbit_parameters, pseudo_inverse, response_matrices
from .orbit_solver import OrbitSolver
from .surrogate import LinearSurrogate

STATES = ("ideal", "uncorrected", "corrected")

#: The subsections of ``ring``.
RING_SECTIONS: dict[str, Any] = {
    "lattice": {},
    "families": {},
    "errors": {},
    "orbit_correction": {},
    "coupling_correction": {},
    "surrogate": {},
}


@functools.lru_cache(maxsize=4)
def _design(design_json: str) -> tuple[at.Lattice, RingLayout, tuple[np.ndarray, np.ndarray], tuple[float, float]]:
    """Design lattice (4D), its layout, orbit response matrices and quantum floor, cached per process."""
    ring4, lay = design_ring(json.loads(design_json))
    bpm_all = np.concatenate([lay.bpms, lay.undulator_bpms])
    rmat = response_matrices(ring4, bpm_all, lay.hcors, lay.vkicks)
    return ring4, lay, rmat, quantum_floor(ring4)


def _ideal_model(ring_json: str) -> SimulatedRing:
    """The ideal ring of a ``ring`` section given as JSON (the coupling correction's model)."""
    return SimulatedRing(0, "ideal", config={"ring": json.loads(ring_json)})


class SimulatedRing:
    """A CESR-like ring with the magnet and BPM errors of ``seed`` in ``state``.

    Args:
        seed: error seed; the same seed gives the same ring on any machine.
        state: ``"uncorrected"`` (errors plus SVD orbit correction),
            ``"corrected"`` (then the Levenberg-Marquardt dispersion and
            coupling correction) or ``"ideal"`` (no errors).
        config: path, mapping or ``None`` (the packaged ``ringconfig/data/cesr.yaml``);
            only its ``ring`` section is used.
    """

    def __init__(self, seed: int, state: str = "uncorrected", config: str | Path | Mapping[str, Any] | None = None):
        if state not in STATES:
            raise ValueError(f"unknown state {state!r}; expected one of {list(STATES)}")
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        cfg = check_keys(load_config(config)["ring"], RING_SECTIONS, "ring")
        self.seed, self.state = int(seed), state
        design = design_parameters(cfg)
        self._params = {
            **design,
            "errors": error_parameters(cfg["errors"]),
            "orbit_correction": orbit_parameters(cfg["orbit_correction"]),
            "coupling_correction": coupling_parameters(cfg["coupling_correction"]),
            "surrogate": cfg["surrogate"] or {},
        }
        # quantum_floor [m rad]: the vertical emittance floor; beta_y_vbsm [m]: design beta_y at the VBSM
        self._design_json = json.dumps(design, sort_keys=True)
        design4, lay, (rx, ry), (self.quantum_floor, self.beta_y_vbsm) = _design(self._design_json)
        self.design = design4  #: the 4D design lattice (no errors, no radiation), shared and read-only
        self.layout = lay
        self.kicker_indices, self.skew_indices = lay.vkicks, lay.skews
        names = role_names(design4, lay)
        self.kicker_names, self.skew_names = names["kickers"], names["skews"]
        self.corrector_names = self.kicker_names + self.skew_names
        self.bpm_names, self.undulator_bpm_names = names["bpms"], names["undulator_bpms"]
        #: length of each skew quadrupole [m] (1 for thin ones): PolynomA[1] times it is the integrated strength
        self._skew_lengths = np.array([design4[i].Length or 1.0 for i in lay.skews], dtype=float)
        # A deep copy: enable_6d(copy=True) would share every element whose pass
        # method it leaves alone (correctors among them) with the cached design.
        self.lattice = copy.deepcopy(design4)
        self.lattice.enable_6d()
        self.radiating = radiating_elements(self.lattice)  #: the elements that radiate (for the equilibrium)
        self.solver = OrbitSolver(self.lattice)  #: the closed-orbit solver of :attr:`lattice`
        self._orbit0: np.ndarray | None = None
        self._env: Envelope | None = None
        self._orbits: np.ndarray | None = None
        resolution = float(self._params["errors"]["bpm_resolution_m"])
        if state == "ideal":
            self.errors = MachineErrors(perfect_bpms(len(lay.bpms), resolution),
                                        perfect_bpms(len(lay.undulator_bpms), resolution))
            return
        design_key = design_fingerprint(design)
        key = json.dumps({"design": design_key, "params": self._params, "seed": self.seed, "state": state},
                         sort_keys=True, default=str)
        lattice, self.errors, orbit0 = cached("machine_state", key, lambda: self._correct(rx, ry, design_key))
        # the same from the cache or just computed: a fresh solver on the lattice, no evaluation kept
        self.lattice, self._orbit0, self._env = lattice, orbit0, None
        self.solver = OrbitSolver(self.lattice)

    def _correct(self, rx: np.ndarray, ry: np.ndarray,
                 design_key: str) -> tuple[at.Lattice, MachineErrors, np.ndarray | None]:
        """Apply the errors and the corrections of :attr:`state` to :attr:`lattice`; return the lattice, the
        errors and the start orbit (what the model cache keeps of a machine state)."""
        params, lay = self._params, self.layout
        noise = np.random.default_rng(np.random.SeedSequence([self.seed, 7]))
        rx_inv = pseudo_inverse(rx, params["orbit_correction"]["svd_cut"])
        ry_inv = pseudo_inverse(ry, params["orbit_correction"]["svd_cut"])
        for scale in params["orbit_correction"]["error_ramp"]:
            self.errors = apply_errors(self.lattice, self.design, lay, self.seed, params["errors"], scale)
            self._orbit0 = correct_orbit(
                self.lattice, lambda o: self._read_all_xy(o, noise), lay.hcors, lay.vkicks, rx_inv, ry_inv,
                params["orbit_correction"]["iterations"], self._orbit0,
            )
        if self.state == "corrected":
            correct_coupling_and_dispersion(self, noise, params, design_key=design_key, model=_ideal_model)
        return self.lattice, self.errors, self._orbit0

    # -- corrector access ---------------------------------------------------
    def correctors(self) -> np.ndarray:
        """Current values of the tuning correctors: vertical kicks [rad], then integrated skew strengths [1/m]."""
        kicks = [self.lattice[i].KickAngle[1] for i in self.kicker_indices]
        skews = [self.lattice[i].PolynomA[1] * length for i, length in zip(self.skew_indices, self._skew_lengths)]
        return np.array(kicks + skews, dtype=float)

    def set_correctors(self, values: Any) -> None:
        """Set all tuning correctors (absolute values, vertical kicks [rad] then integrated skew strengths [1/m])."""
        v = check_corrector_values(values, len(self.corrector_names))
        nk = len(self.kicker_indices)
        for i, k in zip(self.kicker_indices, v[:nk]):
            self.lattice[i].KickAngle[1] = k
        for i, k, length in zip(self.skew_indices, v[nk:], self._skew_lengths):
            self.lattice[i].PolynomA[1] = k / length
        self.invalidate()

    # -- physics ------------------------------------------------------------
    def _evaluate(self) -> Envelope:
        if self._env is None:
            self.solve(self._orbit0)
        return self._env

    def solve(self, guess: np.ndarray | None, *, finish: float = 0.0,
              held: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Evaluate the ring at its present correctors and keep the result as its state.

        The Newton search starts from the start orbit ``guess`` (and may finish early below the step
        ``finish``, see :meth:`~ringmodel.orbit_solver.OrbitSolver.solve`); the diffusion rows ``held``
        are kept fixed (:func:`~ringmodel.envelope.equilibrium`).  Returns the transfer matrices from
        the start to every element entrance.
        """
        orbit0, orbits, mats = self.solver.solve(guess, finish=finish)
        self._env = equilibrium(self.lattice, self.radiating, orbits, mats, held)
        self._orbit0, self._orbits = orbit0, orbits
        return mats

    @property
    def start_orbit(self) -> np.ndarray | None:
        """The closed orbit at the lattice start found by the last evaluation (``None`` before any)."""
        return self._orbit0

    def invalidate(self) -> None:
        """Forget the last evaluation (after a change to :attr:`lattice` made from outside)."""
        self._env = None

    def envelope(self) -> Envelope:
        """The equilibrium envelope at the VBSM for the current correctors."""
        return self._evaluate()

    def closed_orbit(self) -> np.ndarray:
        """(n_elements + 1, 6) closed orbit at every element entrance [m, rad, 1, m]."""
        self._evaluate()
        assert self._orbits is not None
        return self._orbits

    def vertical_emittance(self) -> float:
        """Normal-mode vertical emittance plus the quantum floor [m rad]."""
        return float(self._evaluate().mode_emittances[1] + self.quantum_floor)

    def horizontal_emittance(self) -> float:
        """Normal-mode horizontal emittance [m rad]."""
        return float(self._evaluate().mode_emittances[0])

    def beam_size(self) -> float:
        """Projected vertical rms beam size at the VBSM source point [m].

        It includes the vertical mode, the tilt (horizontal mode seen
        vertically) and the vertical dispersion times the energy spread, all
        from the equilibrium beam matrix, plus the quantum floor times beta_y.
        """
        r66 = self._evaluate().r66
        return float(np.sqrt(max(r66[2, 2], 0.0) + self.quantum_floor * self.beta_y_vbsm))

    def _read_all_xy(self, orbit0: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        orbits = orbit_along(self.lattice, orbit0)
        xy = orbits[np.concatenate([self.layout.bpms, self.layout.undulator_bpms])][:, [0, 2]]
        both = BPMErrors(
            np.vstack([self.errors.bpms.offset, self.errors.undulator_bpms.offset]),
            np.vstack([self.errors.bpms.gain, self.errors.undulator_bpms.gain]),
            np.concatenate([self.errors.bpms.roll, self.errors.undulator_bpms.roll]),
            self.errors.bpms.resolution,
        )
        return both.read(xy, rng)

    def bpm_readings(self, rng: np.random.Generator | None = None, plane: str = "y") -> np.ndarray:
        """Readings of the ring BPMs [m] (noise drawn from ``rng`` if given)."""
        xy = self.closed_orbit()[self.layout.bpms][:, [0, 2]]
        return self.errors.bpms.read(xy, rng)[:, _plane(plane)]

    def undulator_bpm_readings(self, rng: np.random.Generator | None = None, plane: str = "y") -> np.ndarray:
        """Readings of the BPMs around the undulator [m]."""
        xy = self.closed_orbit()[self.layout.undulator_bpms][:, [0, 2]]
        return self.errors.undulator_bpms.read(xy, rng)[:, _plane(plane)]

    def surrogate(self, **kwargs: Any) -> LinearSurrogate:
        """A fast linear-response model linearised at the current correctors."""
        options = {**self._params["surrogate"], **kwargs}
        return LinearSurrogate(self, **options)

    def copy(self) -> SimulatedRing:
        """An independent copy (same errors, state and current correctors)."""
        return copy.deepcopy(self)


def _plane(plane: str) -> int:
    if plane not in ("x", "y"):
        raise ValueError(f"plane must be 'x' or 'y', got {plane!r}")
    return 0 if plane == "x" else 1
