"""Command admission: whether an operator command the core allows can be carried out now.

A command is refused (:class:`~tuner.daemon.core.Refused`, with the sentence ``TUNER:MSG`` shows)
before the state changes: PVs not connected, nothing to restore or apply, an unfinished run pending,
a knob box that does not fit in the limits, limits beyond the IOC's own.  START and the RESUME of an
unfinished run are prepared here (knobs, initial setpoints, the rebuilt optimiser) for the action
that carries them out.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from tuner.algorithms import parse_stages
from tuner.daemon.core import Event, Refused, State
from tuner.daemon.faults import name_list
from tuner.daemon.journal import RunInfo
from tuner.daemon.knob_source import load_knob_file
from tuner.daemon.machine import Machine
from tuner.daemon.resume import replay
from tuner.daemon.run_plan import Prepared, knob_bound, make_optimizer, model_prior
from tuner.daemon.run_state import RunState
from tuner.daemon.safety import Limits
from tuner.daemon.settings import ALGORITHMS


def run_knobs(params: Mapping[str, Any], loaded: Any) -> Any:
    """The knob set a run uses: its own ``knob_file``, else the daemon's ``loaded`` one."""
    if not params["knob_file"]:
        return loaded
    return load_knob_file(params["knob_file"], loaded.corrector_names)


