"""The daemon's control PVs, described once: name, type, units, limits, enum states and a line for the docs.

The Channel Access server (:mod:`tuner.daemon.control`), the pvAccess server (:mod:`tuner.daemon.pva`),
the tables of ``docs/pvs.md`` (:mod:`tuner.daemon.pv_docs`) and the panels (:mod:`tuner.panels.screens`)
are all built from these lists.  To add a PV, add one entry to :data:`STATUS`, :func:`run_params` /
:data:`TEXT_PARAMETERS` (an operator-set run parameter) or :data:`PROGRESS_PVS`, then regenerate the
docs (``python -m tuner.daemon.pv_docs``) and the panels (``tuner panel --generate config``).

Units are in the PVs' own (operator) units; ``{vbsm}`` and ``{bpm}`` stand for the configured
``daemon.machine.vbsm_units`` and ``bpm_units``; ``{correctors}`` in a docs line for the number of
correctors the machine has.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from tuner.daemon.core import Command, State
from tuner.daemon.settings import ALGORITHMS, BO_PRIORS

#: Bytes of each text PV (a char waveform), the terminating NUL included.
TEXT_LENGTH = 1024
#: Elements of each waveform PV; a longer history keeps its latest values (``.NORD`` gives the length).
WAVEFORM_LENGTH = 4096

#: What a run updates every evaluation: posted at most every ``daemon.display_period`` s.
PROGRESS = frozenset({"NEVAL", "PERCENT", "BEST", "KNOBS", "HIST:N", "HIST:SIGY", "STAGE",
                      "GA:GEN", "GA:EPS", "GA:FRONT:SIGY", "GA:FRONT:ORBIT"})

#: The kinds of PV (docs/pvs.md, "Types").
ENUM, LONG, DOUBLE, STRING, TEXT, WAVEFORM = "enum", "long", "double", "string", "text", "waveform"


@dataclass(frozen=True)
class PV:
    """A control PV that is not a numeric run parameter.

    ``key`` names the setting a writable one starts from (``daemon.<key>`` or ``daemon.run.<key>``);
    ``initial`` is the value of a read-only one at start-up; ``label`` is its name on the panels.
    """

    suffix: str
    kind: str
    doc: str
    units: str = ""
    choices: tuple[str, ...] = ()
    writable: bool = False
    key: str = ""
    initial: Any = None
    limits_doc: str = ""
    label: str = ""
    precision: int = 3


@dataclass(frozen=True)
class Param:
    """One numeric run parameter PV: suffix, key in the run settings, type and allowed range."""

    suffix: str
    key: str
    kind: type
    low: float
    high: float
    units: str = ""
    length: int = 1
    label: str = ""
    doc: str = ""
    limits_doc: str = ""


def run_params(vbsm_units: str, bpm_units: str, n_bpms: int, n_correctors: float) -> tuple[Param, ...]:
    """The numeric run parameter PVs, in panel order (``n_correctors``: the ring's tuning correctors, the most
    knobs a set can hold; ``math.inf`` where the ring is not known, as for the panels' layout)."""
    return (
        Param("NKNOBS", "n_knobs", int, 1, n_correctors, label="Number of knobs",
              limits_doc="and at most the knobs loaded",
              doc="knobs tuned (the first N, largest eigenvalue first)"),
        Param("RCDS:STEP", "rcds_step", float, 0.01, 10.0, label="RCDS step factor",
              doc="RCDS initial step and SCAN step, as a multiple of the paper's 2/7 of each knob's 15 pm amplitude k15"),
        Param("RCDS:RANGE", "rcds_range", float, 0.1, 50.0, label="RCDS range factor",
              doc="bounds of RCDS, BO, SCAN and CHAIN runs: each knob within ± this times its k15"),
        Param("RCDS:MAXEVAL", "rcds_max_evals", int, 5, 100000, label="RCDS evaluation budget",
              doc="RCDS evaluation budget (of an RCDS run or chain stage); the run stops after exactly this many "
                  "evaluations at most"),
        Param("GA:POP", "ga_population", int, 4, 500, label="GA population",
              doc="SPEA2 population (offspring per generation)"),
        Param("GA:NGEN", "ga_generations", int, 1, 1000, label="GA generations",
              doc="generations, the initial one included"),
        Param("GA:RESAMPLE", "ga_resample", int, 0, 1000, label="GA resampling period",
              doc="generations between re-measurements of an archive member (0: never)"),
        Param("GA:BOUND", "ga_bound", float, 0.1, 50.0, label="GA bound factor",
              doc="GA bounds: each knob within ± this times its k15. The GA's first generation is spread over the "
                  "whole box, so its beam sizes grow with the square of the bound: on the simulated ring "
                  "(`bench/ga_defaults.py`) the largest single evaluation was 2.6-3.0 × the initial beam size at "
                  "1.0 and 11 × at 5.0, while the final beam size was alike (0.60-0.70 × at 1.0, 0.58-0.61 × at "
                  "5.0)"),
        Param("BO:MAXEVAL", "bo_max_evals", int, 5, 100000, label="BO evaluation budget",
              doc="BO evaluation budget (of a BO run or chain stage); BO's other options are `algorithms.bo`"),
        Param("MEAS:NREAD", "n_readings", int, 1, 100, label="Readings per measurement", limits_doc="≥ MEAS:MINGOOD",
              doc="VBSM readings per measurement"),
        Param("MEAS:WINDOW", "window", float, 0.0, 1.0e4, vbsm_units, label="Averaging window",
              doc="a measurement is the mean of the readings within this window above the set's lowest"),
        Param("MEAS:MINGOOD", "min_good", int, 1, 100, label="Fewest good readings", limits_doc="≤ MEAS:NREAD",
              doc="fewest readings inside the window; fewer: a fresh set is taken (at most `measure.max_retries`)"),
        Param("MEAS:SETTLE", "settle_time", float, 0.0, 60.0, "s", label="Settle time",
              doc="wait after a magnet write before reading the VBSM"),
        Param("ORBIT:TARGET", "orbit_target", float, -100.0, 100.0, bpm_units, n_bpms,
              label=f"Orbit target ({n_bpms} BPMs)",
              doc="target vertical orbit at the undulator BPMs (the GA's second objective is the squared distance "
                  "from it)"),
    )


#: Commands, the algorithm and the daemon's status, in the order of docs/pvs.md.
STATUS: tuple[PV, ...] = (
    PV("CMD", ENUM, "an operator command; refused (put fails, MSG says why) when the state does not allow it, and "
       "completed once it has taken effect, see below", choices=tuple(c.name for c in Command), writable=True,
       initial="START"),
    PV("ALGO", ENUM, "algorithm of the next run (default `daemon.run.algorithm`): RCDS, the GA (SPEA2 on beam size "
       "and orbit), BO (trust-region Bayesian optimisation), SCAN (the paper's one-pass knob scan), or CHAIN (the "
       "stages in `TUNER:CHAIN`, each from the best setting of the one before); see docs/algorithms.md",
       choices=ALGORITHMS, writable=True, key="algorithm", label="Algorithm"),
    PV("STATE", ENUM, "the daemon's state", choices=tuple(s.name for s in State), initial="IDLE", label="State"),
    PV("MSG", TEXT, "the last event or error in words (accepted command, refusal and its reason, fault, run result)",
       initial="starting", limits_doc=f"{TEXT_LENGTH - 1} characters", label="Message"),
    PV("HEARTBEAT", LONG, "counts up every `daemon.heartbeat_period` s (1 s) while the daemon's worker is alive (if "
       "the worker ends, STATE goes to FAULT and the daemon exits 1)", initial=0, label="Heartbeat"),
    PV("KNOBSRC", TEXT, "where the knobs come from: the knob file, or the model lattice (seed, state) and the cache "
       "file", initial="", label="Knobs in use"),
    PV("FAULTS", LONG, "faults (pauses caused by the machine) in the current run; the one after "
       "`daemon.watch.max_faults` ends it in FAULT", initial=0, label="Faults this run"),
)

#: The text and enum run parameters; KNOBFILE is shown first on the panel, BO:PRIOR and CHAIN after BO:MAXEVAL.
TEXT_PARAMETERS: tuple[PV, ...] = (
    PV("KNOBFILE", TEXT, "knob file of the next run; empty = the knobs built (or cached) from the model at start-up",
       writable=True, key="knob_file", limits_doc="an existing knob-set file for the machine's {correctors} correctors",
       label="Knob file (empty: model knobs)"),
    PV("CHAIN", TEXT, "stages of a CHAIN run, in order; each starts from the best setting of the one before; an "
       "unknown stage is refused", writable=True, key="chain", limits_doc="stages RCDS, SCAN, BO separated by commas",
       label="Chain stages (ALGO CHAIN)"),
    PV("BO:PRIOR", ENUM, "prior mean of BO runs and BO chain stages (default `daemon.run.bo_prior`): MODEL, the "
       "bowl of the knob set's model Hessian of the squared beam size (docs/algorithms.md), or NONE; START "
       "refuses MODEL for a knob set without one (positive definite)", choices=BO_PRIORS, writable=True, key="bo_prior",
       label="BO prior"),
)

#: The readbacks of a run, in the order of docs/pvs.md.
PROGRESS_PVS: tuple[PV, ...] = (
    PV("RUNID", STRING, "id of the current or last run (`YYYYMMDD-HHMMSS-ALGO`), also the archive file's name",
       initial="", label="Run id"),
    PV("ARCHIVE", TEXT, "path of the run's archive file", initial="", label="Run archive"),
    PV("NEVAL", LONG, "evaluations done in this run", initial=0, label="Evaluations done"),
    PV("NPLAN", LONG, "evaluations planned: the RCDS or BO budget (never exceeded); for GA population × generations "
       "plus the re-measurements asked so far (it grows when a generation asks for them); for SCAN its largest count "
       "(`algorithms.scan.max_points` per knob and side; it usually stops sooner); for CHAIN the sum over its stages",
       initial=0, label="Evaluations planned"),
    PV("STAGE", STRING, "the algorithm running now: a chain's current stage (e.g. SCAN, then RCDS), else the run's "
       "algorithm; each archived evaluation records its stage", initial="", label="Stage"),
    PV("PERCENT", DOUBLE, "share of the run done; it only rises. RCDS: 100 × NEVAL / NPLAN (below 100 at DONE only if "
       "RCDS converged before its budget); GA: the share of generations done, the current one counted by its "
       "evaluations told (re-measurements raise NPLAN, not the share)", units="%", initial=0.0),
    PV("ELAPSED", DOUBLE, "time spent RUNNING in this run (pauses not counted)", units="s", initial=0.0,
       label="Elapsed (running)"),
    PV("INITIAL", DOUBLE, "beam size measured at START, before any knob moved (NaN before the first run)",
       units="{vbsm}", initial=float("nan"), label="Initial beam size"),
    PV("BEST", DOUBLE, "the run's best: the lowest beam size measured so far, **the initial measurement included** "
       "(the initial setting is one the run may leave the machine at), so it equals INITIAL until an evaluation does "
       "better; NaN only before the initial measurement. The same definition gives the end record's "
       "`best_beam_size`, APPLY_BEST's setting and `tuner runs list/show`", units="{vbsm}", initial=float("nan"),
       label="Best beam size"),
    PV("FINAL", DOUBLE, "beam size measured after the run's final setting was applied (DONE)", units="{vbsm}",
       initial=float("nan"), label="Final beam size"),
    PV("KNOBS", WAVEFORM, "knob amplitudes of the last evaluation (one per knob, units of the knob file)",
       units="knob", precision=4),
    PV("HIST:N", WAVEFORM, f"evaluation numbers 1..NEVAL (the x axis of the history plot); past {WAVEFORM_LENGTH} "
       f"evaluations, the latest {WAVEFORM_LENGTH}", precision=4),
    PV("HIST:SIGY", WAVEFORM, f"beam size of every evaluation (the latest {WAVEFORM_LENGTH}, as HIST:N)",
       units="{vbsm}", precision=4),
    PV("GA:GEN", LONG, "GA generations completed", initial=0, label="GA generation"),
    PV("GA:EPS", DOUBLE, "multiplicative epsilon indicator of the previous front against the new one: 1 means the "
       "front stopped moving (0 until two fronts exist)", initial=0.0, label="GA epsilon indicator"),
    PV("GA:FRONT:SIGY", WAVEFORM, "beam size of each member of the current non-dominated front", units="{vbsm}",
       precision=4),
    PV("GA:FRONT:ORBIT", WAVEFORM, "orbit objective of the same members (same order)", units="{bpm}^2", precision=4),
)

#: The pvAccess-only tables: PV suffix -> ((column, the waveform it holds), ...), and the docs line.
TABLES: dict[str, tuple[tuple[tuple[str, str], ...], str]] = {
    "HIST:TABLE": ((("evaluation", "HIST:N"), ("beam_size", "HIST:SIGY")),
                   "HIST:N and HIST:SIGY as one table, a row per evaluation"),
    "GA:FRONT:TABLE": ((("beam_size", "GA:FRONT:SIGY"), ("orbit_objective", "GA:FRONT:ORBIT")),
                       "GA:FRONT:SIGY and GA:FRONT:ORBIT as one table, a row per front member"),
}


def egu(units: str, machine: Mapping[str, Any]) -> str:
    """``units`` with ``{vbsm}`` and ``{bpm}`` replaced by the configured ones."""
    return units.format(vbsm=machine["vbsm_units"], bpm=machine["bpm_units"])


def machine_params(machine: Mapping[str, Any]) -> tuple[Param, ...]:
    """:func:`run_params` for the ``daemon.machine`` settings."""
    counts = (machine["kicker_count"], machine["skew_count"])  # null in the packaged file: the ring's
    return run_params(machine["vbsm_units"], machine["bpm_units"], len(machine["undulator_bpms"]),
                      math.inf if None in counts else sum(counts))


def parameters(machine: Mapping[str, Any]) -> tuple[PV | Param, ...]:
    """Every run parameter in panel order: the knob file, the numeric ones with BO's prior and the chain after
    BO's budget."""
    numeric = machine_params(machine)
    cut = next(i for i, p in enumerate(numeric) if p.suffix == "BO:MAXEVAL") + 1
    knobfile, chain, bo_prior = TEXT_PARAMETERS
    return (knobfile, *numeric[:cut], bo_prior, chain, *numeric[cut:])


def waveforms(vbsm_units: str, bpm_units: str) -> tuple[tuple[str, str], ...]:
    """The waveform PVs (suffix, EGU)."""
    machine = {"vbsm_units": vbsm_units, "bpm_units": bpm_units}
    return tuple((pv.suffix, egu(pv.units, machine)) for pv in PROGRESS_PVS if pv.kind == WAVEFORM)


def label(suffix: str, machine: Mapping[str, Any] | None = None) -> str:
    """The panel label of the PV ``suffix`` (for ``machine``, default the packaged ``daemon.machine``);
    KeyError for a PV the schema does not have or does not label."""
    from tuner.daemon.settings import defaults

    entries = (*STATUS, *parameters(machine or defaults()["machine"]), *PROGRESS_PVS)
    return {e.suffix: e.label for e in entries if e.label}[suffix]
