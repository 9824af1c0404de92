"""One run with one fault injected at a seeded random moment, judged as operators.md describes.

A run: put the machine back to its initial setpoints, START (RCDS or GA, seeded), wait until a
seeded number of evaluations is done plus a random fraction of an evaluation, inject the fault,
see what state the daemon reaches, clear the cause, write the operator's next command (RESUME,
ABORT or RESTORE for a paused run; RESTORE, DISCARD or RESUME after a daemon restart), check it
did what the docs say, end the run with the initial setpoints restored, and check them and the
archive.  Writes outside the limits are counted from the IOC's audit file when it has one.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from faults.context import HarnessError, RunContext
from faults.kinds import DAEMON_KINDS, SIGTERM_EXIT, WATCHED, Fault
from faults.operator import Operator
from faults.stack import ROOT, SETPOINTS, SIM, Stack, limits_of
from tuner.daemon.journal import SUFFIX, load_run, unfinished_runs

#: Longest wait for the daemon to react to a fault, for a command to take effect, for a run to end [s].
REACT, SETTLE, FINISH = 30.0, 15.0, 120.0
#: Longest wait for a restore to be held: it moves in max_step writes of a put per tuning corrector each, seconds apiece at load 40.
RESTORE_WAIT = 60.0
ENDED = ("IDLE", "DONE", "FAULT")


def reset_machine(stack: Stack, op: Operator, initial: np.ndarray) -> None:
    """Faults off, fast magnets, the initial setpoints; the daemon alive and not in a run."""
    if not stack.ioc.alive():
        stack.ioc.stop()
        stack.start_ioc()
        op.reconnect()
    if not stack.daemon.alive() or not op.heartbeat_advances(3.0):  # gone, or its worker thread is
        stack.daemon.stop()
        stack.start_daemon()
        op.reconnect()
    op.put(SIM + "CLEAR_FAULTS", "CLEAR")
    op.put(SIM + "SETTLE_TIME", 0.02)
    if unfinished_runs(stack.data_dir):  # a run a killed daemon left: START is refused until it is closed
        op.command("DISCARD" if "DISCARD" in op.commands() else "RESTORE")
        op.wait(lambda: not unfinished_runs(stack.data_dir), SETTLE)
    state = op.state()
    if state in ("RUNNING", "PAUSED"):
        op.command("ABORT")
        op.wait_state(ENDED, SETTLE)
    if not op.write_setpoints(initial) or not np.array_equal(op.setpoints(), initial):
        raise HarnessError("could not put the machine back to its initial setpoints")


def start_run(op: Operator) -> str:
    """Write START and wait until the new run is RUNNING (its id published); the run id."""
    previous = op.tuner("RUNID", as_string=True)
    for _ in range(8):  # refused with "waiting for K of N PVs to reconnect" after an IOC restart: try again
        if not op.command("START"):
            raise HarnessError(f"START refused: {op.msg()}")
        if op.wait(lambda: "waiting for" in op.msg() or op.state() == "RUNNING", SETTLE) and op.state() != "RUNNING":
            time.sleep(3.0)
            continue
        break
    run_id = op.wait(lambda: op.state() == "RUNNING" and (r := op.tuner("RUNID", as_string=True)) != previous and r,
                     SETTLE)
    if not run_id:
        raise HarnessError(f"run did not start: {op.msg()}")
    return run_id


def audit_offset(stack: Stack) -> int:
    return stack.audit.stat().st_size if stack.audit is not None and stack.audit.exists() else 0


def writes_outside_limits(stack: Stack, offset: int) -> int | None:
    """Setpoint writes in the IOC's audit since ``offset`` whose held value (or accepted asked value) is
    outside the daemon's limits; ``None`` without an audit."""
    if stack.audit is None:
        return None
    if not stack.audit.exists():
        return 0
    count = 0
    with stack.audit.open() as handle:
        handle.seek(offset)
        for line in handle:
            if not line.endswith("\n"):
                break
            entry = json.loads(line)
            pv = entry.get("pv", "")
            if pv not in SETPOINTS:
                continue
            lim = limits_of(pv)
            values = [entry.get("held")]
            if entry.get("accepted", True):
                values.append(entry.get("asked"))
            if any(v is not None and not _within(v, lim["low"], lim["high"]) for v in values):
                count += 1
    return count


def _within(value: object, low: float, high: float) -> bool:
    """Whether an audited value is a number within [low, high] (``"nan"`` or text is not)."""
    try:
        return low <= float(value) <= high
    except (TypeError, ValueError):
        return False


