"""Benchmark: the daemon's reliability in figures - faults, fuzz, load, soak and access, per IOC server.

Starts a CA repeater, the soft IOC (``iocsim``, caproto or EPICS base via ``--server epics``) and
``tuner daemon`` on free loopback ports, and acts as the operator over Channel Access:

* **faults**: for each kind (bench/faults/kinds.py), ``--runs`` runs (RCDS and GA by a seeded
  draw), the fault injected after a seeded number of evaluations; per kind the runs, how many the
  daemon survived (alive, heartbeat counting, the run ended, the operator's next command did what
  docs/operators.md says), the restores that put back the initial setpoints exactly, writes outside
  the limits in the IOC's audit file (``"no audit"`` when iocsim has no ``--audit``), and archives
  lost (unreadable, missing evaluations done before the fault, or never closed);
* **fuzz**: ``--fuzz-cases`` bad writes to the writable ``TUNER:`` PVs, counting daemon crashes and
  refused writes that changed a PV or the state;
* **load**: the evaluation rate of RCDS runs of ``--load-evaluations`` with ``--clients`` EPICS
  base ``camonitor`` processes on every ``TUNER:`` PV, every setpoint and the VBSM, against the
  rate of the runs without them on either side: the clients placed as on other hosts in
  ``--load-cycles`` runs (``rate_drop``, the median of their drops; ``rate_drop_cycles`` each)
  and as terminals of this host in one (``rate_drop_equal_share``; iocsim/testing/monitors.py says how);
* with ``--fault-load N`` the fault runs themselves happen under that load (N such clients);
* **soak**: ``--soak-minutes`` of back-to-back runs; daemon and IOC resident memory and open file
  descriptors (process and children) after the first run and at the end;
* **access**: writes to ``TUNER:`` PVs from a user outside ``daemon.access`` (and to setpoints, when
  iocsim has ``--access``), counting those refused.

Run: ``nice -n 15 .venv/bin/python bench/reliability.py [--runs N] [--server caproto|epics|both]
[--soak-minutes M]`` (full campaign: ``--runs 20 --soak-minutes 20``).  Prints the JSON (top level
keyed by server) and writes ``bench/results/reliability.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from faults.stack import Ports, ioc_features  # noqa: E402
from report import emit, machine  # noqa: E402  (bench/report.py)

SERVERS = ("caproto", "epics")
PARTS = ("faults", "fuzz", "access", "load", "soak")


def campaign(server: str, args: argparse.Namespace, ports: Ports, features: set[str], work: Path) -> dict[str, Any]:
    """Every measurement on one server."""
    import numpy as np

    from faults.campaign import Judge, reset_machine, tally
    from faults.context import HarnessError
    from faults.config_fuzz import config_figures
    from faults.fuzz import fuzz_pvs, fuzz_totals
    from faults.kinds import KINDS
    from faults.load import access_attempts, load_drop, soak, tuner_pvs
    from faults.operator import Operator
    from faults.stack import SETPOINTS, VBSM, Stack
    from iocsim.testing.monitors import Monitors

    began = time.monotonic()
    stack = Stack(work / server, server, ports, features, ioc_cpu=args.ioc_cpu).start()
    print(f"[{server}] repeater, IOC and daemon ready in {time.monotonic() - began:.1f} s", file=sys.stderr, flush=True)
    op = Operator()
    op.reconnect()
    try:
        initial = op.setpoints()
        if not np.all(np.isfinite(initial)):
            raise HarnessError("the IOC's setpoints did not all answer")
        rng = np.random.default_rng([args.seed, SERVERS.index(server)])
        judge = Judge(stack, op, initial, rng)
        records = []
        kinds = args.kinds or KINDS
        load = None
        if args.fault_load and "faults" in args.parts:  # monitors on every PV the load part watches, for all fault runs
            logs = work / server / "fault-monitors"
            logs.mkdir(parents=True, exist_ok=True)
            load = Monitors([*tuner_pvs(stack), *SETPOINTS, VBSM], args.fault_load, "remote",
                            dict(os.environ, **ports.client_env()), logs)
            print(f"[{server}] {load.wait_subscribed(120.0)} of {args.fault_load} monitors subscribed to all PVs",
                  file=sys.stderr, flush=True)
        try:
            for index in range(args.runs if "faults" in args.parts else 0):
                for kind in kinds:
                    records.append(_fault_run(judge, kind, str(rng.choice(["RCDS", "GA"])), index, work / server))
                    print(f"[{server}] {kind:18} {records[-1]['algorithm']:4} -> {_line(records[-1])}",
                          file=sys.stderr, flush=True)
        finally:
            if load is not None:
                load.stop()
        result: dict[str, Any] = {"faults": tally(records), "fault_load_clients": args.fault_load}
        parts = set(args.parts)
        reset_machine(stack, op, initial)
        if "fuzz" in parts:
            pvs = fuzz_pvs(stack, op, args.fuzz_cases, np.random.default_rng([args.seed, 99]))
            config = config_figures(work / server / "config-fuzz") if args.config_fuzz else None
            result["fuzz"] = fuzz_totals(pvs, config)
        if "access" in parts:
            result["access"] = access_attempts(stack, op)
        if "load" in parts:
            result["load"] = load_drop(stack, op, initial, args.clients, args.load_evaluations, args.load_cycles)
        if "soak" in parts:
            result["soak"] = soak(stack, op, initial, args.soak_minutes)
        result["runs"] = records
        return result
    finally:
        stack.close()


def _fault_run(judge: Any, kind: str, algorithm: str, index: int, work: Path) -> dict[str, Any]:
    """One fault run's record, also appended to ``work/records.jsonl`` (what an interrupted campaign leaves)."""
    from faults.context import HarnessError

    try:
        record = judge.run(kind, algorithm)
    except (HarnessError, RuntimeError, TimeoutError, OSError) as exc:
        record = {"kind": kind, "algorithm": algorithm, "injected": True,
                  "harness_error": f"{type(exc).__name__}: {exc}"}
        traceback.print_exc(file=sys.stderr)
    record["run"] = index
    with (work / "records.jsonl").open("a") as out:
        out.write(json.dumps(record) + "\n")
    return record


