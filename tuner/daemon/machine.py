"""The accelerator seen over Channel Access: the daemon's channels to correctors, VBSM, undulator BPMs and
beam current.

:class:`Machine` connects the PVs named in the ``daemon.machine`` settings,
reads the VBSM (fresh readings only, by timestamp: :mod:`.vbsm_readings`), the
undulator BPMs and the beam current, writes corrector setpoints and believes a
write only when it reads it back, and watches for faults: beam loss, a stale,
NaN or out-of-range VBSM, a disconnected PV.  Values cross this boundary in PV
units, except :meth:`~Machine.read_vbsm` and :meth:`~Machine.undulator_orbit`
which return metres.  Create and use it from one worker thread.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Mapping
from typing import Any

import epics
import numpy as np
from epics import dbr

from tuner.daemon.ca_client import CA_ERRORS, ECA_DISCONN, ask_afresh, use_ca_priority
from tuner.daemon.devices import setpoint_names
from tuner.daemon.faults import Interrupted, MachineFault, ca_failure, name_list
from tuner.daemon.put_batch import PutBatch
from tuner.daemon.vbsm_readings import VbsmReadings

#: The least time between two fresh searches for one disconnected PV (:meth:`Machine.search_again`) [s].
SEARCH_AGAIN_AFTER = 1.0


class Machine:
    """Channel Access access to correctors, VBSM, undulator BPMs and beam current.

    Args:
        machine: the ``daemon.machine`` settings.
        watch: the ``daemon.watch`` settings (fault thresholds).
        interrupt: set by the control server when a command should cut waits short.
    """

    def __init__(self, machine: Mapping[str, Any], watch: Mapping[str, Any], interrupt: threading.Event) -> None:
        self.cfg = dict(machine)
        self.watch = dict(watch)
        self.interrupt = interrupt
        self.setpoint_pvs = setpoint_names(machine)
        self._vbsm = VbsmReadings(machine["vbsm"], self.watch, interrupt)
        self._pvs: dict[str, epics.PV] = {}
        self._searched: dict[str, float] = {}  # when each PV was last searched afresh [monotonic s]
        self._lost: set[str] = set()  # PVs whose connection dropped since the setpoints were last read
        self._lost_lock = threading.Lock()

    @property
    def tolerance(self) -> np.ndarray:
        """Largest difference between a setpoint written and the value the IOC holds [PV units]."""
        return np.array([self.cfg["kicker_tolerance"]] * self.cfg["kicker_count"]
                        + [self.cfg["skew_tolerance"]] * self.cfg["skew_count"])

    @property
    def scales(self) -> np.ndarray:
        """SI value of one PV unit for each setpoint (rad per kicker unit, 1/m per skew unit)."""
        return np.array(
            [self.cfg["kicker_scale"]] * self.cfg["kicker_count"] + [self.cfg["skew_scale"]] * self.cfg["skew_count"]
        )

    def connect(self) -> None:
        """Create the channels at the configured CA priority; they connect in the background (see
        :meth:`disconnected`).

        A thread without a CA context (the daemon's worker) joins the one libca was initialised
        with; a thread that already has one keeps it (libca refuses a second with ECA_ISATTACHED).
        """
        if not epics.ca.current_context():
            epics.ca.use_initial_context()
        use_ca_priority(self.cfg["ca_priority"])
        for name in [*self.setpoint_pvs, *self.cfg["undulator_bpms"], self.cfg["vbsm"], self.cfg["beam_current"]]:
            self._pvs[name] = self._channel(name)

    def _channel(self, name: str) -> epics.PV:
        if name == self.cfg["vbsm"]:
            return epics.PV(name, callback=self._vbsm.on_reading, auto_monitor=True,
                            connection_callback=self._on_connection)
        return epics.PV(name, auto_monitor=name == self.cfg["beam_current"], connection_callback=self._on_connection)

    def search_again(self) -> int:
        """Search afresh for the PVs disconnected now; return how many were.

        libca searches for a lost channel by itself, but with a back-off that grows while its IOC
        is away: without a caRepeater relaying the restarted IOC's beacons it finds the IOC tens
        of seconds late, a few channels at a time.  A channel made anew is searched at once.  A PV
        searched afresh less than :data:`SEARCH_AGAIN_AFTER` s ago is left to that search.
        """
        now = time.monotonic()
        names = [name for name in self.disconnected()
                 if now - self._searched.get(name, -math.inf) >= SEARCH_AGAIN_AFTER]
        for name in names:
            old = self._pvs[name]
            old.disconnect()
            epics.ca.clear_channel(old.chid)  # else pyepics hands the same lost channel back
            self._pvs[name] = self._channel(name)
            self._searched[name] = now
        return len(names)

    @property
    def n_pvs(self) -> int:
        """How many PVs the daemon uses."""
        return len(self._pvs)

    def disconnected(self) -> list[str]:
        """Names of the PVs not connected right now (all of them before :meth:`connect`)."""
        if not self._pvs:
            return [*self.setpoint_pvs, *self.cfg["undulator_bpms"], self.cfg["vbsm"], self.cfg["beam_current"]]
        return [name for name, pv in self._pvs.items() if not pv.connected]

    def close(self) -> None:
        """Disconnect all PVs."""
        for pv in self._pvs.values():
            pv.disconnect()
        self._pvs.clear()

    # -- reading ---------------------------------------------------------------
    def read_setpoints(self) -> np.ndarray:
        """The present corrector setpoints, read from the server (not a cache) [PV units].

        The gets are issued back to back and then collected, so their round trips overlap.
        """
        chids = [self._pvs[name].chid for name in self.setpoint_pvs]
        timeout = self.cfg["connect_timeout"]
        with self._lost_lock:  # from here on what the IOC holds is read, not assumed
            self._lost.clear()
        ask_afresh(chids)
        try:
            for chid in chids:
                epics.ca.get(chid, ftype=dbr.DOUBLE, wait=False)
            values = [epics.ca.get_complete(chid, ftype=dbr.DOUBLE, timeout=timeout) for chid in chids]
        except CA_ERRORS as exc:
            raise MachineFault(f"cannot read the setpoints: {ca_failure(exc)}") from exc
        missing = [name for name, value in zip(self.setpoint_pvs, values, strict=True) if value is None]
        if missing:
            raise MachineFault(f"cannot read {name_list(missing)}: disconnected or timed out")
        return np.array([float(np.ravel(v)[0]) for v in values])

    def undulator_orbit(self) -> np.ndarray:
        """Vertical orbit at the undulator BPMs [m]; a NaN reading is a :class:`MachineFault`."""
        names = self.cfg["undulator_bpms"]
        values = np.array([self._get(n) for n in names])
        bad = [n for n, v in zip(names, values, strict=True) if not np.isfinite(v)]
        if bad:
            raise MachineFault(f"undulator BPM reading is not finite: {name_list(bad)}")
        return values * self.cfg["bpm_scale"]

    def beam_current(self) -> float:
        """The stored beam current [PV units, e.g. mA]."""
        return self._get(self.cfg["beam_current"])

    def read_vbsm(self, n: int, interruptible: bool = True) -> np.ndarray:
        """Wait for ``n`` VBSM readings newer than this call and return them [m].

        Raises:
            MachineFault: no fresh reading in time (stale), or one is NaN or out of range.
            Interrupted: an operator command arrived while waiting.
        """
        return self._vbsm.read(n, interruptible) * self.cfg["vbsm_scale"]

    def check(self) -> None:
        """Raise :class:`MachineFault` if the beam is lost or a PV is disconnected."""
        lost = self.disconnected()
        if lost:
            raise MachineFault(f"{len(lost)} of {self.n_pvs} PVs disconnected: {name_list(lost)}")
        current = self._pvs[self.cfg["beam_current"]].value
        if current is None or not np.isfinite(current) or current < self.watch["min_current"]:
            shown = "none" if current is None else f"{float(current):g}"
            raise MachineFault(f"beam lost: current {shown} below {self.watch['min_current']:g}")

    def check_setting_kept(self) -> None:
        """Raise :class:`MachineFault` if a PV lost its connection since the setpoints were last read
        (:meth:`read_setpoints`, which every write ends with), even if it is back: the IOC may have
        restarted meanwhile and hold other setpoints than those read, so what was measured since is
        of a setting not known."""
        with self._lost_lock:
            lost = sorted(self._lost)
        if lost:
            raise MachineFault(f"{len(lost)} of {self.n_pvs} PVs disconnected and came back since the setpoints "
                               f"were last read: the IOC may have restarted with other setpoints, so the "
                               f"measurement is discarded: {name_list(lost)}")

    def check_vbsm(self) -> None:
        """Raise :class:`MachineFault` unless the VBSM's latest reading is fresh, finite and in range."""
        self._vbsm.check_latest()

    def drive_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Each setpoint's control limits as its IOC serves them (DRVL/DRVH of an ao record) [PV units];
        NaN where the IOC publishes none (both 0)."""
        low, high = [], []
        ask_afresh([self._pvs[name].chid for name in self.setpoint_pvs])
        for name in self.setpoint_pvs:
            try:
                ctrl = self._pvs[name].get_ctrlvars(timeout=self.cfg["connect_timeout"]) or {}
            except CA_ERRORS as exc:
                raise MachineFault(f"cannot read the control limits of {name}: {exc}") from exc
            lo, hi = ctrl.get("lower_ctrl_limit"), ctrl.get("upper_ctrl_limit")
            if lo is None or hi is None:
                raise MachineFault(f"cannot read the control limits of {name}: disconnected or timed out")
            unset = lo == hi == 0
            low.append(float("nan") if unset else float(lo))
            high.append(float("nan") if unset else float(hi))
        return np.array(low), np.array(high)

    # -- writing ---------------------------------------------------------------
    def write_setpoints(self, values: np.ndarray) -> None:
        """Write all setpoints, wait for every put to complete, and read back what the IOC holds [PV units].

        The caller has checked ``values`` against the limits (see ``safety``).  An EPICS ``ao`` record
        clamps a value beyond DRVL/DRVH and completes the put normally, so only the read-back shows it.

        Raises:
            MachineFault: a PV is disconnected or not writable for this client (access security),
                a put did not complete in time or was refused, or a setpoint holds another value
                than written (beyond the configured tolerance).
        """
        pvs = [self._pvs[name] for name in self.setpoint_pvs]
        lost = [pv.pvname for pv in pvs if not pv.connected]
        if lost:
            raise MachineFault(f"cannot write, {len(lost)} setpoint PV(s) disconnected: {name_list(lost)}")
        denied = [pv.pvname for pv in pvs if not pv.write_access]
        if denied:
            raise MachineFault(f"no write access (access security) to {len(denied)} setpoint PV(s): "
                               f"{name_list(denied)}")
        batch = PutBatch([pv.chid for pv in pvs])
        confirmed = batch.put(values, self.cfg["write_timeout"])
        lost = [pvs[i].pvname for i in batch.failed() if batch.status[i] == ECA_DISCONN]
        if lost:  # a lost connection is the cause to name, whatever else the batch shows
            raise MachineFault(f"{len(lost)} setpoint write(s) lost: disconnected from the IOC before they "
                               f"completed: {name_list(lost)}")
        if not confirmed:
            late = [pvs[i].pvname for i in batch.late()]
            gone = sum(not pvs[i].connected for i in batch.late())
            raise MachineFault(f"setpoint writes not confirmed within {self.cfg['write_timeout']} s: {name_list(late)}"
                               + (f" ({gone} of them disconnected)" if gone else ""))
        refused = [pvs[i].pvname for i in batch.failed()]
        if refused:
            raise MachineFault(f"the server refused {len(refused)} setpoint write(s): {name_list(refused)}")
        held = self.read_setpoints()
        off = np.flatnonzero(~(np.abs(held - values) <= self.tolerance))
        if off.size:
            i = int(off[0])
            raise MachineFault(f"{self.setpoint_pvs[i]} holds {held[i]:.6g} after a write of {values[i]:.6g} "
                               f"(tolerance {self.tolerance[i]:g}): the IOC clamped or changed it"
                               + (f"; {off.size - 1} more" if off.size > 1 else ""))

    def wait(self, seconds: float, interruptible: bool = True) -> None:
        """Sleep ``seconds``; if ``interruptible``, raise :class:`Interrupted` as soon as a command arrives."""
        if not interruptible:
            time.sleep(seconds)
        elif self.interrupt.wait(seconds):
            raise Interrupted("operator command")

    # -- internals -------------------------------------------------------------
    def _get(self, name: str) -> float:
        pv = self._pvs[name]
        ask_afresh([pv.chid])
        try:
            value = pv.get(use_monitor=False, timeout=self.cfg["connect_timeout"])
        except CA_ERRORS as exc:
            raise MachineFault(f"cannot read {name}: {ca_failure(exc)}") from exc
        if value is None:
            raise MachineFault(f"cannot read {name}: disconnected or timed out")
        return float(value)

    def _on_connection(self, pvname: str = "", conn: bool = True, **_: Any) -> None:
        if not conn:
            with self._lost_lock:
                self._lost.add(pvname)