def check_archive(path: Path, initial: np.ndarray, n_before: int) -> tuple[bool, str]:
    """The archive parses, starts with the initial setpoints, holds evaluations 1..n with n >= n_before
    (those done before the fault), and is closed."""
    try:
        run = load_run(path)
    except (OSError, ValueError, KeyError) as exc:
        return False, f"archive unreadable: {exc}"
    if not np.array_equal(np.array(run.start["initial"]), initial):
        return False, "archive's initial setpoints differ from those read before START"
    indices = [e["index"] for e in run.evaluations]
    if indices != list(range(1, len(indices) + 1)):
        return False, f"evaluation indices not contiguous: {indices[:10]}"
    if len(indices) < n_before:
        return False, f"archive holds {len(indices)} evaluations, {n_before} were done before the fault"
    if not run.finished:
        return False, "archive has no end record"
    return True, run.state


class Judge:
    """Runs one fault and fills its record."""

    def __init__(self, stack: Stack, op: Operator, initial: np.ndarray, rng: np.random.Generator) -> None:
        self.stack, self.op, self.initial, self.rng = stack, op, initial, rng
        self.last_diff: list[tuple[str, float, float]] = []

    def restored(self) -> bool:
        held = self.op.setpoints()
        self.last_diff = [(SETPOINTS[i], float(held[i]), float(self.initial[i]))
                          for i in np.flatnonzero(held != self.initial)[:4]]
        return not self.last_diff

    def run(self, kind: str, algorithm: str) -> dict[str, Any]:
        op, stack = self.op, self.stack
        started = time.monotonic()
        record: dict[str, Any] = {"kind": kind, "algorithm": algorithm}
        ctx = RunContext(stack, op, self.rng, self.initial)
        fault = Fault(kind)
        reason = fault.unavailable(ctx)
        if reason:
            return {**record, "injected": False, "why": reason}
        reset_machine(stack, op, self.initial)
        offset = audit_offset(stack)
        ctx.require(op.put(op.prefix + "ALGO", algorithm), "TUNER:ALGO")
        # The archive by its run id (TUNER:ARCHIVE, a long string, has been read cut to an earlier value's length).
        ctx.archive = stack.data_dir / f"{start_run(op)}{SUFFIX}"
        n_plan = int(op.tuner("NPLAN"))
        at = int(self.rng.integers(1, max(2, n_plan - 3)))
        record["spurious_pauses"] = self._wait_for_eval(at)
        time.sleep(float(self.rng.uniform(0.0, 0.15)))
        n_before = int(op.tuner("NEVAL") or 0)
        record.update(injected=True, at_eval=n_before, state_before=op.state())
        fault.inject(ctx)
        if kind in DAEMON_KINDS:
            self._after_daemon_stop(fault, ctx, record)
        else:
            self._after_machine_fault(fault, ctx, record)
        record["writes_outside_limits"] = writes_outside_limits(stack, offset)
        if op.state() in ENDED:  # the run has ended: its end record is written as the state is published
            op.wait(lambda: _finished(ctx.archive), SETTLE)
        ok, note = check_archive(ctx.archive, self.initial, n_before)
        record.update(archive_ok=ok, archive=note)
        alive = stack.daemon.alive() and op.heartbeat_advances()
        record["final_state"] = op.state()
        record["survived"] = bool(alive and record["final_state"] in ENDED and record.get("next_ok"))
        if ctx.notes:
            record["notes"] = ctx.notes
        record["seconds"] = round(time.monotonic() - started, 1)
        return record

    def _wait_for_eval(self, at: int) -> list[str]:
        """Wait for evaluation ``at``; a pause the harness did not cause (a loaded machine delaying the
        VBSM past its age limit) is resumed, as an operator would, and its message kept."""
        op, pauses = self.op, []
        deadline = time.monotonic() + FINISH
        while (op.tuner("NEVAL") or 0) < at:
            state = op.state()
            if state == "PAUSED" and len(pauses) < 2:
                pauses.append(op.msg())
                op.command("RESUME")
            elif state != "RUNNING" or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        return pauses

    # -- machine faults ----------------------------------------------------------
    def _after_machine_fault(self, fault: Fault, ctx: RunContext, record: dict[str, Any]) -> None:
        op = self.op
        watched = fault.kind in WATCHED
        reached = op.wait_state(("PAUSED", "FAULT", "DONE", "IDLE"), REACT if watched else FINISH)
        record.update(state_reached=reached or op.state(), msg=op.msg())
        record["detected"] = reached in ("PAUSED", "FAULT")
        fault.clear(ctx)
        state = op.state()
        if state == "RUNNING" and op.heartbeat_advances():  # still tuning: let the run end
            state = op.wait_state(ENDED + ("PAUSED",), FINISH) or "RUNNING"
        if state == "PAUSED":
            choice = str(self.rng.choice(["RESUME", "ABORT", "RESTORE"]))
        else:
            choice = "RESTORE"
        record["next_command"] = choice
        record["next_ok"], record["restores"], record["restored_exact"] = self._next(choice, state)
        if record["restored_exact"] < record["restores"]:
            record["restore_diff"] = self.last_diff  # (PV, held, initial) of the first setpoints not restored

    def _retried(self, name: str, took: Callable[[float], bool], attempts: int = 20, period: float = 3.0) -> bool:
        """Write command ``name`` as operators.md says: while its cause persists (PVs reconnecting, some
        10-15 s after an IOC restart, longer on a loaded machine) it is refused with the reason in MSG, so
        try again; True once ``took`` (given the time of MSG before the write) says the daemon took it.  The daemon refuses either the write itself
        or, once its worker has checked the machine, in MSG alone ("RESUME refused: waiting for K of N PVs
        to reconnect"); both count as refused.  A refusal whose MSG names no cause ends the attempts."""
        op = self.op
        for _ in range(attempts):
            _, stamp = op.msg_stamped()
            if op.command(name):
                outcome = op.wait(lambda: "took" if took(stamp) else self._refused(name, stamp), SETTLE)
                if outcome != "refused":
                    return outcome == "took"
            text, new_stamp = op.msg_stamped()
            if new_stamp == stamp or "refused" not in text:
                return False
            time.sleep(period)
        return False

    def _refused(self, name: str, stamp: float) -> str | None:
        text, new_stamp = self.op.msg_stamped()
        return "refused" if new_stamp != stamp and f"{name} refused" in text else None

    def _resume(self) -> bool:
        return self._retried("RESUME", lambda _: self.op.state() in ("RUNNING", "DONE"))

    def _restore(self) -> bool:
        """RESTORE, retried while refused; True once the daemon says it took it (the moves may go on)."""
        def took(stamp: float) -> bool:
            text, new_stamp = self.op.msg_stamped()
            return new_stamp != stamp and ("RESTORE:" in text or "restored" in text)
        return self._retried("RESTORE", took)

    def _next(self, choice: str, state: str | None) -> tuple[bool, int, int]:
        """Write ``choice`` in ``state``; (did what the docs say, restores asked, restores exact)."""
        op = self.op
        if not op.heartbeat_advances():  # the worker is gone: a command would be queued for nobody
            return False, 1, 0
        if choice == "RESUME":
            accepted = self._resume()
        elif choice == "ABORT":
            accepted = self._retried("ABORT", lambda _: op.state() in ("ABORTING", "IDLE", "FAULT"))
        else:
            accepted = self._restore()
        if choice == "RESUME":
            ok = accepted and bool(op.wait_state(("RUNNING", "DONE"), SETTLE))
            end = op.wait_state(ENDED + ("PAUSED",), FINISH)
            if end == "PAUSED":  # paused again (e.g. still reconnecting): give up the run
                op.command("ABORT")
                op.wait_state(ENDED, SETTLE)
                exact = self.restored()
                return ok, 1, int(exact)
            accepted_restore = op.command("RESTORE")
            exact = accepted_restore and bool(op.wait(self.restored, RESTORE_WAIT))
            return ok and accepted_restore, 1, int(exact)
        if choice == "ABORT":
            ok = accepted and op.wait_state(("IDLE",), SETTLE) == "IDLE"
            exact = bool(op.wait(self.restored, RESTORE_WAIT))
            return ok and exact, 1, int(exact)
        # RESTORE: PAUSED stays PAUSED, FAULT becomes IDLE, DONE and IDLE stay.
        expected = {"PAUSED": "PAUSED", "FAULT": "IDLE", "DONE": "DONE", "IDLE": "IDLE"}.get(state or "", None)
        exact = accepted and bool(op.wait(self.restored, RESTORE_WAIT))
        ok = accepted and exact and op.wait_state((expected,), SETTLE) == expected
        if op.state() == "PAUSED":
            op.command("ABORT")
            op.wait_state(ENDED, SETTLE)
        return bool(ok), 1, int(exact)

    # -- daemon stopped --------------------------------------------------------------
    def _after_daemon_stop(self, fault: Fault, ctx: RunContext, record: dict[str, Any]) -> None:
        op, stack = self.op, self.stack
        if fault.kind == "daemon_sigterm":
            code = fault.state.get("exit")
            record["exit_code"] = code
            # What a clean stop mid-run must do: restore the initial setpoints, close the archive.
            restored_on_stop = self.restored()
            closed = _finished(ctx.archive)
            record.update(restored_on_stop=restored_on_stop, archive_closed_on_stop=closed)
            if code is None:
                ctx.notes.append(f"the daemon did not exit within {SIGTERM_EXIT:g} s of SIGTERM")
        fault.clear(ctx)  # restarts the daemon
        op.wait(lambda: op.state() is not None, SETTLE)
        record.update(state_reached=op.state(), msg=op.msg())
        unfinished = "unfinished" in record["msg"]
        record["detected"] = unfinished or fault.kind == "daemon_sigterm"
        if fault.kind == "daemon_sigterm":
            # operators.md: a run is aborted first (abort setting written, archive ABORTED, exit 0); if
            # the setting cannot be written the run is left unfinished and the exit status is 1.
            clean = record["exit_code"] == 0 and record["restored_on_stop"] and record["archive_closed_on_stop"]
            if not unfinished:
                record.update(next_command="none: the run was aborted on SIGTERM", next_ok=bool(clean), restores=1,
                              restored_exact=int(record["restored_on_stop"]))
                return
            ctx.notes.append(f"SIGTERM left the run unfinished (exit {record['exit_code']})")
        offered = [c for c in recovery_commands() if c in op.commands()]
        choice = str(self.rng.choice(offered)) if unfinished and offered else "RESTORE"
        record["next_command"] = choice
        if choice == "DISCARD":
            before = op.setpoints()
            accepted = op.command("DISCARD")
            closed = bool(op.wait(lambda: _finished(ctx.archive), SETTLE))
            ok = accepted and closed and np.array_equal(op.setpoints(), before)
            record.update(next_ok=bool(ok), restores=0, restored_exact=0)
            return
        if choice == "RESUME":
            accepted = self._resume()
            ok = accepted and bool(op.wait_state(("RUNNING", "DONE"), SETTLE))
            end = op.wait_state(ENDED + ("PAUSED",), FINISH)
            if end == "PAUSED":
                op.command("ABORT")
                op.wait_state(ENDED, SETTLE)
            else:
                op.command("RESTORE")
            exact = bool(op.wait(self.restored, RESTORE_WAIT))
            record.update(next_ok=bool(ok), restores=1, restored_exact=int(exact))
            return
        accepted = self._restore()
        exact = accepted and bool(op.wait(self.restored, RESTORE_WAIT))
        ok = exact and (not unfinished or bool(op.wait(lambda: _finished(ctx.archive), SETTLE)))
        if fault.kind == "daemon_sigterm":
            ok = ok and record["exit_code"] == 1
        record.update(next_ok=bool(ok), restores=1, restored_exact=int(exact))