def _line(record: dict[str, Any]) -> str:
    if "why" in record:
        return f"not injectable: {record['why']}"
    if "harness_error" in record:
        return f"harness error: {record['harness_error']}"
    return (f"{record['state_reached']}, next {record['next_command']} ok={record['next_ok']}, "
            f"restored={record['restored_exact']}/{record['restores']}, archive={record['archive']}, "
            f"survived={record['survived']} ({record['seconds']} s)")


def markdown(result: dict[str, Any]) -> str:
    """The figures of a result file as the tables of docs/reliability.md."""
    lines = []
    for server, res in result.items():
        if server == "bench" or not isinstance(res, dict) or "faults" not in res:
            continue
        lines += [f"**{server}**", "", "| kind | runs | survived | next command as documented | restored exact "
                  "| writes outside limits | archives lost | states reached |", "|---|---|---|---|---|---|---|---|"]
        for kind, row in res["faults"].items():
            if not row.get("injectable", True):
                lines.append(f"| `{kind}` | not injectable: {row['why']} | | | | | | |")
                continue
            states = ", ".join(f"{k} {v}" for k, v in row["states"].items())
            errors = f" ({row['harness_errors']} harness errors)" if row["harness_errors"] else ""
            lines.append(f"| `{kind}` | {row['runs']}{errors} | {row['survived']} | {row['next_command_ok']} | "
                         f"{row['restored_exact']}/{row['restores']} | {row['writes_outside_limits']} | "
                         f"{row['archives_lost']} | {states} |")
        extra = []
        if fuzz := res.get("fuzz"):
            extra.append(f"fuzz: {fuzz['cases']} cases, {fuzz['crashes']} crashes, "
                         f"{fuzz['state_changed_by_refused_write']} refused writes that changed state")
        if access := res.get("access"):
            extra.append(f"access: {access['refused']} of {access['attempts']} writes from outside "
                         f"daemon.access refused")
        if load := res.get("load"):
            extra.append(f"load: {load['clients']} camonitor clients, rate drop {load['rate_drop']:.1%} placed as on "
                         f"other hosts, {load.get('rate_drop_equal_share', float('nan')):.1%} as terminals of this "
                         f"host (evaluations/s {load['rates_per_s']})")
        if res.get("fault_load_clients"):
            extra.append(f"the fault runs ran with {res['fault_load_clients']} camonitor clients watching")
        if soak := res.get("soak"):
            grow = {k: f"{v['growth']:+.1%}" for k, v in soak["rss_growth"].items()}
            fds = {k: f"{v['start']}->{v['end']}" for k, v in soak["fd_growth"].items()}
            extra.append(f"soak: {soak['minutes']} min, {soak['runs']} runs, RSS growth {grow}, open fds {fds}")
        lines += [""] + [f"* {e}" for e in extra] + [""]
    return "\n".join(lines)


