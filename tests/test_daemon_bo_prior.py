"""TUNER:BO:PRIOR through the daemon and the soft IOC: served, frozen during a run, reaching BO, refused without
a model Hessian of the beam size."""

from __future__ import annotations

import numpy as np
import pytest

from tuner.daemon.journal import list_runs

pytestmark = pytest.mark.timeout(300)


def test_bo_prior_is_served_and_frozen_while_a_run_is_active(daemon_factory, op):
    import epics

    daemon_factory(rcds_max_evals=200)
    pv = epics.PV("TUNER:BO:PRIOR")
    assert pv.wait_for_connection(10) and pv.get_ctrlvars()["enum_strs"] == ("NONE", "MODEL")
    assert op.get("BO:PRIOR", as_string=True) == "MODEL"  # the default, daemon.run.bo_prior
    op.put("BO:PRIOR", "NONE")
    assert op.get("BO:PRIOR", as_string=True) == "NONE" and "BO prior set to NONE" in op.get("MSG", as_string=True)
    op.put("CMD", "START")
    op.wait(lambda: int(op.get("NEVAL")) >= 1, what="the RCDS run did not start")
    op.put("BO:PRIOR", "MODEL")
    assert "refused" in op.get("MSG", as_string=True) and op.get("BO:PRIOR", as_string=True) == "NONE"
    op.put("CMD", "ABORT")
    op.wait(lambda: op.get("STATE", as_string=True) == "IDLE", what="the run did not abort")
    pv.disconnect()


def test_a_bo_run_with_the_model_prior_reaches_done_and_restores_exactly(daemon_factory, op, tmp_path):
    daemon_factory()
    before = op.setpoints()
    op.put("ALGO", "BO")
    op.put("BO:MAXEVAL", 10)
    op.put("CMD", "START")
    op.wait(lambda: op.get("STATE", as_string=True) == "DONE", timeout=240, what="BO run did not finish")
    [run] = list_runs(tmp_path / "runs")
    assert run.start["params"]["bo_prior"] == "MODEL"
    # the archived BO summaries carry the fitted bowl once there are observations to fit it to
    priors = [e["summary"].get("prior") for e in run.evaluations]
    assert priors[0] is None and priors[-1] is not None and np.isfinite(priors[-1]["scale"])
    assert run.best()["beam_size"] <= run.initial_beam_size
    op.put("CMD", "RESTORE")
    op.wait(lambda: "restored" in op.get("MSG", as_string=True), what="RESTORE")
    np.testing.assert_array_equal(op.setpoints(), before)
    np.testing.assert_array_equal(run.start["initial"], before)


def test_model_prior_is_refused_at_start_for_knobs_without_curvatures(daemon_factory, op, tmp_path):
    from tuner.knobs import KnobSet

    names = [f"VKICK{n:02d}" for n in range(1, 58)] + [f"SKQ{n:02d}" for n in range(1, 25)]
    bare = KnobSet.identity(names, np.array([1e-5] * 57 + [1e-4] * 24), units=["rad"] * 57 + ["1/m"] * 24)
    daemon_factory(knob_file=bare.save(tmp_path / "bare.npz"))
    before = op.setpoints()
    op.put("ALGO", "CHAIN")
    op.put("CHAIN", "SCAN,BO")
    op.put("CMD", "START")
    op.wait(lambda: "BO:PRIOR is MODEL" in op.get("MSG", as_string=True), timeout=30, what="START was not refused")
    assert "START refused" in op.get("MSG", as_string=True) and op.get("STATE", as_string=True) == "IDLE"
    assert list_runs(tmp_path / "runs") == []
    np.testing.assert_array_equal(op.setpoints(), before)


def test_the_model_prior_is_the_beam_size_hessian_in_the_runs_units_and_reaches_bo(raw_knob_file):
    from dataclasses import replace

    from tuner.daemon.run_plan import make_optimizer, model_prior
    from tuner.knobs import KnobSet

    knobs = KnobSet.load(raw_knob_file).subset(4)
    prior = model_prior(knobs, 1e-6)  # beam size in um: m^2 -> um^2
    np.testing.assert_allclose(prior, knobs.size_curvature() * 1e12, rtol=1e-12)
    params = {"algorithm": "BO", "rcds_range": 2.0, "rcds_step": 1.0, "bo_max_evals": 20, "bo_prior": "MODEL"}
    bo = make_optimizer(params, knobs.k15, 0.1, seed=1, step_fraction=2 / 7, prior_hessian=prior)
    span = 4.0 * knobs.k15  # the box is +-rcds_range k15; BO holds the Hessian in its unit box
    np.testing.assert_allclose(bo._hessian, span[:, None] * prior * span[None, :], rtol=1e-12)
    assert make_optimizer({**params, "bo_prior": "NONE"}, knobs.k15, 0.1, seed=1, step_fraction=2 / 7,
                          prior_hessian=prior)._hessian is None
    assert model_prior(replace(knobs, size_hessian=None), 1e-6) is None
    assert model_prior(replace(knobs, size_hessian=-knobs.size_hessian), 1e-6) is None  # not positive definite
