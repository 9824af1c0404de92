"""The simulation's event loop at the priority rsrv serves a default client at (``iocsim --cpu N``).

The loop is the ring itself and its device support: it applies the puts, asks
the model for the new beam and publishes the readings.  As root (or with a high
enough ``RLIMIT_RTPRIO``) EPICS base runs every thread it starts ``SCHED_FIFO``,
rsrv's included, while the loop stays a normal thread.  With every server thread
on one CPU (``--cpu N``) and 100 monitoring clients, rsrv's event threads then
took that CPU for each burst of puts to every corrector (8,100 updates to send) before the loop
could apply the puts and start the model: the clients' fan-out lay on every
evaluation's path, and a real ring does not wait for its IOC's CA server.
:func:`run_loop_real_time` gives the loop the priority of the threads that take a
default-priority client's requests (``epicsThreadPriorityCAServerLow``): above
the event threads that send the updates, below the threads serving a client
that asked for a higher Channel Access priority (the daemon does,
``daemon.machine.ca_priority``), so that its puts are taken in one burst rather
than with one wake-up of the loop per put.  Unpinned, the loop is left a normal
thread: on the other CPU a real-time loop took the GIL from the put thread
during each burst (every corrector's put under load: 34 ms against 22 ms, IOC CPU per
evaluation 0.14 s against 0.09 s).
"""

from __future__ import annotations

import os

#: ``epicsThreadPriorityCAServerLow`` (epicsThread.h): rsrv serves a client of CA priority 0 at it.
CA_SERVER_LOW = 20


def posix_priority(epics_priority: int) -> int:
    """The ``SCHED_FIFO`` priority EPICS base's POSIX threads give an EPICS priority (0-99)."""
    low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    return int(epics_priority * (high - low) / 100.0 + low)


def epics_runs_real_time() -> bool:
    """Whether EPICS base runs this process's threads ``SCHED_FIFO`` (it does when it may)."""
    for task in os.listdir("/proc/self/task"):
        try:
            if os.sched_getscheduler(int(task)) == os.SCHED_FIFO:
                return True
        except OSError:
            pass  # a thread that has just ended
    return False


def run_loop_real_time() -> int | None:
    """Run the calling thread (the loop, after ``iocInit``) ``SCHED_FIFO`` at ``CA_SERVER_LOW``'s priority,
    if EPICS base runs its threads real-time; return that priority, or None when it does not."""
    if not epics_runs_real_time():
        return None
    priority = posix_priority(CA_SERVER_LOW)
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    return priority
