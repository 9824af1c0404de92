"""The daemon's own control PVs (prefix ``TUNER:`` by default), served with caproto.

Writes from operators are validated here, on the server's event loop: a bad
value, a parameter change while a run is active, or a command the state
machine refuses is rejected (the client sees a put failure) and the reason
goes to ``TUNER:MSG``.  Accepted commands are queued for the worker thread
with a snapshot of the run parameters; the worker publishes progress back
through :meth:`ControlServer.publish`, which is thread-safe.
"""

from __future__ import annotations

import asyncio
import queue
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from caproto import AccessRights, ChannelChar, ChannelDouble, ChannelEnum, ChannelInteger, ChannelString

from tuner.daemon.core import ACTIVE_STATES, Command, Event, State, allowed, refusal

TEXT_LENGTH = 1024
WAVEFORM_LENGTH = 4096


@dataclass(frozen=True)
class Param:
    """One run parameter PV: suffix, key in the run settings, type and allowed range."""

    suffix: str
    key: str
    kind: type
    low: float
    high: float
    units: str = ""
    length: int = 1


def run_params(vbsm_units: str, bpm_units: str, n_bpms: int) -> tuple[Param, ...]:
    """The run parameter PVs, in panel order."""
    return (
        Param("NKNOBS", "n_knobs", int, 1, 81),
        Param("RCDS:STEP", "rcds_step", float, 0.01, 10.0),
        Param("RCDS:RANGE", "rcds_range", float, 0.1, 50.0),
        Param("RCDS:MAXEVAL", "rcds_max_evals", int, 5, 100000),
        Param("GA:POP", "ga_population", int, 4, 500),
        Param("GA:NGEN", "ga_generations", int, 1, 1000),
        Param("GA:RESAMPLE", "ga_resample", int, 0, 1000),
        Param("GA:BOUND", "ga_bound", float, 0.1, 50.0),
        Param("MEAS:NREAD", "n_readings", int, 1, 100),
        Param("MEAS:WINDOW", "window", float, 0.0, 1.0e4, vbsm_units),
        Param("MEAS:MINGOOD", "min_good", int, 1, 100),
        Param("MEAS:SETTLE", "settle_time", float, 0.0, 60.0, "s"),
        Param("ORBIT:TARGET", "orbit_target", float, -100.0, 100.0, bpm_units, n_bpms),
    )


class Access:
    """Optional allow-list of client hosts and users for writes (empty list = anyone)."""

    def __init__(self, hosts: Sequence[str], users: Sequence[str]) -> None:
        self.hosts = set(hosts)
        self.users = set(users)

    def rights(self, hostname: str, username: str) -> AccessRights:
        """READ for everyone; WRITE only for allowed hosts and users."""
        if (self.hosts and hostname not in self.hosts) or (self.users and username not in self.users):
            return AccessRights.READ
        return AccessRights.READ | AccessRights.WRITE


