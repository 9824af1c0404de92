"""Pipelined puts with completion callbacks to many double channels, straight through libca."""

from __future__ import annotations

import ctypes
import itertools
import threading
from collections.abc import Sequence
from typing import Any

import epics
from epics import dbr


class PutBatch:
    """Puts with completion callbacks to many double channels, issued back to back.

    pyepics' ``PV.put`` polls the CA client library for at least 0.1 ms after
    every put, which alone makes a pipelined put to every corrector take 15 ms or more.  Here the
    puts go to libca directly (``ca_array_put_callback``), are flushed once,
    and the completions are counted as libca delivers them, with the status the
    server returned: a write the server refused (e.g. beyond its drive limits)
    completes with a failure status, not silently.
    """

    def __init__(self, chids: Sequence[int]) -> None:
        self.chids = list(chids)
        self.status: list[int | None] = [None] * len(self.chids)
        self._left = 0
        self._round = 0
        self._done = threading.Event()

    def _completed(self, round_: int, index: int, status: int) -> None:
        if round_ != self._round:  # a late completion of an earlier, timed-out put
            return
        self.status[index] = status
        self._left -= 1
        if self._left == 0:
            self._done.set()

    def put(self, values: Sequence[float], timeout: float) -> bool:
        """Put ``values`` (one per channel) and wait for every completion; False if some did not come in time."""
        libca = epics.ca.initialize_libca() if epics.ca.libca is None else epics.ca.libca
        with _PUT_LOCK:
            self._round += 1
            self.status = [None] * len(self.chids)
            self._left = len(self.chids)
            self._done.clear()
        for index, (chid, value) in enumerate(zip(self.chids, values, strict=True)):
            token = next(_TOKENS)
            usr = ctypes.py_object(token)
            with _PUT_LOCK:
                _OUTSTANDING[token] = (self, self._round, index, usr)
            data = ctypes.c_double(float(value))
            code = libca.ca_array_put_callback(dbr.DOUBLE, 1, chid, ctypes.byref(data), _on_put_complete, usr)
            if code != dbr.ECA_NORMAL:
                with _PUT_LOCK:
                    _OUTSTANDING.pop(token, None)
                    self._completed(self._round, index, int(code))
        libca.ca_flush_io()
        with _PUT_LOCK:
            if self._left == 0:
                return True
        return self._done.wait(timeout)

    def failed(self) -> list[int]:
        """Indices of the channels whose last put completed with a failure status."""
        return [i for i, code in enumerate(self.status) if code is not None and code != dbr.ECA_NORMAL]

    def late(self) -> list[int]:
        """Indices of the channels whose last put has not completed."""
        return [i for i, code in enumerate(self.status) if code is None]


#: Outstanding puts by token, with their batch, round and channel index; an entry lives
#: until libca calls back, even after its batch timed out, so the callback never
#: meets a freed reference.
_OUTSTANDING: dict[int, tuple[PutBatch, int, int, ctypes.py_object]] = {}
_PUT_LOCK = threading.Lock()
_TOKENS = itertools.count()


@ctypes.CFUNCTYPE(None, dbr.event_handler_args)
def _on_put_complete(args: Any) -> None:
    """libca's put-completion callback (on a CA thread): record the status in its batch."""
    with _PUT_LOCK:
        entry = _OUTSTANDING.pop(args.usr, None)
        if entry is not None:
            batch, round_, index, _ = entry
            batch._completed(round_, index, int(args.status))

