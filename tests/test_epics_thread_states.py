"""The epics server's kept Python thread states (``iocsim.servers.epics.thread_states``).

An EPICS timer queue's thread stands in for rsrv's CAS-client thread: a thread Python did not start,
calling Python through a ctypes callback again and again.  A ``threading.local`` value set in one call
survives to the next only if the thread's Python state lives between the calls; once the thread ends,
the state it kept is released.  EPICS' callback threads are reached through ``callbackRequest`` in a
running IOC.  Each probe runs in a fresh interpreter, so that EPICS base's libCom (from
``epicscorelibs``) never shares a process with pyepics' own.
"""

from __future__ import annotations

import ctypes
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def probe(keep: bool) -> None:
    """Fire a timer three times on an EPICS thread (``keep``: the first call keeps the thread's state);
    print what each call found in a thread-local, and how many states were kept before and after the
    thread ended, as JSON."""
    from epicscorelibs.ioc import Com

    from iocsim.servers.epics import thread_states

    callback_type = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
    Com.epicsTimerQueueAllocate.argtypes = (ctypes.c_int, ctypes.c_uint)
    Com.epicsTimerQueueAllocate.restype = ctypes.c_void_p
    Com.epicsTimerQueueCreateTimer.argtypes = (ctypes.c_void_p, callback_type, ctypes.c_void_p)
    Com.epicsTimerQueueCreateTimer.restype = ctypes.c_void_p
    Com.epicsTimerStartDelay.argtypes = (ctypes.c_void_p, ctypes.c_double)
    Com.epicsTimerQueueDestroyTimer.argtypes = (ctypes.c_void_p, ctypes.c_void_p)
    Com.epicsTimerQueueRelease.argtypes = (ctypes.c_void_p,)

    local, seen, done, timer = threading.local(), [], threading.Event(), {}

    def fire(_arg: int | None) -> None:
        seen.append(getattr(local, "mark", None))
        if len(seen) == 1:
            if keep:
                thread_states.keep()
            local.mark = "set in the first call"
        if len(seen) < 3:
            Com.epicsTimerStartDelay(timer["id"], 0.01)
        else:
            done.set()

    hook = callback_type(fire)
    queue = Com.epicsTimerQueueAllocate(0, 50)  # not shared: its own thread, ended by the release
    timer["id"] = Com.epicsTimerQueueCreateTimer(queue, hook, None)
    Com.epicsTimerStartDelay(timer["id"], 0.01)
    if not done.wait(10.0):
        raise RuntimeError(f"the timer fired only {len(seen)} times")
    during = thread_states.kept()
    Com.epicsTimerQueueDestroyTimer(queue, timer["id"])
    Com.epicsTimerQueueRelease(queue)
    deadline = time.monotonic() + 5.0
    while thread_states.kept() and time.monotonic() < deadline:
        time.sleep(0.01)
    print(json.dumps({"seen": seen, "kept_during": during, "kept_after": thread_states.kept()}))


def probe_callback_threads() -> None:
    """Start an IOC without records, keep the callback threads' states, then send the low-priority
    thread two callbacks: the first sets a thread-local, the second reports what it finds there; print
    the kept count and the finding as JSON."""
    from softioc import asyncio_dispatcher, builder, softioc

    from iocsim.servers.epics import thread_states

    builder.LoadDatabase()
    softioc.iocInit(asyncio_dispatcher.AsyncioDispatcher(), enable_pva=False)
    thread_states.keep_on_callback_threads()
    deadline = time.monotonic() + 10.0
    while thread_states.kept() < len(thread_states.CALLBACK_PRIORITIES) and time.monotonic() < deadline:
        time.sleep(0.01)
    local, seen, done = threading.local(), [], threading.Event()

    def first(_callback: int | None) -> None:
        local.mark = "set by the first callback"

    def second(_callback: int | None) -> None:
        seen.append(getattr(local, "mark", None))
        done.set()

    hooks = [thread_states._HOOK(first), thread_states._HOOK(second)]
    requests = [thread_states._Callback(hook, 0, None, None) for hook in hooks]
    for request in requests:  # one low-priority thread, whose queue runs them in order
        assert thread_states.dbCore.callbackRequest(ctypes.byref(request)) == 0
    done.wait(10.0)
    print(json.dumps({"kept": thread_states.kept(), "seen": seen}), flush=True)


def _run_probe(keep: bool | None) -> dict:
    call = "probe_callback_threads()" if keep is None else f"probe({keep})"
    code = f"from tests.test_epics_thread_states import probe, probe_callback_threads; {call}"
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_without_keep_each_callback_of_an_epics_thread_starts_a_new_python_state() -> None:
    found = _run_probe(keep=False)
    assert found["seen"] == [None, None, None]  # what makes every setpoint put pay for a new state
    assert found["kept_during"] == 0


def test_a_kept_state_lives_between_callbacks_and_is_released_when_its_thread_ends() -> None:
    found = _run_probe(keep=True)
    assert found["seen"] == [None, "set in the first call", "set in the first call"]
    assert found["kept_during"] == 1
    assert found["kept_after"] == 0


def test_every_callback_thread_of_an_ioc_keeps_its_state_once_asked() -> None:
    found = _run_probe(keep=None)
    assert found["kept"] == 3  # the low, medium and high priority threads
    assert found["seen"] == ["set by the first callback"]
