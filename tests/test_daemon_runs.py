"""Runs through the daemon and the soft IOC: what BEST means, the beam-size guard, progress."""

from __future__ import annotations

import math

import pytest

from tuner.daemon.journal import list_runs

pytestmark = pytest.mark.timeout(300)


def test_best_counts_the_initial_measurement_on_the_pv_in_the_archive_and_in_runs_list(daemon_factory, op,
                                                                                       tmp_path):
    daemon_factory(rcds_max_evals=6)
    op.put("MEAS:SETTLE", 1.5)
    op.put("CMD", "START")
    op.wait(lambda: math.isfinite(op.get("INITIAL")), what="no initial measurement")
    initial, best, n_eval = op.get("INITIAL"), op.get("BEST"), op.get("NEVAL")
    assert n_eval == 0 and best == initial, "BEST before the first evaluation must be the initial beam size"
    op.wait(lambda: op.get("STATE", as_string=True) == "DONE", what="run did not finish")
    [run] = list_runs(tmp_path / "runs")
    sizes = [run.initial_beam_size] + [e["beam_size"] for e in run.evaluations]
    assert run.best()["beam_size"] == min(sizes) == run.end["best_beam_size"]
    assert op.get("BEST") == pytest.approx(min(sizes), abs=1e-9)


def test_percent_only_rises_while_ga_re_measurements_are_added(daemon_factory, op):
    import epics

    daemon_factory(ga_population=6, ga_generations=4, ga_resample=1, ga_bound=1.0)
    op.put("ALGO", "GA")
    seen = []
    pv = epics.PV("TUNER:PERCENT", callback=lambda value=None, **kw: seen.append(value))
    pv.wait_for_connection(10)
    plans = []
    nplan = epics.PV("TUNER:NPLAN", callback=lambda value=None, **kw: plans.append(value))
    nplan.wait_for_connection(10)
    op.put("CMD", "START")
    op.wait(lambda: op.get("STATE", as_string=True) == "DONE", what="GA run did not finish")
    op.wait(lambda: seen and seen[-1] == 100.0, timeout=30, what=f"PERCENT's monitor never showed 100: {seen[-3:]}")
    pv.disconnect()
    nplan.disconnect()
    assert max(plans) > 6 * 4, "the run asked no re-measurements: the check below would be void"
    run = [v for v in seen[seen.index(0.0):]] if 0.0 in seen else seen
    assert all(b >= a for a, b in zip(run, run[1:])), run
    assert run[-1] == pytest.approx(100.0)



def test_settings_above_the_beam_size_guard_are_told_lost_and_the_run_goes_back_to_its_best(daemon_factory, op,
                                                                                            tmp_path):
    # The run's seed comes from the clock: a guard of 1.1 and 6 x 2 settings at bound 8 make a setting
    # above it near certain, where 1.3 and 4 x 2 once had none.
    daemon_factory(ga_population=6, ga_generations=2, ga_resample=0, ga_bound=8.0, max_size_ratio=1.1)
    op.put("ALGO", "GA")
    op.put("CMD", "START")
    op.wait(lambda: op.get("STATE", as_string=True) == "DONE", timeout=240, what="GA run did not finish")
    [run] = list_runs(tmp_path / "runs")
    limit = 1.1 * run.initial_beam_size
    guarded = [e for e in run.evaluations if e["guarded"]]
    assert guarded, "no setting exceeded the guard: the check would be void"
    assert all(e["beam_size"] > limit and e["objectives"] == [math.inf, math.inf] for e in guarded)
    assert all(e["beam_size"] <= limit for e in run.evaluations if not e["guarded"])
    backs = [e for e in run.events if "above the guard" in e["message"]]
    assert len(backs) == len(guarded) and all("back to the best setting" in e["message"] for e in backs)
    assert run.best()["beam_size"] <= run.initial_beam_size and run.end["best_beam_size"] <= limit


def test_a_chain_started_by_pv_writes_runs_its_stages_in_order_and_shows_each(daemon_factory, op, tmp_path):
    import epics

    daemon_factory(n_knobs=2, rcds_max_evals=8)
    op.put("ALGO", "CHAIN")
    epics.caput("TUNER:CHAIN", "SCAN,RCDS", wait=True, timeout=5)
    stages = []
    pv = epics.PV("TUNER:STAGE", callback=lambda char_value=None, **kw: stages.append(char_value))
    pv.wait_for_connection(10)
    op.put("CMD", "START")
    op.wait(lambda: op.get("STATE", as_string=True) == "DONE", timeout=240, what="chain did not finish")
    op.wait(lambda: "RCDS" in stages, timeout=30, what=f"STAGE's monitor never showed RCDS: {stages}")
    pv.disconnect()
    [run] = list_runs(tmp_path / "runs")
    seen = [e["stage"] for e in run.evaluations]
    assert seen[0] == "SCAN" and seen[-1] == "RCDS" and seen == sorted(seen, key=["SCAN", "RCDS"].index)
    assert seen.count("RCDS") <= 8
    assert [s for i, s in enumerate(stages) if s and (i == 0 or s != stages[i - 1])][-2:] == ["SCAN", "RCDS"]
    assert run.best()["beam_size"] <= run.initial_beam_size


def test_a_bo_run_started_by_pv_writes_reaches_done_with_a_smaller_beam(daemon_factory, op, tmp_path):
    daemon_factory()
    op.put("ALGO", "BO")
    op.put("BO:MAXEVAL", 12)
    op.put("CMD", "START")
    op.wait(lambda: op.get("STATE", as_string=True) == "DONE", timeout=240, what="BO run did not finish")
    [run] = list_runs(tmp_path / "runs")
    assert run.start["algorithm"] == "BO" and run.start["params"]["bo_max_evals"] == 12
    assert [e["stage"] for e in run.evaluations] == ["BO"] * 12 == [op.get("STAGE", as_string=True)] * 12
    # the best setting is left applied and measured once more: smaller than the start, not just the best reading
    assert op.get("FINAL") < op.get("INITIAL") == pytest.approx(run.initial_beam_size)
    assert run.best()["beam_size"] < run.initial_beam_size