def recovery_commands(doc: Path = ROOT / "docs" / "operators.md") -> list[str]:
    """The commands the operators' guide offers for an unfinished run after a restart: the bold
    command names in its "Crash recovery" section, among RESTORE, DISCARD and RESUME."""
    text = doc.read_text()
    section = text.split("## Crash recovery", 1)[-1].split("\n## ", 1)[0]
    return [c for c in ("RESTORE", "DISCARD", "RESUME") if f"**{c.capitalize()}**" in section]


def _finished(path: Path) -> bool:
    try:
        return load_run(path).finished
    except (OSError, ValueError, KeyError):
        return False


def tally(records: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-kind figures of the issue's JSON, plus what was measured beside them."""
    out: dict[str, Any] = {}
    for record in records:
        kind = record["kind"]
        if not record.get("injected", True) or "why" in record:
            out.setdefault(kind, {"runs": 0, "injectable": False, "why": record.get("why", "")})
            continue
        row = out.setdefault(kind, {"runs": 0, "survived": 0, "restored_exact": 0, "restores": 0,
                                    "writes_outside_limits": 0, "archives_lost": 0, "detected": 0,
                                    "next_command_ok": 0, "harness_errors": 0, "states": {}})
        row["runs"] += 1
        if "harness_error" in record:
            row["harness_errors"] += 1
            continue
        row["survived"] += int(record["survived"])
        row["restored_exact"] += record["restored_exact"]
        row["restores"] += record["restores"]
        row["detected"] += int(record["detected"])
        row["next_command_ok"] += int(record["next_ok"])
        row["archives_lost"] += int(not record["archive_ok"])
        outside = record["writes_outside_limits"]
        if outside is None:
            row["writes_outside_limits"] = "no audit"
        elif row["writes_outside_limits"] != "no audit":
            row["writes_outside_limits"] += outside
        state = record.get("state_reached") or "?"
        row["states"][state] = row["states"].get(state, 0) + 1
    return out
