"""End to end over Channel Access: soft IOC and daemon as separate processes, pyepics as operator.

The tests marked ``@SERVER`` run against both iocsim servers (caproto and EPICS base's IOC core);
the others against the caproto one.
"""

from __future__ import annotations

import re
import signal
import time

import numpy as np
import pytest

from iocsim.testing.ca import caget
from tests.fixtures.daemon import read_setpoints
from tests.fixtures.ioc import SERVERS
from tuner.daemon.journal import list_runs, load_run, unfinished_runs
from tuner.testing.daemon import FAST_RUN

pytestmark = pytest.mark.timeout(300)

#: Runs a test against the machine on each iocsim server; under ``--dist loadgroup`` (``make test``) the
#: epics cases share one xdist worker, so one epics IOC serves them all.
SERVER = pytest.mark.parametrize("ioc_server", [
    pytest.param(server, marks=[pytest.mark.xdist_group("epics-machine")] if server == "epics" else [])
    for server in SERVERS])


@pytest.fixture
def ca(machine_ioc):
    import epics

    def get(name, **kw):
        return caget(name, use_monitor=False, **kw)

    class Operator:
        def tuner(self, suffix, as_string=True):
            return get("TUNER:" + suffix, as_string=as_string)

        def put(self, suffix, value):
            epics.caput("TUNER:" + suffix, value, wait=True, timeout=5)  # completes once in effect

        def setpoints(self):
            return read_setpoints(machine_ioc.setpoints)

        def sim(self, suffix, value):
            epics.caput(machine_ioc.pv("SIM:" + suffix), value, wait=True, timeout=5)

        def wait_state(self, *states, timeout=120.0):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                state = self.tuner("STATE")
                if state in states:
                    return state
                time.sleep(0.1)
            raise AssertionError(f"state {self.tuner('STATE')} not in {states} after {timeout} s: {self.tuner('MSG')}")

        def wait_msg(self, words, timeout=10.0):
            deadline = time.monotonic() + timeout
            while words not in (message := self.tuner("MSG")):
                assert time.monotonic() < deadline, message
                time.sleep(0.05)
            return message

        def wait_evals(self, n, timeout=60.0):
            deadline = time.monotonic() + timeout
            while int(self.tuner("NEVAL", as_string=False)) < n:
                assert time.monotonic() < deadline, self.tuner("MSG")
                time.sleep(0.1)

    operator = Operator()
    yield operator
    operator.sim("CLEAR_FAULTS", "CLEAR")


# First in the file: the slowest test (model build) starts early on one worker.
def test_knobs_built_from_the_model_without_a_knob_file_then_cached(daemon_factory, ca, tmp_path):
    model = {"seed": 1000, "state": "uncorrected", "count": 8}
    daemon = daemon_factory(knob_file="", model=model, ready_timeout=240, rcds_max_evals=40)
    for text in (ca.tuner("MSG"), ca.tuner("KNOBSRC")):
        assert "no knob file configured" in text and "seed 1000, state uncorrected" in text and "built now" in text
    assert "building knobs from the model lattice seed 1000" in daemon.log.read_text()
    [cached] = (tmp_path / "runs" / "model-knobs").glob("model-s1000-uncorrected-*.npz")
    ca.put("CMD", "START")
    assert ca.wait_state("DONE") == "DONE"
    assert float(ca.tuner("BEST", as_string=False)) < 0.9 * float(ca.tuner("INITIAL", as_string=False))
    daemon.stop()
    mtime = cached.stat().st_mtime_ns
    daemon.start(timeout=60)
    assert "loaded from the cache" in ca.tuner("KNOBSRC") and str(cached) in ca.tuner("KNOBSRC")
    assert cached.stat().st_mtime_ns == mtime


#: The largest best and final beam size an RCDS run of 30 evaluations may end at [initial size].
RCDS_BOUND = 0.9


