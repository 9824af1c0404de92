"""The EPICS base server: the simulated machine as records of an EPICS 7 IOC (pythonSoftIOC).

Records are processed by EPICS base's C database and served by its CA
server (rsrv); only device support is Python.  Setpoints are ``ao`` records
with DRVL/DRVH from the configuration, so EPICS clamps a put beyond them and
holds the limit; ``SIM:SP_CLAMP`` narrows them around the present values.
Their puts are blocking: a put-callback completes when the magnet has
settled (with settle time 0, on EPICS' own thread as the put is processed).
Readbacks, the VBSM, the BPMs and the beam current are ``ai`` records whose
severity says what is wrong (INVALID when the beam is lost or the VBSM
invalid, MAJOR when a reading is out of range); a stale VBSM simply stops
being processed, so its timestamp stops.

Access security is EPICS's own: the policy is written as an ``.acf`` file
and loaded with ``asSetFilename`` before ``iocInit``.  The audit listens
through ``asTrapWriteRegisterListener`` (every WRITE rule is made a
TRAPWRITE one), which gives rsrv's user and host of each write.  Writes that
access security refuses never reach a listener: rsrv refuses them first, so
the audit cannot log them on this server.

One IOC per process: ``iocInit`` is process-global.
"""

from __future__ import annotations

import asyncio
import ctypes
import math
import os
import tempfile
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from epicscorelibs.ioc import dbCore
from softioc import builder, softioc

from iocsim.model.access import OPEN_POLICY, READONLY, SETPOINTS, SIMULATION, AccessPolicy
from iocsim.model.audit import AuditLog, clamp_reason
from iocsim.model.machine import (
    CLEAR_STATES,
    CURRENT_LOLO,
    FAULT_CONTROLS,
    MESSAGE_LENGTH,
    OFF_ON,
    SimMachine,
)
from iocsim.model.published import Alarm
from iocsim.model.server_base import MachineServer
from iocsim.servers.epics import priority, thread_states
from iocsim.servers.epics.dispatch import LoopDispatcher
from iocsim.servers.epics.trap_write import decode, register_listener


def _set(record: Any, value: float, alarm: Alarm) -> None:
    """Process input ``record`` with ``value`` and ``alarm``."""
    record.set(value, severity=int(alarm.severity), alarm=int(alarm.status))


