"""Benchmark: Channel Access latency of the soft IOC from pyepics (prints JSON, writes bench/results/ioc.json).

Starts ``iocsim`` (settle time 0 by default) on a free loopback port and
measures, over ``--repeats`` rounds:

* ``write81_confirm_median_s`` - put all 81 magnet setpoints with completion
  callbacks and wait until every completion has arrived, as the daemon does
  (``tuner.daemon.machine.PutBatch``: pyepics' libca, puts issued back to back,
  one flush);
* ``write81_pv_put_median_s``  - the same through ``epics.PV.put(use_complete=True)``
  on monitored PVs, pipelined (pyepics polls 0.1 ms or more after every put);
* ``write81_serial_median_s``  - one ``put(wait=True)`` after the other;
* ``put_callback_median_s``    - one put with completion callback, round trip;
* ``read_beam_size_median_s``  - one ``get(use_monitor=False)`` of the VBSM beam size.

Target (issue 4): ``write81_confirm_median_s`` under 20 ms with settle time 0.
Run: ``.venv/bin/python bench/ioc.py [--repeats 30] [--settle-time 0]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from report import RESULTS, emit  # bench/report.py (scripts run from bench/)

from tests.fixtures.ca_ports import free_port
from tests.fixtures.ioc import start_ioc, stop_ioc_process
from tuner.daemon.machine import PutBatch


def _timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--settle-time", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=RESULTS / "ioc.json")
    args = parser.parse_args(argv)

    port = free_port()
    os.environ.update({"EPICS_CA_ADDR_LIST": f"127.0.0.1:{port}", "EPICS_CA_AUTO_ADDR_LIST": "NO"})
    t0 = time.perf_counter()
    ioc = start_ioc(port=port, seed=args.seed, settle_time=args.settle_time)
    startup = time.perf_counter() - t0
    try:
        import epics

        def connected(pvs: list) -> list:
            for pv in pvs:
                if not pv.wait_for_connection(10):
                    raise RuntimeError(f"cannot connect to {pv.pvname}")
            return pvs

        # The daemon's way first, on unmonitored channels (as the daemon has them):
        # a monitor on a setpoint costs the server a publish per write.
        plain = connected([epics.PV(sp, auto_monitor=False) for sp, _ in ioc.magnet_pvs])
        vbsm = connected([epics.PV(ioc.settings.pv["vbsm"], auto_monitor=False)])[0]
        start = [pv.get(use_monitor=False) for pv in plain]
        state = {"step": 0}

        def values() -> list[float]:
            state["step"] += 1
            delta = 1e-3 * (state["step"] % 2)
            return [v + delta for v in start]

        batch = PutBatch([pv.chid for pv in plain])

        def write_confirm() -> None:
            if not batch.put(values(), timeout=5.0) or batch.failed():
                raise RuntimeError(f"puts failed or timed out: {batch.failed()} {batch.late()}")

        write_confirm()  # warm-up
        results = {"write81_confirm": _timed(write_confirm, args.repeats)}
        pvs = connected([epics.PV(sp) for sp, _ in ioc.magnet_pvs])  # monitored, pyepics' default

        def write_pv_put() -> None:
            for pv, value in zip(pvs, values()):
                pv.put(value, use_complete=True)
            while not all(pv.put_complete for pv in pvs):
                epics.poll(1e-4, 1e-3)

        def write_serial() -> None:
            for pv, value in zip(pvs, values()):
                pv.put(value, wait=True)

        def put_one() -> None:
            pvs[0].put(values()[0], wait=True)

        results.update({
            "write81_pv_put": _timed(write_pv_put, args.repeats),
            "write81_serial": _timed(write_serial, max(args.repeats // 3, 3)),
            "put_callback": _timed(put_one, args.repeats * 3),
            "read_beam_size": _timed(lambda: vbsm.get(use_monitor=False), args.repeats * 3),
        })
        for pv, value in zip(pvs, start):
            pv.put(value, wait=True)
    finally:
        code = stop_ioc_process(ioc.process)
    report = {
        "benchmark": "ioc",
        "settle_time_s": args.settle_time,
        "seed": args.seed,
        "repeats": args.repeats,
        "ioc_start_to_ready_s": round(startup, 3),
        **{f"{key}_median_s": statistics.median(times) for key, times in results.items()},
        **{f"{key}_max_s": max(times) for key, times in results.items()},
        "target_write81_confirm_s": 0.020,
        "meets_target": statistics.median(results["write81_confirm"]) < 0.020,
        "ioc_exit_code": code,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg(),
    }
    emit(report, "ioc", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