@SERVER
def test_rcds_run_reduces_beam_size_and_applies_best_then_restore_puts_back_the_start_exactly(daemon_factory, ca):
    daemon_factory()
    assert ca.tuner("STATE") == "IDLE"
    before = ca.setpoints()
    ca.put("CMD", "START")
    assert ca.wait_state("DONE") == "DONE"
    initial, best, final = (float(ca.tuner(k, as_string=False)) for k in ("INITIAL", "BEST", "FINAL"))
    # Ten such runs in a row on an idle host: best 0.49-0.53 and final 0.52-0.58 of the initial size (one
    # run under CI load once ended at 0.80); the bound leaves 0.1, over 8 times the runs' spread, above it.
    assert best < RCDS_BOUND * initial and final < RCDS_BOUND * initial
    history = ca.tuner("HIST:SIGY", as_string=False)
    assert len(history) == int(ca.tuner("NEVAL", as_string=False)) >= 10
    # 30 evaluations are fewer than one Powell pass over 4 knobs: the budget ends the run, exactly.
    assert int(ca.tuner("NEVAL", as_string=False)) == int(ca.tuner("NPLAN", as_string=False)) == 30
    assert float(ca.tuner("PERCENT", as_string=False)) == pytest.approx(100.0)
    run = load_run(ca.tuner("ARCHIVE"))
    assert run.state == "DONE" and len(run.evaluations) == len(history)
    assert run.start["params"]["seed"] == FAST_RUN["seed"]  # daemon.run.seed, not the clock
    assert np.allclose(ca.setpoints(), run.best()["setpoints"], atol=1e-6)  # best setting left applied
    assert not np.array_equal(ca.setpoints(), before)
    ca.put("CMD", "RESTORE")
    ca.wait_msg("restored")
    np.testing.assert_array_equal(ca.setpoints(), before)  # bit for bit
    np.testing.assert_array_equal(run.start["initial"], before)


def test_start_while_running_refused_and_pause_resume(daemon_factory, ca):
    daemon_factory(rcds_max_evals=200)
    ca.put("CMD", "START")
    ca.wait_evals(2)
    ca.put("CMD", "START")
    assert "refused" in ca.tuner("MSG") and ca.tuner("STATE") == "RUNNING"
    ca.put("CMD", "PAUSE")
    ca.wait_state("PAUSED")
    n = int(ca.tuner("NEVAL", as_string=False))
    time.sleep(1.0)
    assert int(ca.tuner("NEVAL", as_string=False)) == n  # holds while paused
    ca.put("CMD", "RESUME")
    ca.wait_evals(n + 2)
    ca.put("CMD", "ABORT")
    ca.wait_state("IDLE")


BAD_WRITES = [
    ("NKNOBS", 0, "outside"), ("NKNOBS", 500, "outside"), ("RCDS:STEP", -1.0, "outside"),
    ("MEAS:MINGOOD", 50, "more than MEAS:NREAD"), ("GA:POP", 2, "outside"), ("KNOBFILE", "/no/such.npz", "no such"),
]


def test_bad_parameter_writes_refused_with_message(daemon_factory, ca):
    daemon_factory()
    for suffix, value, words in BAD_WRITES:
        before = ca.tuner(suffix)
        ca.put(suffix, value)
        message = ca.tuner("MSG")
        assert words in message and f"TUNER:{suffix} refused" in message, (suffix, message)
        assert ca.tuner(suffix) == before and ca.tuner("STATE") == "IDLE"


def test_parameters_frozen_while_running(daemon_factory, ca):
    daemon_factory(rcds_max_evals=200)
    ca.put("CMD", "START")
    ca.wait_evals(1)
    ca.put("NKNOBS", 2)
    assert "frozen" in ca.tuner("MSG") and int(ca.tuner("NKNOBS", as_string=False)) == 4
    ca.put("CMD", "ABORT")
    ca.wait_state("IDLE")