class EpicsIOC(MachineServer):
    """EPICS records for every PV of the machine (see :class:`~iocsim.model.server_base.MachineServer`)."""

    def __init__(self, machine: SimMachine, policy: AccessPolicy = OPEN_POLICY, audit: AuditLog | None = None) -> None:
        super().__init__(machine, policy, audit)
        self.loop: asyncio.AbstractEventLoop | None = None
        self.names: list[str] = []
        self._rejected: dict[str, str] = {}
        self._setpoints: dict[str, tuple[Any, int]] = {}
        self._applying: deque[tuple[Callable[[float], Any], float]] = deque()  # completed puts the loop applies next
        self._build_magnets()
        self._build_monitors()
        self._build_sim()

    def _record(self, factory: Callable, name: str, **fields: Any) -> Any:
        self.names.append(name)
        return factory(name, **fields)

    @property
    def pv_count(self) -> int:
        """Number of records served."""
        return len(self.names)

    # ----------------------------------------------------------------- records
    def _build_magnets(self) -> None:
        m = self.machine
        self.sp, self.rb = [], []
        for index, ((sp_name, rb_name), family) in enumerate(zip(m.magnet_names(), m.families)):
            value = float(m.initial_readbacks[index])
            units = {"EGU": family.egu, "PREC": family.precision}
            sp = self._record(builder.aOut, sp_name, initial_value=value, DRVL=family.drvl, DRVH=family.drvh,
                              on_update=self._put_magnet(index), validate=self._finite(sp_name),
                              always_update=True, blocking=True, ASG=SETPOINTS, **units)
            rb = self._record(builder.aIn, rb_name, initial_value=value, LOPR=family.drvl, HOPR=family.drvh,
                              ASG=READONLY, **units)
            self._setpoints[sp_name] = (sp, index)
            self.sp.append(sp)
            self.rb.append(rb)

    def _build_monitors(self) -> None:
        m, s = self.machine, self.machine.settings
        vbsm = self._record(builder.aIn, s.pv["vbsm"], initial_value=m.model.snapshot.beam_size / m.vbsm_scale,
                            EGU=s.vbsm["egu"], PREC=s.vbsm["precision"], LOPR=0.0, HOPR=m.vbsm_high, ASG=READONLY)
        bpm = {"EGU": s.bpm["egu"], "PREC": s.bpm["precision"], "LOPR": -m.bpm_high, "HOPR": m.bpm_high,
               "ASG": READONLY}
        bpms, undulator = m.initial_orbit
        self.monitors: dict[str, list[Any]] = {
            "vbsm": [vbsm],
            "bpm": [self._record(builder.aIn, name, initial_value=float(v), **bpm)
                    for name, v in zip(m.device_pvs["bpm"], bpms)],
            "undulator_bpm": [self._record(builder.aIn, name, initial_value=float(v), **bpm)
                              for name, v in zip(m.device_pvs["undulator_bpm"], undulator)],
            "current": [self._record(builder.aIn, s.pv["current"], initial_value=s.beam_current, EGU="mA", PREC=2,
                                     LOPR=0.0, HOPR=max(2 * s.beam_current, 1.0), LOLO=CURRENT_LOLO,
                                     ASG=READONLY)],
        }

    def _build_sim(self) -> None:
        m, s = self.machine, self.machine.settings
        pvs = m.sim_pvs
        control = {"ASG": SIMULATION}

        def number(suffix: str, action: Callable[[float], None]) -> Any:
            # blocking: a put completes once the value is in effect, so a magnet put after it sees the
            # new settle time (a non-blocking record completed first, and the magnet put could still
            # find the old one: a ramp of 0.6 s completed in 1 ms in a CI run)
            pv = pvs[suffix]
            return self._record(builder.aOut, s.sim(suffix), initial_value=pv.initial, DRVL=pv.low, DRVH=pv.high,
                                EGU=pv.units, PREC=pv.precision, on_update=action, blocking=True, **control)

        def enum(suffix: str, states: tuple[str, str], action: Callable[[int], Any]) -> Any:
            # blocking: a put completes once the fault is in effect (as caproto's awaited hook does)
            return self._record(builder.boolOut, s.sim(suffix), initial_value=states.index(pvs[suffix].initial),
                                ZNAM=states[0], ONAM=states[1], on_update=action, blocking=True, **control)

        readonly = {"ASG": READONLY}
        self.sim_records: dict[str, Any] = {
            "TOKEN": self._record(builder.stringIn, s.sim("TOKEN"), initial_value=pvs["TOKEN"].initial, **readonly),
            "SEED": self._record(builder.longIn, s.sim("SEED"), initial_value=pvs["SEED"].initial, **readonly),
            "STATE": self._record(builder.stringIn, s.sim("STATE"), initial_value=pvs["STATE"].initial, **readonly),
            "HEARTBEAT": self._record(builder.longIn, s.sim("HEARTBEAT"), initial_value=0, **readonly),
            "SIGY_TRUE": self._record(builder.aIn, s.sim("SIGY_TRUE"), initial_value=pvs["SIGY_TRUE"].initial,
                                      EGU=pvs["SIGY_TRUE"].units, PREC=pvs["SIGY_TRUE"].precision, **readonly),
            "EMITTANCE": self._record(builder.aIn, s.sim("EMITTANCE"), initial_value=pvs["EMITTANCE"].initial,
                                      EGU="pm", PREC=4, **readonly),
            "UPDATES": self._record(builder.longIn, s.sim("UPDATES"), initial_value=pvs["UPDATES"].initial,
                                    **readonly),
            "MESSAGE": self._record(builder.longStringIn, s.sim("MESSAGE"), initial_value=pvs["MESSAGE"].initial,
                                    length=MESSAGE_LENGTH, **readonly),
            "SETTLE_TIME": number("SETTLE_TIME", m.set_settle_time),
            "VBSM_RATE": number("VBSM_RATE", m.set_vbsm_rate),
            **{suffix: enum(suffix, OFF_ON, self._put_fault(suffix)) for suffix in FAULT_CONTROLS},
            "STUCK_MAGNET": self._record(builder.stringOut, s.sim("STUCK_MAGNET"), initial_value="",
                                         on_update=m.set_stuck, validate=self._valid_stuck, **control),
            "DRIFT_RATE": number("DRIFT_RATE", m.set_drift),
            "CLEAR_FAULTS": enum("CLEAR_FAULTS", CLEAR_STATES, self._put_clear),
        }

    # ----------------------------------------------------------------- record callbacks
    def _note(self, message: str) -> None:
        """Show ``message`` on SIM:MESSAGE, from any thread."""
        self.loop.call_soon_threadsafe(self.machine.note, message)

    def _finite(self, name: str) -> Callable[[Any, float], bool]:
        def validate(record: Any, value: float) -> bool:
            if math.isfinite(value):
                return True
            reason = f"{name}: write of {value:g} rejected: setpoint must be finite"
            self._rejected[name] = reason
            self._note(reason)
            return False
        return validate

    def _valid_stuck(self, record: Any, value: str) -> bool:
        try:
            self.machine.check_stuck(value)
        except ValueError as exc:
            self._note(f"{self.machine.settings.sim('STUCK_MAGNET')}: write of {value!r} rejected: {exc}")
            return False
        return True

    def _put_magnet(self, index: int) -> Callable[[float], Any]:
        def update(value: float) -> Any:
            if self.machine.set_magnet(index, value):
                return self.machine.magnet_settled(index)  # the put completes when the magnet has settled
            change = self.machine.readback_change(index)  # no ramp: done now, no task needed
            if change is not None:
                _set(self.rb[index], *change)
            self.machine.model.request()
            return None

        def at_once(value: float) -> bool:
            """With no ramp (settle time 0) the magnet is where it was put at once: the put completes on
            EPICS' thread, and the loop applies it (readback, model request) next, in put order, a burst
            of puts in one pass.  A round trip through the loop per put made a put to every corrector take 2.5 times as long."""
            if self.machine.bank.settle_time > 0:
                return False
            self._applying.append((update, value))
            if len(self._applying) == 1:
                assert self.loop is not None
                self.loop.call_soon_threadsafe(self._apply_puts)
            return True

        update.at_once = at_once  # type: ignore[attr-defined]  (read by LoopDispatcher)
        return update

    def _apply_puts(self) -> None:
        """Apply the puts :meth:`_put_magnet`'s ``at_once`` completed, oldest first."""
        while self._applying:
            update, value = self._applying.popleft()
            update(value)

    def _put_fault(self, suffix: str) -> Callable[[int], Any]:
        async def update(value: int) -> None:
            await self.machine.set_fault(suffix, bool(value))
            if suffix == "SP_CLAMP":
                self._apply_drive_limits()
        return update

    def _apply_drive_limits(self) -> None:
        """Give every setpoint record the machine's DRVL/DRVH (narrowed while SIM:SP_CLAMP is on): EPICS
        base's ao record then clamps a put itself (it clamps only while DRVH > DRVL)."""
        for index, sp in enumerate(self.sp):
            low, high = self.machine.drive_limits(index)  # DRVL first: DRVH stays above it on the way
            sp.set_field("DRVL", repr(low))
            sp.set_field("DRVH", repr(high))

    async def _put_clear(self, value: int) -> None:
        if value:
            await self.machine.clear_faults()

    # ----------------------------------------------------------------- audit
    def _on_trap(self, pointer: Any, after: int) -> None:
        message = pointer.contents
        name = message.channel[0].decode(errors="replace")
        record, _, field = name.partition(".")
        if record not in self._setpoints:
            return
        if not after:
            self._pending[ctypes.addressof(message)] = decode(message)
            return
        asked = self._pending.pop(ctypes.addressof(message), None)
        sp, index = self._setpoints[record]
        user, host = (message.userid or b"").decode(), (message.hostid or b"").decode()
        rejected = self._rejected.pop(record, None)
        if field not in ("", "VAL"):
            self.audit.write(pv=name, asked=asked, held=None, user=user, host=host, accepted=True,
                             reason=f"field {field} written; its value held is not read here")
        elif rejected is not None:
            self.audit.write(pv=name, asked=asked, held=sp.get(), user=user, host=host, accepted=False,
                             reason=rejected)
        else:
            held = sp.get()
            self.audit.write(pv=name, asked=asked, held=held, user=user, host=host, accepted=True,
                             reason=clamp_reason(asked, held, *self.machine.drive_limits(index)))

    # ----------------------------------------------------------------- start
    def start(self, loop: asyncio.AbstractEventLoop, interfaces: Sequence[str]) -> None:
        """Load the records and access security and start the IOC (CA only) on ``loop``'s thread."""
        self.loop = loop
        fd, path = tempfile.mkstemp(prefix="iocsim-", suffix=".acf")
        with os.fdopen(fd, "w") as acf:
            acf.write(self.policy.to_acf(trapwrite=self.audit is not None))
        os.environ["EPICS_CAS_INTF_ADDR_LIST"] = " ".join(interfaces)
        dbCore.asSetFilename.argtypes = (ctypes.c_char_p,)
        dbCore.asSetFilename(path.encode())
        if self.audit is not None:
            self._pending: dict[int, Any] = {}
            self._listener = register_listener(self._on_trap)  # kept: libCom holds only the pointer
        builder.LoadDatabase()
        softioc.iocInit(LoopDispatcher(loop), enable_pva=False)
        thread_states.keep_on_callback_threads()
        if len(os.sched_getaffinity(0)) == 1:  # on one CPU (iocsim --cpu) the loop shares rsrv's (see priority)
            priority.run_loop_real_time()
        os.unlink(path)  # asInit has read it

    # ----------------------------------------------------------------- Publisher
    async def readback(self, index: int, value: float, alarm: Alarm) -> None:
        _set(self.rb[index], value, alarm)

    async def reading(self, name: str, values: Sequence[float], alarms: Sequence[Alarm]) -> None:
        for record, value, alarm in zip(self.monitors[name], values, alarms):
            _set(record, float(value), alarm)

    async def sim(self, suffix: str, value: Any) -> None:
        record = self.sim_records[suffix]
        if suffix in FAULT_CONTROLS:
            value = OFF_ON.index(value)
        elif suffix == "CLEAR_FAULTS":
            value = CLEAR_STATES.index(value)
        record.set(value)
        if suffix == "SP_CLAMP":  # CLEAR_FAULTS switched it off
            self._apply_drive_limits()
