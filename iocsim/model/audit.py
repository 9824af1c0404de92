"""The IOC-side audit of setpoint writes (``iocsim --audit FILE``).

One JSON object per line, appended and flushed as each write is decided::

    {"time": "2026-12-17T09:41:07.512331Z", "server": "epics", "pv": "SR:VKICK:05:SP",
     "asked": 2500.0, "held": 2000.0, "user": "tuner", "host": "ctrl1",
     "accepted": true, "reason": "clamped to DRVH 2000"}

``asked`` is the value the client sent (``null`` if it was not a number),
``held`` the setpoint the IOC holds once the write is processed; ``reason``
is empty for a write held as asked.  A field a server cannot know is
``null``.
"""

from __future__ import annotations

import json
import math
import threading
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, TextIO


def _number(value: Any) -> float | None:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def _shown(value: Any) -> Any:
    """A value for JSON: a finite number, or its text (``nan``, ``inf``, a string)."""
    number = _number(value)
    if number is not None:
        return number
    return None if value is None else str(value)


def clamp_reason(asked: Any, held: float, low: float, high: float) -> str:
    """Why an accepted write is held at ``held`` rather than ``asked`` (empty when held as asked)."""
    number = _number(asked)
    if number is not None and number == held:
        return ""
    if held == high and (number is None or number > high):
        return f"clamped to DRVH {high:g}"
    if held == low and (number is None or number < low):
        return f"clamped to DRVL {low:g}"
    return f"held {held:g}, not the value asked"


class AuditLog:
    """Appends audit lines to a file; safe to call from any thread.

    Raises:
        OSError: the file cannot be opened for appending.
    """

    def __init__(self, path: str | Path, server: str) -> None:
        self.path = Path(path)
        self.server = server
        self._lock = threading.Lock()
        self._file: TextIO = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 (closed by close())

    def write(self, *, pv: str, asked: Any, held: Any, user: str | None, host: str | None,
              accepted: bool, reason: str) -> None:
        """Append the line of one write."""
        line = json.dumps({
            "time": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
            "server": self.server, "pv": pv, "asked": _shown(asked), "held": _shown(held),
            "user": user, "host": host, "accepted": accepted, "reason": reason,
        })
        with self._lock:
            self._file.write(line + "\n")
            self._file.flush()

    def close(self) -> None:
        """Close the file."""
        with self._lock:
            self._file.close()