@SERVER
def test_a_ga_run_started_then_aborted_puts_the_initial_setpoints_back_exactly(daemon_factory, ca):
    daemon_factory(ga_generations=20)
    ca.put("ALGO", "GA")
    before = ca.setpoints()
    ca.put("CMD", "START")
    ca.wait_evals(4)  # the first is the start point (in the initial population), the others are not
    assert not np.allclose(ca.setpoints(), before)
    ca.put("CMD", "ABORT")
    ca.wait_state("IDLE")
    np.testing.assert_array_equal(ca.setpoints(), before)  # bit for bit
    run = load_run(ca.tuner("ARCHIVE"))
    assert run.start["algorithm"] == "GA" and run.state == "ABORTED" and len(run.evaluations) >= 4


def test_apply_best_after_pause(daemon_factory, ca):
    daemon_factory(rcds_max_evals=200)
    ca.put("CMD", "START")
    ca.wait_evals(8)
    ca.put("CMD", "PAUSE")
    ca.wait_state("PAUSED")
    ca.put("CMD", "APPLY_BEST")
    ca.wait_msg("best setting applied", timeout=30.0)  # said once the moves are held by the IOC
    run = load_run(ca.tuner("ARCHIVE"))
    assert np.allclose(ca.setpoints(), run.best()["setpoints"], atol=1e-6)
    ca.put("CMD", "ABORT")
    ca.wait_state("IDLE")


@pytest.mark.parametrize("ioc_server, fault, words", [
    ("caproto", "BEAM_LOSS", "beam lost"), ("caproto", "VBSM_STALE", "stale"),
    pytest.param("epics", "BEAM_LOSS", "beam lost", marks=pytest.mark.xdist_group("epics-machine")),
])
def test_injected_fault_pauses_until_resumed(daemon_factory, ca, fault, words):
    daemon_factory(rcds_max_evals=200)
    ca.put("CMD", "START")
    ca.wait_evals(2)
    ca.sim(fault, "ON")
    ca.wait_state("PAUSED", timeout=20)
    assert words in ca.tuner("MSG")
    faults = int(ca.tuner("FAULTS", as_string=False))
    ca.put("CMD", "RESUME")  # the cause persists: refused with it, no new fault
    assert words in ca.wait_msg("RESUME refused")
    assert ca.tuner("STATE") == "PAUSED" and int(ca.tuner("FAULTS", as_string=False)) == faults
    ca.sim("CLEAR_FAULTS", "CLEAR")
    time.sleep(1.5)
    assert ca.tuner("STATE") == "PAUSED"  # no automatic resume
    n = int(ca.tuner("NEVAL", as_string=False))
    ca.put("CMD", "RESUME")
    ca.wait_evals(n + 1)
    ca.put("CMD", "ABORT")
    ca.wait_state("IDLE")


def test_ga_run_reduces_beam_size(daemon_factory, ca):
    daemon_factory(algorithm="GA")
    ca.put("ALGO", "GA")
    before = ca.setpoints()
    ca.put("CMD", "START")
    ca.wait_state("DONE", timeout=180)
    # BEST starts at the initial measurement and only falls, so the first check alone could not fail.
    assert float(ca.tuner("BEST", as_string=False)) < float(ca.tuner("INITIAL", as_string=False))
    run = load_run(ca.tuner("ARCHIVE"))
    # The GA moved the magnets.  The setting left applied is the lowest measured beam size, which under noise
    # may be a re-measurement of the start point (it is in the initial population), so it is compared with
    # the archive's best rather than with the start.
    assert sum(not np.allclose(e["setpoints"], before) for e in run.evaluations) >= 8 * 2
    assert np.allclose(ca.setpoints(), run.best()["setpoints"], atol=1e-6)
    assert int(ca.tuner("GA:GEN", as_string=False)) >= 2
    n_eval = int(ca.tuner("NEVAL", as_string=False))
    assert n_eval == int(ca.tuner("NPLAN", as_string=False)) >= 8 * 3  # re-measurements counted in the plan
    assert float(ca.tuner("PERCENT", as_string=False)) == pytest.approx(100.0)
    assert len(ca.tuner("GA:FRONT:SIGY", as_string=False)) == len(ca.tuner("GA:FRONT:ORBIT", as_string=False)) > 0