class _Guarded:
    """Mixin: writes pass through ``hook`` (which may raise) and the access allow-list."""

    def __init__(self, *, hook: Callable[[Any, Any], Any] | None, access: Access | None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._hook = hook
        self._access = access

    def check_access(self, hostname: str, username: str) -> AccessRights:
        if self._hook is None:
            return AccessRights.READ
        return self._access.rights(hostname, username) if self._access else AccessRights.READ | AccessRights.WRITE

    async def verify_value(self, data: Any) -> Any:
        data = await super().verify_value(data)
        if self._hook is not None:
            data = await self._hook(self, data)
        return data


class GuardedDouble(_Guarded, ChannelDouble):
    """A double (or double waveform) PV."""


class GuardedInteger(_Guarded, ChannelInteger):
    """A long integer PV."""


class GuardedEnum(_Guarded, ChannelEnum):
    """An enum PV; hooks receive the state name."""


class GuardedString(_Guarded, ChannelString):
    """A short (40-character) string PV."""


class GuardedText(_Guarded, ChannelChar):
    """A long string as a char waveform."""


class Refused(ValueError):
    """A write refused by the daemon; the message is also posted to MSG."""


class ControlServer:
    """Builds the control pvdb and connects it to the worker.

    Args:
        settings: the checked ``daemon`` settings.
        commands: queue the worker reads ``(Command, params)`` pairs from.
        interrupt: set on PAUSE/ABORT so the worker cuts waits short.
        check_knob_file: validates a knob file path, raising ValueError with the reason.
    """

    def __init__(
        self,
        settings: Mapping[str, Any],
        commands: queue.Queue,
        interrupt: threading.Event,
        check_knob_file: Callable[[str], int],
    ) -> None:
        self.prefix = settings["prefix"]
        self.commands = commands
        self.interrupt = interrupt
        self.check_knob_file = check_knob_file
        self.state = State.IDLE
        self.max_knobs = 0
        self.knobs_ready = False
        machine, run, measure = settings["machine"], settings["run"], settings["measure"]
        self.params = run_params(machine["vbsm_units"], machine["bpm_units"], len(machine["undulator_bpms"]))
        defaults = {**run, **measure}
        access = Access(settings["access"]["hosts"], settings["access"]["users"])
        vbsm_units, bpm_units = machine["vbsm_units"], machine["bpm_units"]
        self.pvdb: dict[str, Any] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._updates: asyncio.Queue | None = None

        def add(suffix: str, channel: Any) -> None:
            self.pvdb[self.prefix + suffix] = channel

        add("CMD", GuardedEnum(value="START", enum_strings=[c.name for c in Command], hook=self._on_cmd, access=access))
        add("ALGO", GuardedEnum(value=run["algorithm"], enum_strings=["RCDS", "GA"], hook=self._on_param, access=access))
        add("STATE", GuardedEnum(value="IDLE", enum_strings=[s.name for s in State], hook=None, access=None))
        add("MSG", GuardedText(value="starting", max_length=TEXT_LENGTH, string_encoding="utf-8", hook=None, access=None))
        add("HEARTBEAT", GuardedInteger(value=0, hook=None, access=None))
        add("KNOBFILE", GuardedText(value=settings["knob_file"] or "", max_length=TEXT_LENGTH,
                                    string_encoding="utf-8", hook=self._on_param, access=access))
        for p in self.params:
            value = defaults[p.key]
            if p.kind is int:
                add(p.suffix, GuardedInteger(value=int(value), units=p.units, hook=self._on_param, access=access))
            else:
                add(p.suffix, GuardedDouble(value=value if p.length == 1 else [float(v) for v in value],
                                            max_length=p.length if p.length > 1 else None, units=p.units,
                                            precision=4, hook=self._on_param, access=access))
        progress_int = ("NEVAL", "NPLAN", "GA:GEN", "FAULTS")
        for suffix in progress_int:
            add(suffix, GuardedInteger(value=0, hook=None, access=None))
        for suffix, units in (("PERCENT", "%"), ("ELAPSED", "s"), ("INITIAL", vbsm_units), ("BEST", vbsm_units),
                              ("FINAL", vbsm_units), ("GA:EPS", "")):
            add(suffix, GuardedDouble(value=float("nan") if units == vbsm_units else 0.0, units=units, precision=3,
                                      hook=None, access=None))
        for suffix, units in (("KNOBS", "knob"), ("HIST:N", ""), ("HIST:SIGY", vbsm_units),
                              ("GA:FRONT:SIGY", vbsm_units), ("GA:FRONT:ORBIT", f"{bpm_units}^2")):
            add(suffix, GuardedDouble(value=[], max_length=WAVEFORM_LENGTH, units=units, precision=4,
                                      hook=None, access=None))
        add("RUNID", GuardedString(value="", hook=None, access=None))
        add("ARCHIVE", GuardedText(value="", max_length=TEXT_LENGTH, string_encoding="utf-8", hook=None, access=None))
        add("KNOBSRC", GuardedText(value="", max_length=TEXT_LENGTH, string_encoding="utf-8", hook=None, access=None))

    def pv(self, suffix: str) -> Any:
        """The channel named ``prefix + suffix``."""
        return self.pvdb[self.prefix + suffix]

    # -- worker side (any thread) ----------------------------------------------
    def publish(self, **values: Any) -> None:
        """Post PV updates by suffix (``STATE=State.RUNNING, MSG="..."``); thread-safe."""
        if self._loop is None:
            raise RuntimeError("control server not started")
        self._loop.call_soon_threadsafe(self._updates.put_nowait, values)

    # -- server side -----------------------------------------------------------
    async def run_updates(self) -> None:
        """Apply published updates forever (run as a task on the loop given to :meth:`bind`)."""
        while True:
            values = await self._updates.get()
            for key, value in values.items():
                await self._apply(key, value)

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """Attach to the server's loop before any worker publishes."""
        self._loop = loop
        self._updates = asyncio.Queue()

    async def _apply(self, key: str, value: Any) -> None:
        if key == "_knobs_ready":
            self.knobs_ready, self.max_knobs = True, int(value)
            return
        if key == "STATE":
            self.state = State(value)
            value = self.state.name
        elif isinstance(value, np.ndarray):
            value = value.astype(float).tolist()
        elif isinstance(value, np.generic):
            value = value.item()
        if key == "MSG":
            value = str(value)[: TEXT_LENGTH - 1]
        await self.pv(key).write(value, verify_value=False)

    async def _say(self, text: str) -> None:
        await self.pv("MSG").write(text[: TEXT_LENGTH - 1], verify_value=False)

    async def _on_cmd(self, channel: Any, value: str) -> str:
        try:
            command = self._check_cmd(value)
        except Refused as exc:
            await self._say(str(exc))
            raise
        if command in (Command.PAUSE, Command.ABORT):
            self.interrupt.set()
        self.commands.put((command, self.snapshot()))
        await self._say(f"{command.name} accepted")
        return value

    async def _on_param(self, channel: Any, value: Any) -> Any:
        suffix = next(k for k, v in self.pvdb.items() if v is channel)[len(self.prefix):]
        try:
            note = self._check_param(suffix, value)
        except Refused as exc:
            await self._say(str(exc))
            raise
        await self._say(note)
        return value

    def _check_cmd(self, value: str) -> Command:
        command = Command[value]
        event = Event.from_command(command)
        if command is Command.START and not self.knobs_ready:
            raise Refused("START refused: the knobs are not ready yet (see TUNER:KNOBSRC)")
        if not allowed(self.state, event):
            raise Refused(refusal(self.state, event))
        return command

    def _check_param(self, suffix: str, value: Any) -> str:
        """Raise :class:`Refused` unless ``value`` is acceptable for ``suffix``; return a note for MSG."""
        if self.state in ACTIVE_STATES:
            raise Refused(f"{self.prefix}{suffix} refused: parameters are frozen while a run is {self.state.name}")
        if suffix == "KNOBFILE":
            path = str(value).strip()
            if path:
                try:
                    n = self.check_knob_file(path)
                except (OSError, ValueError) as exc:
                    raise Refused(f"{self.prefix}KNOBFILE refused: {exc}") from exc
                return f"knob file set to {path} ({n} knobs); it is used from the next START"
            return "knob file cleared: the knobs built at start-up are used"
        if suffix == "ALGO":
            return f"algorithm set to {value}"
        param = next(p for p in self.params if p.suffix == suffix)
        values = np.atleast_1d(np.asarray(value, dtype=float))
        name = self.prefix + suffix
        if values.size != param.length:
            raise Refused(f"{name} refused: needs {param.length} value(s), got {values.size}")
        if not np.all(np.isfinite(values)):
            raise Refused(f"{name} refused: value must be finite")
        if param.kind is int and not np.all(values == np.round(values)):
            raise Refused(f"{name} refused: must be an integer")
        if np.any(values < param.low) or np.any(values > param.high):
            raise Refused(f"{name} refused: {value} is outside [{param.low:g}, {param.high:g}] {param.units}".rstrip())
        if suffix == "NKNOBS" and self.max_knobs and values[0] > self.max_knobs:
            raise Refused(f"{name} refused: only {self.max_knobs} knobs are loaded")
        current = self.snapshot()
        if suffix == "MEAS:MINGOOD" and values[0] > current["n_readings"]:
            raise Refused(f"{name} refused: {int(values[0])} is more than MEAS:NREAD ({current['n_readings']})")
        if suffix == "MEAS:NREAD" and values[0] < current["min_good"]:
            raise Refused(f"{name} refused: {int(values[0])} is less than MEAS:MINGOOD ({current['min_good']})")
        return f"{name} set to {value}"

    def snapshot(self) -> dict[str, Any]:
        """Current values of the run parameters, keyed like the ``daemon.run`` / ``measure`` settings."""
        values: dict[str, Any] = {"algorithm": self.pv("ALGO").value, "knob_file": str(self.pv("KNOBFILE").value)}
        for p in self.params:
            raw = self.pv(p.suffix).value
            if p.length > 1:
                values[p.key] = [float(v) for v in raw]
            else:
                values[p.key] = int(raw) if p.kind is int else float(raw)
        return values


def knob_file_checker(n_correctors: int) -> Callable[[str], int]:
    """A validator for KNOBFILE writes: the file loads and covers ``n_correctors`` correctors."""

    def check(path: str) -> int:
        from tuner.knobs import KnobSet

        if not Path(path).is_file():
            raise ValueError(f"no such file: {path}")
        knobs = KnobSet.load(path)
        if len(knobs.corrector_names) != n_correctors:
            raise ValueError(f"{path} has {len(knobs.corrector_names)} correctors, the machine has {n_correctors}")
        return len(knobs.eigenvalues)

    return check
