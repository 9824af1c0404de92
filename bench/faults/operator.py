"""The operator of a campaign: a pyepics client on the daemon's ``TUNER:`` PVs and the IOC's PVs.

Writes go through libca's put-with-callback so that a refused write is seen as refused (pyepics'
``put(wait=True)`` reports success either way).  Reads never use a monitor cache.  After a server
restarts, :meth:`Operator.reconnect` drops every channel, so the next read searches afresh.
"""

from __future__ import annotations

import ctypes
import gc
import time
from collections.abc import Callable, Sequence
from typing import Any

import epics
import numpy as np
from epics import ca, dbr

from faults.stack import SETPOINTS
from tuner.daemon.put_batch import PutBatch

TIMEOUT = 3.0


class Operator:
    """Reads and writes over CA; ``prefix`` is the daemon's (``TUNER:``)."""

    def __init__(self, prefix: str = "TUNER:") -> None:
        self.prefix = prefix
        self.refused_locally = False

    # -- reading ---------------------------------------------------------------
    def get(self, name: str, as_string: bool = False, timeout: float = TIMEOUT) -> Any:
        """One fresh value, or ``None`` if the channel does not answer."""
        return epics.caget(name, as_string=as_string, use_monitor=False, timeout=timeout,
                           connection_timeout=timeout)

    def tuner(self, suffix: str, as_string: bool = False) -> Any:
        return self.get(self.prefix + suffix, as_string=as_string)

    def state(self) -> str | None:
        return self.tuner("STATE", as_string=True)

    def msg(self) -> str:
        return self.tuner("MSG", as_string=True) or ""

    def msg_stamped(self) -> tuple[str, float]:
        """``TUNER:MSG`` and the time it was last posted (a repeated message is new if its time is)."""
        pv = epics.get_pv(self.prefix + "MSG", connect=True, timeout=TIMEOUT)
        data = pv.get_with_metadata(as_string=True, use_monitor=False, form="time", timeout=TIMEOUT) or {}
        return str(data.get("value", "")), float(data.get("timestamp", 0.0))

    def wait(self, predicate: Callable[[], Any], timeout: float, period: float = 0.1) -> Any:
        """Poll ``predicate`` until it returns something true; that value, or ``None`` at the timeout."""
        deadline = time.monotonic() + timeout
        while True:
            value = predicate()
            if value or time.monotonic() > deadline:
                return value or None
            time.sleep(period)

    def wait_state(self, states: Sequence[str], timeout: float) -> str | None:
        """Wait until ``TUNER:STATE`` is one of ``states``; the state reached, or ``None``."""
        return self.wait(lambda: (s := self.state()) in states and s, timeout)

    def heartbeat_advances(self, within: float = 3.0) -> bool:
        """Whether ``TUNER:HEARTBEAT`` changes within ``within`` seconds (the worker is alive)."""
        first = self.tuner("HEARTBEAT")
        return first is not None and bool(self.wait(lambda: (v := self.tuner("HEARTBEAT")) is not None
                                                   and v != first, within))

    def setpoints(self) -> np.ndarray:
        """The corrector setpoints as the IOC holds them [PV units]; NaN where one does not answer."""
        values = epics.caget_many(SETPOINTS, timeout=TIMEOUT, connection_timeout=TIMEOUT)
        return np.array([np.nan if v is None else float(v) for v in values])

    # -- writing ---------------------------------------------------------------
    def put(self, name: str, value: float | str | Sequence[float], timeout: float = TIMEOUT) -> bool:
        """Write with completion callback; True if the server accepted it, False if refused or no answer."""
        chid = ca.create_channel(name, connect=True, auto_cb=False)
        if not ca.connect_channel(chid, timeout=timeout):
            return False
        if isinstance(value, str) and ca.field_type(chid) == dbr.CHAR:  # long text: a char array, as caput -S
            raw = value.encode() + b"\0"
            ftype, count, data = dbr.CHAR, len(raw), (ctypes.c_ubyte * len(raw))(*raw)
        elif isinstance(value, str):
            ftype, count, data = dbr.STRING, 1, ctypes.create_string_buffer(value.encode()[:39], dbr.MAX_STRING_SIZE)
        else:
            values = np.atleast_1d(np.asarray(value, dtype=float))
            ftype, count, data = dbr.DOUBLE, values.size, (ctypes.c_double * values.size)(*values)
        done: dict[str, int] = {}

        def on_complete(args: Any) -> None:
            done["status"] = args.status

        callback = dbr.make_callback(on_complete, dbr.event_handler_args)
        self.refused_locally = ca.libca.ca_array_put_callback(ftype, count, chid, data, callback, None) != dbr.ECA_NORMAL
        if self.refused_locally:  # libca itself refused it (e.g. more elements than the channel has)
            return False
        ca.flush_io()
        deadline = time.monotonic() + timeout
        while "status" not in done:
            if time.monotonic() > deadline:
                return False
            epics.poll(1e-3, 1e-3)
        return done["status"] == dbr.ECA_NORMAL

    def command(self, name: str) -> bool:
        """Write ``name`` to ``TUNER:CMD``; True if accepted."""
        return self.put(self.prefix + "CMD", name)

    def commands(self) -> list[str]:
        """The commands the running daemon offers (the ``TUNER:CMD`` enum strings)."""
        chid = ca.create_channel(self.prefix + "CMD", connect=True, auto_cb=False)
        if not ca.connect_channel(chid, timeout=TIMEOUT):
            return []
        return list(ca.get_enum_strings(chid) or [])

    def write_setpoints(self, values: np.ndarray, timeout: float = 10.0) -> bool:
        """Put all the corrector setpoints at once (the harness resetting the machine between runs)."""
        chids = [ca.create_channel(name, connect=True, auto_cb=False) for name in SETPOINTS]
        if not all(ca.connect_channel(chid, timeout=TIMEOUT) for chid in chids):
            return False
        batch = PutBatch(chids)
        return batch.put(values, timeout) and not batch.failed()

    def reconnect(self) -> None:
        """Forget every channel (after a server restarted on the same port)."""
        for obj in gc.get_objects():
            if isinstance(obj, epics.PV):
                obj.disconnect()
        ca.clear_cache()