@SERVER
def test_sigkill_mid_run_then_restart_finds_run_and_restores(daemon_factory, ca, tmp_path):
    daemon = daemon_factory(rcds_max_evals=200)
    before = ca.setpoints()
    ca.put("CMD", "START")
    ca.wait_evals(4)
    daemon.kill()
    assert not np.allclose(ca.setpoints(), before)
    [run] = unfinished_runs(tmp_path / "runs")
    assert np.allclose(list(run.initial().values()), before)
    daemon.start()
    assert "unfinished run" in ca.tuner("MSG") and run.run_id in ca.tuner("MSG")
    ca.put("CMD", "START")
    assert run.run_id in ca.wait_msg("START refused") and ca.tuner("STATE") == "IDLE"
    ca.put("CMD", "RESTORE")
    deadline = time.monotonic() + 20
    while "restored" not in ca.tuner("MSG"):
        assert time.monotonic() < deadline, ca.tuner("MSG")
        time.sleep(0.1)
    np.testing.assert_array_equal(ca.setpoints(), before)  # bit for bit
    assert unfinished_runs(tmp_path / "runs") == []


def test_sigterm_mid_run_applies_the_abort_setting_and_exits_0(daemon_factory, ca, tmp_path):
    daemon = daemon_factory(rcds_max_evals=200)
    before = ca.setpoints()
    ca.put("CMD", "START")
    ca.wait_evals(4)
    daemon.proc.send_signal(signal.SIGTERM)
    assert daemon.proc.wait(30) == 0
    np.testing.assert_allclose(ca.setpoints(), before, rtol=0, atol=1e-9)
    [run] = list_runs(tmp_path / "runs")
    assert run.state == "ABORTED" and run.end["reason"] == "daemon stopped on SIGTERM"
    assert "SIGTERM received" in daemon.log.read_text() and "stopped on SIGTERM" in daemon.log.read_text()


def test_a_second_signal_exits_at_once_leaving_the_run_for_restore(daemon_factory, ca, tmp_path):
    # 0.25 urad per write: putting the kickers back takes tens of writes, time for the second signal.
    limits = {"kicker": {"low": -1000.0, "high": 1000.0, "max_step": 0.25},
              "skew": {"low": -0.05, "high": 0.05, "max_step": 0.005}}
    daemon = daemon_factory(daemon={"limits": limits}, rcds_max_evals=200)
    ca.put("CMD", "START")
    ca.wait_evals(2)
    daemon.proc.send_signal(signal.SIGINT)
    time.sleep(0.2)
    daemon.proc.send_signal(signal.SIGTERM)
    assert daemon.proc.wait(5) == 128 + signal.SIGTERM
    [run] = list_runs(tmp_path / "runs")
    assert run.state == "UNFINISHED"
    assert "second signal (SIGTERM)" in daemon.log.read_text()


#: IOC kills per run, spread over one evaluation: each costs an IOC restart (10-45 s on a loaded machine).
KILLS = {"caproto": 3, "epics": 1}


def _wait_next_evaluation(ca, timeout=30.0):
    """Wait for NEVAL to go up; return its new value and when it was seen [monotonic s]."""
    n = int(ca.tuner("NEVAL", as_string=False))
    deadline = time.monotonic() + timeout
    while (now := int(ca.tuner("NEVAL", as_string=False))) == n:
        assert time.monotonic() < deadline, ca.tuner("MSG")
        time.sleep(0.005)
    return now, time.monotonic()


def _heartbeat_counts(ca, period=0.2):
    first = int(ca.tuner("HEARTBEAT", as_string=False))
    time.sleep(4 * period)
    assert int(ca.tuner("HEARTBEAT", as_string=False)) > first, "the daemon's worker stopped beating"


