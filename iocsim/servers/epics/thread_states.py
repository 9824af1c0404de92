"""Python thread states kept on the EPICS threads that call into Python.

pythonSoftIOC's device support enters Python through ctypes callbacks.  On a
thread Python did not start (rsrv's CAS-client threads) ctypes creates a Python
thread state at every call and deletes it on return (``PyGILState_Ensure`` and
``PyGILState_Release``, whose count falls back to zero).  On the put path of a
setpoint that was most of the put's cost: a put to every corrector took 11 ms, 7.5 ms with the
thread state kept.  :func:`keep` takes one more ``PyGILState_Ensure`` on the
calling thread, so that its state outlives the callback, and registers the
matching release with ``epicsAtThreadExit``: a thread that ends (the circuit of
a client that disconnects) takes its state with it.  EPICS' callback threads,
which process the Python input records (readbacks, VBSM, BPMs), run no code of
ours to call it from: :func:`keep_on_callback_threads` sends each one a callback
that does.
"""

from __future__ import annotations

import ctypes
import threading

from epicscorelibs.ioc import Com, dbCore

_ensure = ctypes.pythonapi.PyGILState_Ensure
_ensure.argtypes = ()
_ensure.restype = ctypes.c_int
_release = ctypes.pythonapi.PyGILState_Release
_release.argtypes = (ctypes.c_int,)
_release.restype = None

#: A C function of one pointer returning nothing: ``epicsAtThreadExit``'s hook and ``epicsCallback``'s.
_HOOK = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
Com.epicsAtThreadExit.argtypes = (_HOOK, ctypes.c_void_p)
Com.epicsAtThreadExit.restype = ctypes.c_int

#: The extra ``PyGILState_Ensure`` state of each thread that keeps its state, by thread ident.
_held: dict[int, int] = {}


def _on_exit(_arg: int | None) -> None:
    """At an EPICS thread's end: give back its extra count; ctypes' own release then deletes the state."""
    state = _held.pop(threading.get_ident(), None)
    if state is not None:
        _release(state)


_on_exit_hook = _HOOK(_on_exit)  # kept: libCom holds only the pointer


def keep() -> None:
    """Keep the calling EPICS thread's Python thread state until the thread ends (a dict lookup once kept).

    Call it from Python code that an EPICS thread runs through a ctypes callback.
    """
    ident = threading.get_ident()
    if ident in _held:
        return
    if Com.epicsAtThreadExit(_on_exit_hook, None) != 0:
        return  # no release at exit could be arranged: keep nothing
    _held[ident] = _ensure()


def kept() -> int:
    """Number of threads whose Python thread state is kept now."""
    return len(_held)


class _Callback(ctypes.Structure):
    """EPICS base's ``epicsCallback`` (callback.h)."""

    _fields_ = [("callback", _HOOK), ("priority", ctypes.c_int), ("user", ctypes.c_void_p),
                ("timer", ctypes.c_void_p)]


dbCore.callbackRequest.argtypes = (ctypes.POINTER(_Callback),)
dbCore.callbackRequest.restype = ctypes.c_long

#: The callback threads' priorities (callback.h: priorityLow, priorityMedium, priorityHigh).
CALLBACK_PRIORITIES = (0, 1, 2)
_keep_hook = _HOOK(lambda _callback: keep())
_requests: list[_Callback] = []  # kept: the callback queues hold only pointers


def keep_on_callback_threads() -> None:
    """Ask the callback thread of each priority to :func:`keep` its state (after ``iocInit``).

    With ``callbackParallelThreads`` above 1 a priority has several threads; one of them is reached.

    Raises:
        RuntimeError: a request was refused (callbacks not started: before ``iocInit``).
    """
    for priority in CALLBACK_PRIORITIES:
        request = _Callback(_keep_hook, priority, None, None)
        _requests.append(request)
        if dbCore.callbackRequest(ctypes.byref(request)) != 0:
            raise RuntimeError(f"callbackRequest refused the priority-{priority} request")