def pooled(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Result files as one: per server the fault runs of all of them tallied together; each other part
    (fuzz, access, load, soak) from the last file that has it."""
    from faults.campaign import tally

    out: dict[str, Any] = {}
    for result in results:
        for server, res in result.items():
            if server == "bench" or not isinstance(res, dict) or "faults" not in res:
                continue
            row = out.setdefault(server, {"runs": []})
            row.update({k: v for k, v in res.items() if k not in ("faults", "runs")})
            row["runs"] += res.get("runs", [])
    for row in out.values():
        row["faults"] = tally(row["runs"])
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="runs per fault kind (full campaign: 20)")
    parser.add_argument("--server", choices=(*SERVERS, "both"), default="caproto")
    parser.add_argument("--kinds", nargs="*", default=None, help="only these fault kinds")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--parts", nargs="*", choices=PARTS, default=PARTS, help="what to measure (default: all)")
    parser.add_argument("--fuzz-cases", type=int, default=100, help="bad writes to TUNER: PVs")
    parser.add_argument("--no-config-fuzz", dest="config_fuzz", action="store_false",
                        help="skip the configuration-key and knob-file cases (about 2800; a minute or two)")
    parser.add_argument("--clients", type=int, default=100, help="monitoring clients of the load test")
    parser.add_argument("--load-evaluations", type=int, default=60, metavar="N",
                        help="RCDS evaluations of each run of the load test (default 60; a rate well measured)")
    parser.add_argument("--load-cycles", type=int, default=3, metavar="K",
                        help="loaded runs of the load test, each between two unloaded ones; rate_drop is the "
                             "median of their drops (default 3)")
    parser.add_argument("--ioc-cpu", type=int, default=None, metavar="N",
                        help="start the IOC with --cpu N: its threads on CPU N, its model worker on the others")
    parser.add_argument("--fault-load", type=int, default=0, metavar="N",
                        help="N camonitor clients (placed as on other hosts) watching during every fault run")
    parser.add_argument("--soak-minutes", type=float, default=2.0, help="soak length (full campaign: 20)")
    parser.add_argument("--out", type=Path, default=None, help="JSON file (default bench/results/reliability.json)")
    parser.add_argument("--keep", action="store_true",
                        help="keep the work directory (logs, archives, audit, records.jsonl: one line per run)")
    parser.add_argument("--table", type=Path, nargs="+", default=None, metavar="JSON",
                        help="print the tables of docs/reliability.md from result files and exit (several: the "
                             "runs of each server pooled, e.g. campaigns run in parallel with other --seed)")
    args = parser.parse_args(argv)
    if args.load_cycles < 1:
        parser.error(f"--load-cycles must be at least 1, not {args.load_cycles}")
    if args.table:
        print(markdown(pooled([json.loads(path.read_text()) for path in args.table])))
        return 0
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))  # stop the stack on the way out
    ports = Ports.free()
    os.environ.update(ports.client_env())
    features = ioc_features()
    work = Path(tempfile.mkdtemp(prefix="tuner-reliability-"))
    servers = SERVERS if args.server == "both" else (args.server,)
    result: dict[str, Any] = {}
    started = time.monotonic()
    try:
        for server in servers:
            if server == "epics" and "server" not in features:
                result[server] = {"available": False, "why": "iocsim has no --server epics on this checkout"}
                continue
            result[server] = campaign(server, args, ports, features, work)
    finally:
        if args.keep:
            print(f"work directory kept: {work}", file=sys.stderr)
        else:
            shutil.rmtree(work, ignore_errors=True)
    result["bench"] = {"command": " ".join(["bench/reliability.py", *(argv or sys.argv[1:])]),
                       "seconds": round(time.monotonic() - started, 1), "iocsim_options": sorted(features),
                       "machine": machine()}
    emit(result, "reliability", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