def _while_the_ioc_is_away(ca, killed):
    """The run pauses naming the disconnect, RESUME is refused, the worker beats; return (seconds from
    the kill to PAUSED, the fault's MSG)."""
    ca.wait_state("PAUSED", timeout=15)
    paused = time.monotonic() - killed
    fault = ca.wait_msg("FAULT: RUNNING -> PAUSED (")  # MSG follows STATE
    assert "disconnect" in fault, fault
    ca.put("CMD", "RESUME")  # the IOC is not (all) back yet: refused, with the count of PVs missing
    refused = ca.wait_msg("PVs to reconnect")  # not a read of MSG cut short while it changes
    assert re.search(r"RESUME refused: waiting for \d+ of 86 PVs to reconnect", refused), refused
    _heartbeat_counts(ca)
    return paused, fault


@pytest.mark.timeout(600)
@SERVER
def test_the_ioc_killed_at_points_of_an_evaluation_pauses_the_run_which_resumes_after_its_restart(
        daemon_factory, machine_ioc, ca, ioc_server):
    import concurrent.futures

    kills = KILLS[ioc_server]
    budget = 6 + 3 * kills
    daemon_factory(rcds_max_evals=budget, daemon={"watch": {"vbsm_max_age": 3.0, "max_faults": kills}})
    before = ca.setpoints()
    ca.put("CMD", "START")
    ca.wait_evals(1)
    rng = np.random.default_rng(15)
    # one kill in each of `kills` equal slices of an evaluation, from just after the previous one was
    # archived (the next one's setpoint reads and writes come first, then the settle and the VBSM reads)
    fractions = (np.arange(kills) + rng.uniform(size=kills)) / kills
    with concurrent.futures.ThreadPoolExecutor(1) as pool:  # starts the IOC while the test checks the daemon
        for k, fraction in enumerate(fractions):
            _, t0 = _wait_next_evaluation(ca)
            n1, t1 = _wait_next_evaluation(ca)
            delay = fraction * (t1 - t0)
            time.sleep(max(0.0, delay - (time.monotonic() - t1)))
            machine_ioc.kill()
            killed = time.monotonic()
            restart = pool.submit(machine_ioc.start_again)
            try:
                paused, fault = _while_the_ioc_is_away(ca, killed)
            finally:
                machine_ioc.adopt(restart.result(timeout=120))
            ready = time.monotonic()
            _heartbeat_counts(ca)  # still beating once the IOC is back
            refusals = []
            while True:
                ca.put("CMD", "RESUME")
                deadline = time.monotonic() + 1.0
                while (state := ca.tuner("STATE")) == "PAUSED" and time.monotonic() < deadline:
                    time.sleep(0.05)
                if state != "PAUSED":
                    break
                refusals.append(ca.tuner("MSG"))
                assert "RESUME refused" in refusals[-1] and ("PVs to reconnect" in refusals[-1]
                                                             or "stale" in refusals[-1]), refusals[-1]
                assert time.monotonic() - ready < 90, refusals[-1]
                time.sleep(1.0)
            accepted = time.monotonic() - ready
            assert state == "RUNNING", ca.tuner("MSG")
            print(f"{ioc_server} kill {k + 1}: {delay * 1e3:.0f} ms into evaluation {n1 + 1} (period "
                  f"{(t1 - t0) * 1e3:.0f} ms); paused after {paused:.2f} s: {fault!r}; IOC ready "
                  f"{ready - killed:.1f} s after the kill; RESUME accepted {accepted:.1f} s after ready "
                  f"({len(refusals)} refused)")
            ca.wait_evals(int(ca.tuner("NEVAL", as_string=False)) + 1)
            assert int(ca.tuner("FAULTS", as_string=False)) == k + 1
    ca.wait_state("DONE", timeout=120)
    run = load_run(ca.tuner("ARCHIVE"))
    assert run.state == "DONE" and [e["index"] for e in run.evaluations] == list(range(1, budget + 1))
    ca.put("CMD", "RESTORE")
    ca.wait_msg("restored")
    np.testing.assert_array_equal(ca.setpoints(), before)
