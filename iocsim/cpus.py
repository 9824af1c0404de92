"""CPU placement of the IOC (``iocsim --cpu N``): its server threads on one CPU, the model worker on the others.

With every thread of a server on one CPU, EPICS base's priorities order its work as they do on a
single-core IOC: rsrv's thread that processes a client's puts runs above the event threads that
send the monitor updates, so each monitoring client's updates of a burst of puts leave in one send
after the burst, instead of each post waking an event thread on another CPU to send one update.
That ordering needs the real-time priorities EPICS base takes when the process may (root, or a
high enough ``RLIMIT_RTPRIO``); without them the threads share the CPU by the kernel's fair share.
"""

from __future__ import annotations

import os


class CpuError(ValueError):
    """A CPU the process may not run on, or no CPU left over for the model worker."""


def split(cpu: int) -> tuple[set[int], set[int]]:
    """The server's CPU ``{cpu}`` and the worker's (every other CPU this process may use)."""
    allowed = os.sched_getaffinity(0)
    if cpu not in allowed:
        raise CpuError(f"--cpu {cpu}: this process may run on CPUs {sorted(allowed)} only")
    if len(allowed) < 2:
        raise CpuError(f"--cpu {cpu}: no other CPU is left for the model worker (allowed: {sorted(allowed)})")
    return {cpu}, allowed - {cpu}


def pin_process(cpus: set[int]) -> None:
    """Put every thread of this process on ``cpus``; threads started later inherit it from theirs."""
    for task in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(task), cpus)
        except ProcessLookupError:
            pass  # a thread that has just ended
