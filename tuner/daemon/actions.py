"""The actions the core's transitions ask for (begin, resume, end, abort, restore, discard, apply best)
and the run's evaluation step, carried out on the machine with the run's archive written as they go.

A fault during an evaluation discards it and pauses the run (the same point is measured again on
RESUME); a setting beyond the beam-size guard is told to the algorithm as lost and the magnets go back
to the best setting.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from tuner.algorithms import LOST
from tuner.daemon.core import Core, Event
from tuner.daemon.faults import Interrupted, MachineFault
from tuner.daemon.journal import RunInfo
from tuner.daemon.machine import Machine
from tuner.daemon.probe import Probe
from tuner.daemon.run_archive import RunArchive, close_unfinished
from tuner.daemon.run_plan import Prepared, evaluation_budget, make_optimizer, model_prior, planned_evaluations
from tuner.daemon.run_state import RunState
from tuner.daemon.safety import UnsafeMove

log = logging.getLogger("tuner.daemon")


def _fault_text(exc: Exception) -> str:
    return str(exc) if isinstance(exc, (MachineFault, UnsafeMove)) else f"{type(exc).__name__}: {exc}"


class RunActions:
    """Carries out the current run and the actions on the last or an unfinished one.

    Args:
        settings: the checked ``daemon`` settings.
        machine, probe, archive, core: the worker's parts.
        publish: thread-safe PV update function of the control server.
        feed: gives the core an event the run raises (FINISHED, FAULT, ABORTED).
    """

    def __init__(self, settings: Mapping[str, Any], machine: Machine, probe: Probe, archive: RunArchive, core: Core,
                 publish: Callable[..., None], feed: Callable[[Event, str], None]) -> None:
        self.settings = settings
        self.machine = machine
        self.probe = probe
        self.archive = archive
        self.core = core
        self.publish = publish
        self.feed = feed
        self.run = RunState({**settings["run"], **settings["measure"], "knob_file": ""})
        self.recovered: RunInfo | None = None  # the unfinished run found at start-up
        self.stop_reason: str | None = None  # why the daemon is stopping, once asked to
        self.last_run_id = ""
        self.units = settings["machine"]["vbsm_units"]

    def say(self, text: str) -> None:
        self.publish(MSG=text)

    # -- a run's start and end ------------------------------------------------
    def begin(self, plan: Prepared) -> None:
        params, knobs, initial = plan.params, plan.knobs, plan.initial
        run = self.run = RunState(params, knobs, initial, budget=evaluation_budget(params),
                                  n_plan=planned_evaluations(params))
        journal = self.archive.create(params["algorithm"], {
            "algorithm": params["algorithm"], "params": params, "pvs": self.machine.setpoint_pvs,
            "initial": initial, "knobs": {"count": knobs.count, "k15": knobs.k15, "source": params["knob_file"]},
        })
        self.last_run_id = journal.run_id
        self.publish(RUNID=journal.run_id[:39], ARCHIVE=str(journal.path), NPLAN=run.n_plan,
                     NEVAL=0, PERCENT=0.0, INITIAL=float("nan"), BEST=float("nan"), FINAL=float("nan"),
                     **{"HIST:N": np.zeros(0), "HIST:SIGY": np.zeros(0), "GA:FRONT:SIGY": np.zeros(0),
                        "GA:FRONT:ORBIT": np.zeros(0), "GA:GEN": 0, "GA:EPS": 0.0, "KNOBS": np.zeros(knobs.count)})
        first = self.probe.measure(params, interruptible=False)
        self.archive.record("initial", beam_size=first["beam_size"], stderr=first["stderr"], orbit=first["orbit"])
        run.record_best(first["beam_size"], initial, np.zeros(knobs.count))
        self.publish(INITIAL=first["beam_size"], BEST=run.best_size)  # the initial setting counts as best
        noise = first["stderr"] if np.isfinite(first["stderr"]) else 0.0
        run.optimizer = make_optimizer(params, knobs.k15, noise, seed=params["seed"],
                                       step_fraction=knobs.step_rule.step_fraction,
                                       prior_hessian=model_prior(knobs, self.settings["machine"]["vbsm_scale"]))
        self.publish(STAGE=run.kind.stage(run))
        self.say(f"run {journal.run_id} started: {params['algorithm']} on {knobs.count} knobs, "
                 f"initial beam size {first['beam_size']:.3f} {self.units}{plan.note}")

    def resume(self, plan: Prepared) -> None:
        """Continue an unfinished run: its optimiser rebuilt and told the archive again (no magnet moved)."""
        info = plan.run
        run = self.run = RunState(plan.params, plan.knobs, plan.initial, optimizer=plan.optimizer,
                                  pending=plan.pending, told=plan.told, budget=evaluation_budget(plan.params),
                                  n_plan=planned_evaluations(plan.params))
        run.record_best(plan.first["beam_size"], plan.initial, np.zeros(plan.knobs.count))
        for record in info.evaluations:
            if not record.get("guarded"):  # a setting beyond the beam-size guard is never the best
                run.record_best(record["beam_size"], record["setpoints"], record["knobs"])
            run.history.append(record["beam_size"])
        run.n_eval = len(info.evaluations)
        resumed_plan = run.kind.resumed_plan(run)
        run.n_plan = run.n_plan if resumed_plan is None else resumed_plan
        self.archive.reopen(info.path)
        self.archive.record("event", message=f"resumed after a restart: {run.n_eval} archived evaluations told "
                                             "again to the rebuilt optimiser")
        self.recovered = None
        self.last_run_id = info.run_id
        self.publish(RUNID=info.run_id[:39], ARCHIVE=str(info.path), NPLAN=run.n_plan, INITIAL=plan.first["beam_size"],
                     FINAL=float("nan"), NEVAL=run.n_eval, PERCENT=run.kind.percent(run), STAGE=run.kind.stage(run),
                     BEST=run.best_size, **{"HIST:N": np.arange(1, run.n_eval + 1), "HIST:SIGY": np.array(run.history)})
        self.say(f"run {info.run_id} resumed: {run.n_eval} archived evaluations replayed without moving a "
                 "magnet; continuing from the point it would have asked next")

    def end(self) -> None:
        run = self.run
        if self.settings["run"]["on_finish"] == "best" and run.best_setpoints is not None:
            self.probe.move(run.best_setpoints)
        final = self.probe.measure(run.params, interruptible=False)
        self.publish(FINAL=final["beam_size"])
        self.close_run("DONE", final=final, setting=self.settings["run"]["on_finish"])
        self.say(f"run {self.last_run_id} done after {run.n_eval} evaluations: beam size {run.initial_size:.3f} -> "
                 f"{final['beam_size']:.3f} {self.units}")

    def abort(self) -> None:
        mode = self.settings["run"]["on_abort"]
        if mode == "restore":
            self.probe.move(self.run.initial)
        elif mode == "best" and self.run.best_setpoints is not None:
            self.probe.move(self.run.best_setpoints)
        reason = f"daemon stopped on {self.stop_reason}" if self.stop_reason else "operator ABORT"
        self.close_run("ABORTED", setting=mode, reason=reason)
        self.feed(Event.ABORTED, f"aborted ({reason}); setting: {mode}")

    def close_run(self, state: str, **fields: Any) -> None:
        """Write the end record and close the archive; a failed stop leaves the run unfinished for RESTORE."""
        if not self.archive.is_open:
            return
        if state == "FAULT" and self.stop_reason is not None:
            text = (f"the daemon stopped on {self.stop_reason} before the abort setting was applied; the run is "
                    "left unfinished for RESTORE")
            self.archive.close(lambda journal: journal.append("event", message=text))
            return
        run = self.run
        self.archive.close(lambda journal: journal.append(
            "end", state=state, evaluations=run.n_eval, initial_beam_size=run.initial_size,
            best_beam_size=run.best_size, best_setpoints=run.best_setpoints,
            elapsed=round(self.core.elapsed(), 3), **fields))

    # -- the operator's actions on a setting ------------------------------------
    def restore(self) -> None:
        if self.recovered is None:
            self.probe.move(self.run.initial)
            self.archive.event(message="initial setpoints restored")
            self.say(f"initial setpoints of run {self.last_run_id} restored")
            return
        info = self.recovered
        initial = info.initial()
        if list(initial) != self.machine.setpoint_pvs:
            raise ValueError(f"run {info.run_id} archived other PVs than this daemon writes; not restoring")
        self.probe.move(np.array(list(initial.values())))
        close_unfinished(info.path, "RESTORED", "initial setpoints restored after the daemon restarted")
        self.recovered = None
        self.say(f"initial setpoints of unfinished run {info.run_id} restored")

    def discard(self) -> None:
        info = self.recovered
        close_unfinished(info.path, "DISCARDED",
                         "discarded by the operator after the daemon restarted; the magnets were left as they were")
        self.recovered = None
        self.say(f"unfinished run {info.run_id} discarded: its archive is closed as DISCARDED and the magnets are "
                 "left as they are; START is accepted again")

    def apply_best(self) -> None:
        run = self.run
        if run.best_setpoints is None:
            best = self.recovered.best()
            self.probe.move(np.array(best["setpoints"]))
            self.say(f"best setting applied: unfinished run {self.recovered.run_id}, measured "
                     f"{best['beam_size']:.3f} {self.units}")
            return
        self.probe.move(run.best_setpoints)
        self.archive.event(message="best setting applied", beam_size=run.best_size)
        self.say(f"best setting applied: run {self.last_run_id}, measured {run.best_size:.3f} {self.units}")

    # -- evaluations -----------------------------------------------------------
    def evaluate_next(self) -> None:
        """Measure the next point the optimiser asks for, tell it, archive and publish it."""
        run, opt = self.run, self.run.optimizer
        if run.pending is None:
            if opt.done or run.n_eval >= run.budget:
                self.feed(Event.FINISHED, self._finish_reason())
                return
            run.pending, run.told = np.atleast_2d(opt.ask()), []
            n_plan = run.kind.replanned(run, len(run.pending))
            if n_plan is not None and n_plan != run.n_plan:
                run.n_plan = n_plan
                self.publish(NPLAN=n_plan)
        x = run.pending[len(run.told)]
        target = run.initial + run.knobs.corrector_change(x) / self.machine.scales
        try:
            self.machine.check()
            self.probe.move(target)
            result = self.probe.measure(run.params)
        except Interrupted:
            return
        except Exception as exc:  # any I/O trouble pauses the run; the point is measured again on RESUME
            self.feed(Event.FAULT, _fault_text(exc))
            return
        objectives = run.kind.objectives(result)
        stage = run.kind.stage(run)  # of this point: telling it may start a chain's next stage
        limit = self.settings["run"]["max_size_ratio"] * run.initial_size
        guarded = result["beam_size"] > limit
        if guarded:  # told as lost: the algorithm must not come back, and the run goes on from the best
            objectives = [LOST] * len(objectives)
        run.told.append(objectives)
        run.n_eval += 1
        if not guarded:
            run.record_best(result["beam_size"], target, x)
        if len(run.told) == len(run.pending):
            told, run.pending = run.told, None
            opt.tell(np.array(told))
        summary = opt.summary()
        self.archive.record("eval", index=run.n_eval, knobs=x, setpoints=target, objectives=objectives,
                            summary=summary, guarded=guarded, stage=stage, **result)
        run.history.append(result["beam_size"])
        self.publish(NEVAL=run.n_eval, PERCENT=run.kind.percent(run), BEST=run.best_size, KNOBS=x,
                     STAGE=run.kind.stage(run), **{"HIST:N": np.arange(1, len(run.history) + 1),
                                                   "HIST:SIGY": np.array(run.history)}, **run.kind.progress(summary))
        if guarded:
            text = (f"evaluation {run.n_eval}: beam size {result['beam_size']:.3f} {self.units} is above the guard "
                    f"({self.settings['run']['max_size_ratio']:g} x initial = {limit:.3f} {self.units}); told to "
                    f"{run.params['algorithm']} as lost, back to the best setting")
            self.say(text)
            self.archive.event(message=text)
            try:
                self.probe.move(run.best_setpoints)
            except Exception as exc:  # as for the evaluation's own moves: a pause, not a dead worker
                self.feed(Event.FAULT, _fault_text(exc))

    def _finish_reason(self) -> str:
        run = self.run
        if run.optimizer.done:
            return f"{run.params['algorithm']} finished after {run.n_eval} of {run.n_plan} planned evaluations"
        return f"evaluation budget of {run.n_eval} reached"

