"""The daemon's worker in this process, against the session's soft IOC over loopback.

No control server: the test queues commands as the control server would and reads
what the worker publishes.  Faults the IOC cannot make on demand (a Channel Access
exception, an optimiser or archive failure) are injected at the pyepics channel or
the optimiser; everything else is the real machine.
"""

from __future__ import annotations

import os
import queue
import signal
import threading
import time
from pathlib import Path

import epics
import numpy as np
import pytest

from iocsim.testing.ca import caget
from iocsim.testing.ioc import start_ioc, stop_ioc_process
from iocsim.testing.ports import wait_until_bindable
from tests.fixtures.daemon import SETPOINTS, machine_pvs, reset_setpoints
from tests.fixtures.ioc import spare_config
from tuner.daemon.core import Command, State
from tuner.daemon.devices import corrector_names
from tuner.daemon.faults import MachineFault
from tuner.daemon.journal import Journal, list_runs, load_run
from tuner.daemon.machine import Machine
from tuner.daemon.put_batch import PutBatch
from tuner.daemon.runner import Runner
from tuner.daemon.settings import daemon_settings
from tuner.testing.daemon import daemon_config

pytestmark = pytest.mark.timeout(180)


class Worker:
    """A :class:`Runner` serving in a thread, with what it published kept by PV suffix."""

    def __init__(self, settings: dict, data_dir: Path, knob_file: Path) -> None:
        from tuner.knobs import KnobSet

        self.settings = settings
        self.values: dict = {"STATE": State.IDLE}
        self.messages: list[str] = []
        self._lock = threading.Lock()
        self.commands: queue.Queue = queue.Queue()
        self.machine = Machine(settings["machine"], settings["watch"], threading.Event())
        names = corrector_names(settings["machine"])
        self.runner = Runner(settings, self.machine, lambda: (KnobSet.load(knob_file, names), "raw knobs"),
                             self.publish, self.commands, data_dir)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.runner.serve, args=(self.stop,), daemon=True)
        self.thread.start()

    def publish(self, **values) -> None:
        with self._lock:
            self.values.update(values)
            if "MSG" in values:
                self.messages.append(values["MSG"])

    def __getitem__(self, suffix: str):
        with self._lock:
            return self.values.get(suffix)

    def command(self, name: str, **params) -> None:
        command = Command[name]
        run = {**self.settings["run"], **self.settings["measure"], "knob_file": "", **params}
        if command in (Command.PAUSE, Command.ABORT):
            self.machine.interrupt.set()
        self.commands.put((command, run))

    def wait(self, condition, what: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            assert time.monotonic() < deadline, f"no {what} within {timeout} s; MSG: {self['MSG']}"
            assert self.thread.is_alive(), f"the worker died; MSG: {self['MSG']}"
            time.sleep(0.02)

    def wait_state(self, state: State, timeout: float = 60.0) -> None:
        self.wait(lambda: self["STATE"] == state, f"state {state.name}", timeout)

    def wait_message(self, words: str, timeout: float = 60.0) -> str:
        self.wait(lambda: words in str(self["MSG"]), repr(words), timeout)
        return self["MSG"]

    def wait_evals(self, n: int, timeout: float = 60.0) -> None:
        self.wait(lambda: (self["NEVAL"] or 0) >= n, f"{n} evaluations", timeout)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(15)


def setpoints() -> np.ndarray:
    return np.array([caget(n, use_monitor=False) for n in SETPOINTS], dtype=float)


@pytest.fixture
def worker(soft_ioc, ca_ports, tmp_path, raw_knob_file, ioc_initial_setpoints):
    """Start workers (``worker(**daemon_section_overrides)``) on one data directory; all stopped afterwards."""
    reset_setpoints(ioc_initial_setpoints)
    started: list[Worker] = []

    def start(wait_ready: bool = True, **overrides) -> Worker:
        config = daemon_config(tmp_path / "daemon.yaml", tmp_path / "runs", raw_knob_file)
        settings = daemon_settings(str(config))
        overrides = {"watch": {"vbsm_max_age": 3.0}, **overrides}  # robust on a loaded machine
        for key, value in overrides.items():
            settings[key] = {**settings[key], **value} if isinstance(value, dict) else value
        started.append(Worker(settings, tmp_path / "runs", raw_knob_file))
        if wait_ready:
            started[-1].wait_message("ready", timeout=30)
        return started[-1]

    yield start
    for w in started:
        w.close()
    epics.caput("CESR:SIM:CLEAR_FAULTS", "CLEAR", wait=True, timeout=5)


def _raise(exc):
    def get(*args, **kwargs):
        raise exc

    return get


# -- item 2: whatever a pass raises becomes a fault, and the worker lives ------------------
def _fail_setpoint_reads(w, monkeypatch):
    def get_complete(*args, **kwargs):
        raise epics.ca.ChannelAccessGetFailure("Get failed; status code: 192", chid=0, status=192)

    monkeypatch.setattr(epics.ca, "get_complete", get_complete)  # as during a virtual-circuit disconnect
    return "cannot read the setpoints: disconnected from the IOC mid-call (ChannelAccessGetFailure"


def _bpm_raises_severity(w, monkeypatch):
    exc = epics.ca.CASeverityException("ca_pend_event", "virtual circuit disconnect")
    monkeypatch.setattr(w.machine._pvs["CESR:UND:BPM:2:Y"], "get", _raise(exc))
    return "CASeverityException"


def _bpm_reads_nan(w, monkeypatch):
    monkeypatch.setattr(w.machine._pvs["CESR:UND:BPM:2:Y"], "get", lambda *a, **k: float("nan"))
    return "BPM reading is not finite: CESR:UND:BPM:2:Y"


def _puts_cut_by_a_disconnect(w, monkeypatch):
    def put(batch, values, timeout):
        batch.status = [192] * len(batch.chids)  # libca completes a put its circuit lost with ECA_DISCONN
        return True

    monkeypatch.setattr(PutBatch, "put", put)
    return "81 setpoint write(s) lost: disconnected from the IOC before they completed"


@pytest.mark.parametrize("breaker", [_fail_setpoint_reads, _bpm_raises_severity, _bpm_reads_nan,
                                     _puts_cut_by_a_disconnect])
def test_a_failing_read_or_write_pauses_the_run_and_abort_restores(worker, breaker):
    w = worker(run={"rcds_max_evals": 200})
    before = setpoints()
    w.command("START")
    w.wait_evals(2)
    with pytest.MonkeyPatch.context() as monkeypatch:
        words = breaker(w, monkeypatch)
        w.wait_state(State.PAUSED)
        assert words in w["MSG"] and w["FAULTS"] == 1
    w.command("ABORT")
    w.wait_state(State.IDLE)
    w.wait_message("aborted")
    assert w.thread.is_alive()
    np.testing.assert_allclose(setpoints(), before, rtol=0, atol=1e-9)


def _break_tell(w):
    def tell(values):
        raise RuntimeError("tell exploded")

    w.runner.actions.run.optimizer.tell = tell
    return "tell exploded"


def _break_archive(w):
    os.close(w.runner.archive.journal._fd)  # the next append fails as on a full or lost disk
    return "OSError"


@pytest.mark.parametrize("breaker", [_break_tell, _break_archive])
def test_an_internal_failure_ends_the_run_in_fault_and_restore_still_works(worker, breaker):
    w = worker(run={"rcds_max_evals": 200})
    before = setpoints()
    w.command("START")
    w.wait_evals(2)
    words = breaker(w)
    w.wait_state(State.FAULT)
    assert words in w["MSG"]
    beats = w["HEARTBEAT"]
    w.wait(lambda: w["HEARTBEAT"] > beats, "heartbeat")
    w.command("ABORT")
    assert "ABORT refused: no run is active" in w.wait_message("ABORT refused")
    w.command("RESTORE")
    w.wait_message("initial setpoints of run")
    assert w["STATE"] == State.IDLE
    np.testing.assert_allclose(setpoints(), before, rtol=0, atol=1e-9)
    # An archive that could not take its end record gets it at the next command (the disk has room again).
    assert load_run(w["ARCHIVE"]).state == "FAULT"


def test_start_with_an_algorithm_out_of_the_enum_is_refused(worker, tmp_path):
    w = worker()
    w.command("START", algorithm=np.uint16(5))
    assert "START refused: the algorithm is 5" in w.wait_message("START refused")
    assert w["STATE"] == State.IDLE and w.thread.is_alive() and list_runs(tmp_path / "runs") == []


# -- item 4: the knob box is clipped to the limits at START, or START is refused -------------
def _kicker_limits(initial: np.ndarray, margin: float) -> dict:
    """Kicker limits leaving ``margin`` [urad] of room beyond the largest initial kicker setting."""
    edge = float(np.max(np.abs(initial[:57]))) + margin
    return {"kicker": {"low": -edge, "high": edge, "max_step": 50.0}, "skew": {"low": -0.05, "high": 0.05,
                                                                          "max_step": 0.005}}


def test_a_knob_box_wider_than_the_limits_is_clipped_at_start(worker, ioc_initial_setpoints):
    # The raw knobs 1-4 are VKICK01-04 with k15 = 20 urad: a GA bound of 5 gives a box of +-100 urad, the
    # limits leave 30-odd urad, so without clipping most of the random initial population lies outside them.
    limits = _kicker_limits(ioc_initial_setpoints, 30.0)
    w = worker(limits=limits)
    w.command("START", algorithm="GA", ga_generations=1, ga_bound=5.0)
    assert "knob box clipped to ±" in w.wait_message("started")
    w.wait_state(State.DONE, timeout=60)
    run = load_run(w["ARCHIVE"])
    assert w["FAULTS"] == 0 and run.state == "DONE" and len(run.evaluations) == 8
    high = limits["kicker"]["high"]
    spread = np.array([e["setpoints"][:4] for e in run.evaluations]) - ioc_initial_setpoints[:4]
    assert np.all(np.abs(np.array([e["setpoints"] for e in run.evaluations])[:, :57]) <= high)
    assert np.max(np.abs(spread)) > 10.0  # the clipped box is still used, not collapsed


def test_start_is_refused_when_the_knob_box_cannot_fit_the_limits(worker, ioc_initial_setpoints, tmp_path):
    w = worker(limits=_kicker_limits(ioc_initial_setpoints, 1.0))
    w.command("START", n_knobs=57)  # every kicker a knob: the one nearest its limit has 1 urad of room
    message = w.wait_message("START refused")
    worst = SETPOINTS[int(np.argmax(np.abs(ioc_initial_setpoints[:57])))]
    assert "does not fit in daemon.limits" in message and f"{worst} is" in message
    assert w["STATE"] == State.IDLE and list_runs(tmp_path / "runs") == []


# -- item 5: RESUME checks the fault's cause first -------------------------------------------
def test_resume_is_refused_while_pvs_are_disconnected_and_searches_them_afresh(worker):
    w = worker(run={"rcds_max_evals": 200})
    w.command("START")
    w.wait_evals(2)
    bpm = w.machine._pvs["CESR:UND:BPM:3:Y"]
    bpm.connected = False  # as pyepics marks a channel whose server went away (and libca has not found again)
    w.wait_state(State.PAUSED)
    assert "CESR:UND:BPM:3:Y" in w["MSG"] and "disconnected" in w["MSG"]
    w.command("RESUME")
    assert ("waiting for 1 of 86 PVs to reconnect: CESR:UND:BPM:3:Y; searching for them again"
            in w.wait_message("RESUME refused"))
    assert w["STATE"] == State.PAUSED and w["FAULTS"] == 1
    # the refusal made the channel anew: it connects to the IOC, which is there, and RESUME is accepted
    w.wait(lambda: w.machine._pvs["CESR:UND:BPM:3:Y"].connected, "the BPM channel made anew")
    n = w["NEVAL"]
    w.command("RESUME")
    w.wait_evals(n + 1)
    assert w["FAULTS"] == 1
    magnet = w.machine._pvs["CESR:VKICK:10:SP"]
    magnet.connected = False  # ABORT waits for the setpoints its abort setting writes, the run stays
    w.wait_state(State.PAUSED)
    w.command("ABORT")
    message = w.wait_message("ABORT refused")
    assert "waiting for 1 of 81 setpoint PVs to reconnect" in message and "CESR:VKICK:10:SP" in message
    assert message.endswith("searching for them again") and w["STATE"] == State.PAUSED
    # that refusal made the setpoint's channel anew (the old one is cleared): ABORT once it connects
    w.wait(lambda: w.machine._pvs["CESR:VKICK:10:SP"] is not magnet and w.machine._pvs["CESR:VKICK:10:SP"].connected,
           "the setpoint channel made anew")
    w.command("ABORT")
    w.wait_state(State.IDLE)


# -- item 6: an unfinished run blocks START until RESTORE, DISCARD or RESUME ------------------
def _crash_mid_run(worker, watch: dict | None = None, **run):
    """A worker that stopped mid-run without closing its archive, as after SIGKILL; returns its archive."""
    w = worker(run={"rcds_max_evals": 30, **run}, **({"watch": watch} if watch else {}))
    w.command("START", **run)
    w.wait_evals(5)
    w.close()
    [unfinished] = [r for r in list_runs(Path(w["ARCHIVE"]).parent) if not r.finished]
    return unfinished


def test_an_unfinished_run_refuses_start_until_discarded(worker):
    crashed = _crash_mid_run(worker)
    after_crash = setpoints()
    w = worker(run={"rcds_max_evals": 30})
    assert "unfinished run" in w["MSG"] and "DISCARD" in w["MSG"]
    w.command("START")
    assert crashed.run_id in w.wait_message("START refused")
    assert w["STATE"] == State.IDLE
    w.command("DISCARD")
    w.wait_message("discarded")
    assert load_run(crashed.path).state == "DISCARDED"
    np.testing.assert_allclose(setpoints(), after_crash, rtol=0, atol=1e-9)  # magnets left as they were
    w.command("DISCARD")
    assert "no unfinished run" in w.wait_message("DISCARD refused")
    w.command("START")
    w.wait_message("started")
    # after the run: RESTORE names the run by its id, as in every other state
    w.command("ABORT")
    w.wait_state(State.IDLE)
    w.command("RESTORE")
    assert w.wait_message("initial setpoints of run").endswith(f"run {w['RUNID']} restored")


def test_resume_after_a_crash_replays_the_archive_and_finishes_the_run(worker):
    crashed = _crash_mid_run(worker)
    n_done = len(crashed.evaluations)
    w = worker(run={"rcds_max_evals": 30})
    w.command("RESUME")
    assert f"{n_done} archived evaluations replayed" in w.wait_message("resumed")
    w.wait_state(State.DONE, timeout=60)
    run = load_run(crashed.path)
    assert run.state == "DONE" and w["NEVAL"] == 30 and len(run.evaluations) == 30
    assert [e["index"] for e in run.evaluations] == list(range(1, 31))
    assert list_runs(crashed.path.parent) == [run]  # one archive: the same run, continued


@pytest.mark.timeout(400)
def test_a_resumed_run_whose_final_measurement_fails_is_closed_as_a_fault(worker, monkeypatch):
    calm = {"vbsm_max_age": 30.0}  # no pause for a loaded machine's late readings on the way
    crashed = _crash_mid_run(worker, watch=calm, rcds_max_evals=10)
    w = worker(run={"rcds_max_evals": 10}, watch=calm)
    measure = w.runner.probe.measure

    def final_fails(params, interruptible: bool = True):
        if not interruptible:  # the final measurement (the resumed run makes no initial one)
            raise MachineFault("VBSM CESR:VBSM:SIGY is stale: no new reading for 3 s")
        return measure(params, interruptible)

    append = Journal.append

    def slow_end(journal, kind, **fields):  # a slow disk: FAULT must not be shown before the end record
        if kind == "end":
            time.sleep(1.0)
        append(journal, kind, **fields)

    monkeypatch.setattr(w.runner.probe, "measure", final_fails)
    monkeypatch.setattr(Journal, "append", slow_end)
    w.command("RESUME")
    w.wait_state(State.FAULT, timeout=300)
    assert "END_RUN failed" in w["MSG"]
    run = load_run(crashed.path)
    assert run.state == "FAULT" and len(run.evaluations) == w["NEVAL"]  # closed, nothing lost


def test_restore_and_apply_best_with_nothing_to_do_are_refused(worker):
    w = worker()
    w.command("RESTORE")
    assert "nothing to restore" in w.wait_message("RESTORE refused")
    w.command("APPLY_BEST")
    assert "no evaluated setting" in w.wait_message("APPLY_BEST refused")
    w.command("RESUME")
    assert "no unfinished run" in w.wait_message("RESUME refused")
    assert w["STATE"] == State.IDLE


# -- item 13: a daemon started before its machine waits for it -------------------------------
def test_a_worker_started_before_its_ioc_waits_then_becomes_ready(worker, ioc_ports, tmp_path):
    prefix = "LATE:"  # served by no other IOC of the suite
    w = worker(wait_ready=False, machine={**machine_pvs(prefix), "connect_timeout": 1.0})
    assert "waiting for 86 of 86 PVs to connect" in w.wait_message("waiting for")
    w.command("START")
    assert "waiting for 86 of 86 PVs to connect" in w.wait_message("START refused")
    time.sleep(1.5)  # longer than the connect timeout: no start-up fault
    assert w["STATE"] == State.IDLE
    late = start_ioc(port=ioc_ports["spare"], config=spare_config(prefix), tmp_dir=tmp_path)
    try:
        w.wait_message("ready", timeout=60)
        assert w["STATE"] == State.IDLE
    finally:
        stop_ioc_process(late.process)


def test_an_ioc_restart_inside_a_measurement_discards_it_and_pauses_the_run(worker, ioc_ports, tmp_path):
    """The IOC killed and started again while the worker waits for VBSM readings, and back before the
    wait gives up: the readings then come from the restarted IOC, whose setpoints are not those written,
    so the evaluation is not told and the run pauses naming the PVs that were lost (the reliability
    campaign's ``ioc_restart`` found such a run going on to DONE)."""
    prefix, port = "REBOOT:", ioc_ports["spare"]  # served by no other IOC of the suite
    ioc = start_ioc(port=port, config=spare_config(prefix), tmp_dir=tmp_path, rate=50)
    try:
        w = worker(machine=machine_pvs(prefix), watch={"vbsm_max_age": 120.0},
                   measure={"n_readings": 100, "min_good": 3})  # 2 s of VBSM readings per measurement
        reading = threading.Event()
        read_vbsm = w.machine.read_vbsm

        def read_and_mark(n, interruptible=True):
            if (w["NEVAL"] or 0) >= 1:  # the second evaluation's readings, its writes done
                reading.set()
            return read_vbsm(n, interruptible)

        w.machine.read_vbsm = read_and_mark
        w.command("START", rcds_max_evals=6)
        assert reading.wait(60), f"the second evaluation did not start reading the VBSM; MSG: {w['MSG']}"
        os.killpg(ioc.process.pid, signal.SIGKILL)
        ioc.process.wait(10)
        wait_until_bindable(port)
        ioc = start_ioc(port=port, config=spare_config(prefix), tmp_dir=tmp_path, rate=50)
        message = w.wait_message("disconnected and came back", timeout=120)
        assert "86 of 86 PVs disconnected and came back since the setpoints were last read" in message
        assert f"the measurement is discarded: {prefix}BEAM:CURRENT" in message, message
        w.wait_state(State.PAUSED)
        assert len(load_run(w["ARCHIVE"]).evaluations) == 1  # the second evaluation was not archived
    finally:
        stop_ioc_process(ioc.process)


# -- issue 15: EPICS base semantics --------------------------------------------------------
def test_start_is_refused_when_the_limits_reach_beyond_the_ioc_drive_limits(worker, soft_ioc, tmp_path):
    drvh = soft_ioc.settings.kickers.drvh
    w = worker(limits={"kicker": {"low": -1.25 * drvh, "high": 1.25 * drvh, "max_step": 50.0},
                       "skew": {"low": -0.05, "high": 0.05, "max_step": 0.005}})
    w.command("START")
    message = w.wait_message("START refused")
    assert "outside the IOC's drive limits (DRVL/DRVH) of 57 setpoint(s): CESR:VKICK:01:SP" in message
    assert f"allows [{-drvh:g}, {drvh:g}]" in message and w["STATE"] == State.IDLE
    assert list_runs(tmp_path / "runs") == []


def test_an_invalid_vbsm_reading_pauses_the_run_until_it_is_valid(worker):
    w = worker(run={"rcds_max_evals": 200})
    w.command("START")
    w.wait_evals(2)
    epics.caput("CESR:SIM:VBSM_INVALID", "ON", wait=True, timeout=5)
    w.wait_state(State.PAUSED)
    assert "CESR:VBSM:SIGY reading has alarm severity INVALID" in w["MSG"]
    w.command("RESUME")
    assert "alarm severity INVALID" in w.wait_message("RESUME refused")
    epics.caput("CESR:SIM:VBSM_INVALID", "OFF", wait=True, timeout=5)
    time.sleep(0.5)
    n = w["NEVAL"]
    w.command("RESUME")
    w.wait_evals(n + 1)
    w.command("ABORT")
    w.wait_state(State.IDLE)


def test_a_setpoint_the_epics_ioc_clamps_is_a_fault_naming_it(worker, ioc_ports, tmp_path):
    prefix = "CLAMP:"
    ioc = start_ioc(port=ioc_ports["spare"], config=spare_config(prefix), tmp_dir=tmp_path, server="epics",
                    rate=50)
    try:
        w = worker(machine=machine_pvs(prefix), run={"rcds_max_evals": 200})
        w.command("START")
        w.wait_evals(1)
        start = load_run(w["ARCHIVE"]).start["initial"][0]
        # The drive limits narrowed under the running daemon: the ao record clamps the next write of
        # VKICK01 and completes the put normally; only reading it back shows it.
        for field, value in (("DRVH", start + 0.5), ("DRVL", start - 0.5)):
            assert epics.caput(f"{prefix}VKICK:01:SP.{field}", value, wait=True, timeout=5)
        w.wait_state(State.PAUSED)
        message = w["MSG"]
        assert f"{prefix}VKICK:01:SP holds" in message and "after a write of" in message and "clamped" in message
        held = caget(f"{prefix}VKICK:01:SP", use_monitor=False)
        run = load_run(w["ARCHIVE"])
        assert len(run.evaluations) == w["NEVAL"]
        assert all(abs(e["setpoints"][0] - held) > 1e-9 or abs(held - start) <= 0.5 for e in run.evaluations)
        w.command("ABORT")  # the initial setting lies within the narrowed limits
        w.wait_state(State.IDLE)
        assert caget(f"{prefix}VKICK:01:SP", use_monitor=False) == pytest.approx(start, abs=1e-9)
    finally:
        stop_ioc_process(ioc.process)


ACF_DENYING_SETPOINTS = """
UAG(operators) {somebody_else}
ASG(DEFAULT) { RULE(1, READ) }
ASG(SETPOINTS) { RULE(1, READ) RULE(1, WRITE) { UAG(operators) } }
ASG(SIMULATION) { RULE(1, WRITE) }
"""


def test_a_write_refused_by_access_security_is_a_fault_naming_the_pv(worker, ioc_ports, tmp_path):
    prefix = "DENY:"
    acf = tmp_path / "deny.acf"
    acf.write_text(ACF_DENYING_SETPOINTS)
    ioc = start_ioc(port=ioc_ports["spare"], config=spare_config(prefix), tmp_dir=tmp_path, rate=50,
                    extra_args=("--access", str(acf)))
    try:
        w = worker(machine=machine_pvs(prefix))
        w.command("START")
        w.wait_state(State.PAUSED)
        assert f"no write access (access security) to 81 setpoint PV(s): {prefix}VKICK:01:SP" in w["MSG"]
    finally:
        stop_ioc_process(ioc.process)