class Admission:
    """Checks commands against the machine, the limits and what the daemon holds."""

    def __init__(self, settings: Mapping[str, Any], machine: Machine, limits: Limits) -> None:
        self.settings = settings
        self.machine = machine
        self.limits = limits

    def check(self, event: Event, params: Mapping[str, Any], *, state: State, ready: bool, knobs: Any,
              recovered: RunInfo | None, last: RunState) -> Prepared | None:
        """Raise :class:`Refused` if ``event`` (allowed by the core) cannot be carried out now; a START or
        the RESUME of an unfinished run (``recovered``) returns what carrying it out needs."""
        name = event.name
        if event is Event.DISCARD:
            if recovered is None:
                raise Refused("DISCARD refused: there is no unfinished run to discard")
            return None
        if event is Event.ABORT:
            self._check_abort()
            return None
        if event not in (Event.START, Event.RESUME, Event.RESTORE, Event.APPLY_BEST):
            return None
        lost = self.machine.disconnected()
        if lost:
            again = "reconnect" if ready else "connect"
            searching = "; searching for them again" if self.machine.search_again() else ""
            raise Refused(f"{name} refused: waiting for {len(lost)} of {self.machine.n_pvs} PVs to {again}: "
                          f"{name_list(lost)}{searching}")
        if event is Event.RESTORE and recovered is None and last.initial is None:
            raise Refused("RESTORE refused: nothing to restore (no run since start-up, no unfinished run)")
        if event is Event.APPLY_BEST and last.best_setpoints is None and (
                recovered is None or recovered.best() is None):
            raise Refused("APPLY_BEST refused: no evaluated setting to apply")
        try:
            if event is Event.START:
                return self._prepare_start(params, knobs, recovered)
            if event is Event.RESUME and state is State.IDLE:
                return self._prepare_resume(knobs, recovered)
            if event is Event.RESUME:
                self.machine.check()
                self.machine.check_vbsm()
        except Refused:
            raise
        except Exception as exc:  # whatever stops the command is its reason, the state is unchanged
            raise Refused(f"{name} refused: {exc}") from exc
        return None

    def _check_abort(self) -> None:
        """Refuse ABORT while a setpoint its abort setting writes is disconnected: the write would fail
        and end the run in FAULT, where waiting for the IOC ends it as asked."""
        mode = self.settings["run"]["on_abort"]
        if mode == "keep":
            return
        lost = [name for name in self.machine.disconnected() if name in self.machine.setpoint_pvs]
        if lost:
            searching = "; searching for them again" if self.machine.search_again() else ""
            raise Refused(f"ABORT refused: waiting for {len(lost)} of {len(self.machine.setpoint_pvs)} setpoint PVs "
                          f"to reconnect to write the abort setting ({mode}): {name_list(lost)}{searching}")

    def _prepare_start(self, params: Mapping[str, Any], loaded: Any, recovered: RunInfo | None) -> Prepared:
        if recovered is not None:
            raise Refused(f"START refused: run {recovered.run_id} is unfinished (the daemon stopped mid-run); "
                          "RESTORE puts back its initial setpoints, RESUME continues it, DISCARD closes it")
        algorithm = params["algorithm"]
        if not isinstance(algorithm, str) or algorithm not in ALGORITHMS:
            raise Refused(f"START refused: the algorithm is {algorithm}, not one of {', '.join(ALGORITHMS)}")
        knobs = run_knobs(params, loaded).subset(params["n_knobs"])
        stages = parse_stages(params["chain"]) if algorithm == "CHAIN" else [algorithm]
        if ("BO" in stages and params.get("bo_prior") == "MODEL"
                and model_prior(knobs, self.settings["machine"]["vbsm_scale"]) is None):
            why = ("has no model Hessian of the beam size (a set built without a model, or by an older version)"
                   if knobs.size_curvature() is None else
                   f"has a model Hessian of the beam size that is not positive definite on its {knobs.count} knobs")
            raise Refused(f"START refused: BO:PRIOR is MODEL but the knob set {why}; set BO:PRIOR to NONE or load "
                          "knobs built from a model")
        self.machine.check()
        initial = self.machine.read_setpoints()
        self.limits.check(initial, "initial setting")
        self.check_drive_limits("START")
        bound = knob_bound(params)
        reach = np.abs(knobs.vectors) @ (bound * knobs.k15) / self.machine.scales
        scale, binding = self.limits.fit(initial, reach)
        note = ""
        if binding is not None:
            pv = self.machine.setpoint_pvs[binding]
            smallest = knobs.step_rule.step_fraction  # a box narrower than the paper's RCDS step is no box
            if scale * bound < smallest:
                raise Refused(f"START refused: the knob box does not fit in daemon.limits: {pv} is "
                              f"{initial[binding]:.6g}, too close to its limits [{self.limits.low[binding]:.6g}, "
                              f"{self.limits.high[binding]:.6g}] for even ±{smallest:.2f} k15 (±{bound:g} k15 asked)")
            note = (f"; knob box clipped to ±{scale * bound:.3g} k15 (of ±{bound:g}) so that {pv} stays within "
                    "its limits")
        seed = self.settings["run"]["seed"]  # daemon.run.seed; null: from the clock
        seed = time.time_ns() % 2**32 if seed is None else seed
        return Prepared({**params, "seed": seed, "box_scale": scale}, knobs, initial, note)

    def check_drive_limits(self, what: str) -> None:
        """Refuse a run whose ``daemon.limits`` reach beyond the IOC's own (DRVL/DRVH): it would clamp."""
        low, high = self.machine.drive_limits()
        outside = (self.limits.low < low) | (self.limits.high > high)  # False where the IOC sets none (NaN)
        if np.any(outside):
            i = int(np.flatnonzero(outside)[0])
            names = [n for n, bad in zip(self.machine.setpoint_pvs, outside, strict=True) if bad]
            raise Refused(f"{what} refused: daemon.limits lie outside the IOC's drive limits (DRVL/DRVH) of "
                          f"{len(names)} setpoint(s): {name_list(names)}; e.g. {names[0]} allows "
                          f"[{low[i]:.6g}, {high[i]:.6g}], daemon.limits [{self.limits.low[i]:.6g}, "
                          f"{self.limits.high[i]:.6g}]: narrow daemon.limits")

    def _prepare_resume(self, loaded: Any, run: RunInfo | None) -> Prepared:
        if run is None:
            raise Refused("RESUME refused: nothing is paused and no unfinished run was found at start-up")
        if list(run.start["pvs"]) != self.machine.setpoint_pvs:
            raise Refused(f"RESUME refused: run {run.run_id} archived other PVs than this daemon writes")
        params = dict(run.start["params"])
        knobs = run_knobs(params, loaded).subset(params["n_knobs"])
        if not np.allclose(knobs.k15, run.start["knobs"]["k15"], rtol=1e-9, atol=0.0):
            raise Refused(f"RESUME refused: the knobs loaded now are not those of run {run.run_id}")
        first = run.initial_measurement
        if first is None:
            raise Refused(f"RESUME refused: run {run.run_id} stopped before its initial measurement; RESTORE or "
                          "DISCARD it")
        noise = first["stderr"] if np.isfinite(first["stderr"]) else 0.0
        optimizer = make_optimizer(params, knobs.k15, noise, seed=params["seed"],
                                   step_fraction=knobs.step_rule.step_fraction,
                                   prior_hessian=model_prior(knobs, self.settings["machine"]["vbsm_scale"]))
        pending, told = replay(optimizer, run.evaluations)
        self.machine.check()
        self.check_drive_limits("RESUME")
        return Prepared(params, knobs, np.array(run.start["initial"], dtype=float), run=run, optimizer=optimizer,
                        pending=pending, told=told, first=first)
