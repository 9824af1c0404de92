"""The soft IOC: the simulated ring's magnets, monitors and simulation controls as PVs.

:class:`SimIOC` builds the PV database from the ``ioc`` settings and the
ring's device names, and runs the background tasks: magnet ramps, physics
recomputation (in the model's worker process), the beam-size monitor, the
orbit, the beam current and the heartbeat.  Values on PVs are in operator
units (see each PV's EGU); everything behind them is SI.

A VBSM reading is published only while no recomputation is pending or
running, so the first reading timestamped after a put completes reflects the
settled magnets.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import numpy as np
from caproto import AlarmSeverity, AlarmStatus, ChannelData, SkipWrite

from iocsim.ioc.channels import (
    HookedDouble,
    HookedEnum,
    HookedString,
    ReadOnlyDouble,
    ReadOnlyInteger,
    ReadOnlyString,
    ReadOnlyText,
)
from iocsim.ioc.faults import Faults, KickerDrift
from iocsim.ioc.magnets import MagnetBank
from iocsim.ioc.model import ModelWorker, Snapshot
from iocsim.ioc.settings import UNIT_SCALES, IocSettings
from iocsim.vbsm import VBSMNoise

#: Readback update period while magnets ramp [s].
RAMP_TICK = 0.05
#: Recomputation period while the machine drifts [s].
DRIFT_TICK = 0.5
#: Beam current below which the current PV is in LOLO alarm [mA].
CURRENT_LOLO = 1.0
OFF_ON = ("OFF", "ON")
MESSAGE_LENGTH = 256


async def post(channel: ChannelData, value: Any, *, severity: AlarmSeverity = AlarmSeverity.NO_ALARM,
               status: AlarmStatus = AlarmStatus.NO_ALARM) -> None:
    """Publish a server-side value with an explicit alarm state and a fresh timestamp."""
    alarm = {}
    if channel.severity != severity or channel.status != status:
        alarm = {"severity": severity, "status": status}
    await channel.write(value, verify_value=False, timestamp=time.time(), **alarm)


class SimIOC:
    """The PV database and background tasks of the simulated ring.

    Args:
        model: the ring, built in its worker process.
        settings: the checked ``ioc`` section.
        seed: the ring's seed (also seeds every noise stream).
        state: the ring's starting state name.
        token: instance token published on ``SIM:TOKEN`` (at most 40 characters).
        settle_time: magnet ramp time [s]; ``None`` takes the settings'.
        vbsm_rate: beam-size update rate [Hz]; ``None`` takes the settings'.
    """

    def __init__(self, model: ModelWorker, settings: IocSettings, *, seed: int, state: str, token: str,
                 settle_time: float | None = None, vbsm_rate: float | None = None) -> None:
        if len(token) > 40:
            raise ValueError(f"token must be at most 40 characters, got {len(token)}")
        self.settings = settings
        layout = model.layout
        self.names = layout.corrector_names
        n_kickers = len(layout.kicker_names)
        self.families = [settings.kickers] * n_kickers + [settings.skew_quads] * (len(self.names) - n_kickers)
        self.scales = np.array([family.scale for family in self.families])
        settle = settings.settle_time if settle_time is None else float(settle_time)
        self.vbsm_period = 1.0 / (settings.vbsm_rate if vbsm_rate is None else float(vbsm_rate))
        self.orbit_period = 1.0 / settings.orbit_rate
        self.bank = MagnetBank(layout.correctors, settle)
        self.faults = Faults()
        self.drift = KickerDrift(len(self.names), np.arange(len(self.names)) < n_kickers, seed)
        self.model = model
        self.noise = VBSMNoise(settings.vbsm_noise)
        self._vbsm_rng = np.random.default_rng([seed, 1])
        self._current_rng = np.random.default_rng([seed, 3])
        self._ramp_wake = asyncio.Event()
        self._published_rb = self.bank.output(time.monotonic()) / self.scales
        self.bpm_scale = UNIT_SCALES[settings.bpm["egu"]]
        self.vbsm_scale = UNIT_SCALES[settings.vbsm["egu"]]
        self.pvdb: dict[str, ChannelData] = {}
        self._build_magnets()
        self._build_monitors()
        self._build_sim(seed, state, token)

    # ----------------------------------------------------------------- PV database
    def _build_magnets(self) -> None:
        self.sp: list[HookedDouble] = []
        self.rb: list[ReadOnlyDouble] = []
        counters: dict[int, int] = {}
        for index, family in enumerate(self.families):
            n = counters[id(family)] = counters.get(id(family), 0) + 1
            value = float(self._published_rb[index])
            limits = {"units": family.egu, "precision": family.precision,
                      "upper_disp_limit": family.drvh, "lower_disp_limit": family.drvl}
            sp = HookedDouble(value=value, upper_ctrl_limit=family.drvh, lower_ctrl_limit=family.drvl,
                              label=family.sp_name(n), on_put=self._put_magnet(index),
                              on_reject=self.note, **limits)
            rb = ReadOnlyDouble(value=value, **limits)
            self.pvdb[family.sp_name(n)] = sp
            self.pvdb[family.rb_name(n)] = rb
            self.sp.append(sp)
            self.rb.append(rb)

    def _build_monitors(self) -> None:
        s = self.settings
        size = self.model.snapshot.beam_size / self.vbsm_scale
        self.vbsm = ReadOnlyDouble(value=size, units=s.vbsm["egu"], precision=s.vbsm["precision"],
                                   upper_disp_limit=200e-6 / self.vbsm_scale, lower_disp_limit=0.0)
        self.pvdb[s.pv["vbsm"]] = self.vbsm
        bpm_md = {"units": s.bpm["egu"], "precision": s.bpm["precision"],
                  "upper_disp_limit": 5e-3 / self.bpm_scale, "lower_disp_limit": -5e-3 / self.bpm_scale}
        bpms, undulator = self.model.read_orbit()
        self.bpms = [ReadOnlyDouble(value=float(v / self.bpm_scale), **bpm_md) for v in bpms]
        self.undulator_bpms = [ReadOnlyDouble(value=float(v / self.bpm_scale), **bpm_md) for v in undulator]
        self.pvdb.update({s.bpm_name(i + 1): ch for i, ch in enumerate(self.bpms)})
        self.pvdb.update({s.undulator_bpm_name(i + 1): ch for i, ch in enumerate(self.undulator_bpms)})
        self.current = ReadOnlyDouble(value=s.beam_current, units="mA", precision=2,
                                      upper_disp_limit=max(2 * s.beam_current, 1.0), lower_disp_limit=0.0,
                                      lower_alarm_limit=CURRENT_LOLO)
        self.pvdb[s.pv["current"]] = self.current

    def _build_sim(self, seed: int, state: str, token: str) -> None:
        s, hook = self.settings, {"on_reject": self.note}
        snap = self.model.snapshot
        self.sim = {
            "TOKEN": ReadOnlyString(value=token),
            "SEED": ReadOnlyInteger(value=seed),
            "STATE": ReadOnlyString(value=state),
            "HEARTBEAT": ReadOnlyInteger(value=0),
            "SIGY_TRUE": ReadOnlyDouble(value=snap.beam_size / self.vbsm_scale, units=s.vbsm["egu"],
                                        precision=s.vbsm["precision"] + 2),
            "EMITTANCE": ReadOnlyDouble(value=snap.emittance * 1e12, units="pm", precision=4),
            "UPDATES": ReadOnlyInteger(value=snap.count),
            "MESSAGE": ReadOnlyText(value="started", max_length=MESSAGE_LENGTH),
            "SETTLE_TIME": HookedDouble(value=self.bank.settle_time, units="s", precision=3,
                                        lower_ctrl_limit=0.0, upper_ctrl_limit=600.0,
                                        label=s.sim("SETTLE_TIME"), on_put=self._put_settle_time, **hook),
            "VBSM_RATE": HookedDouble(value=1.0 / self.vbsm_period, units="Hz", precision=2,
                                      lower_ctrl_limit=0.01, upper_ctrl_limit=1000.0,
                                      label=s.sim("VBSM_RATE"), on_put=self._put_vbsm_rate, **hook),
            "BEAM_LOSS": HookedEnum(value="OFF", enum_strings=OFF_ON, label=s.sim("BEAM_LOSS"),
                                    on_put=self._put_fault("beam_loss"), **hook),
            "VBSM_STALE": HookedEnum(value="OFF", enum_strings=OFF_ON, label=s.sim("VBSM_STALE"),
                                     on_put=self._put_fault("vbsm_stale"), **hook),
            "VBSM_NAN": HookedEnum(value="OFF", enum_strings=OFF_ON, label=s.sim("VBSM_NAN"),
                                   on_put=self._put_fault("vbsm_nan"), **hook),
            "STUCK_MAGNET": HookedString(value="", label=s.sim("STUCK_MAGNET"), on_put=self._put_stuck, **hook),
            "DRIFT_RATE": HookedDouble(value=0.0, units="urad/s", precision=4, lower_ctrl_limit=-100.0,
                                       upper_ctrl_limit=100.0, label=s.sim("DRIFT_RATE"),
                                       on_put=self._put_drift, **hook),
            "CLEAR_FAULTS": HookedEnum(value="IDLE", enum_strings=("IDLE", "CLEAR"), label=s.sim("CLEAR_FAULTS"),
                                       on_put=self._put_clear, **hook),
        }
        self.pvdb.update({s.sim(suffix): channel for suffix, channel in self.sim.items()})

    # ----------------------------------------------------------------- put hooks
    def note(self, message: str) -> None:
        """Show ``message`` on ``SIM:MESSAGE`` (failures are also reported to the client)."""
        asyncio.get_running_loop().create_task(post(self.sim["MESSAGE"], message[:MESSAGE_LENGTH - 1]))

    def _put_magnet(self, index: int):
        async def hook(channel: HookedDouble, value: float) -> Any:
            now = time.monotonic()
            self.bank.set(index, float(value) * self.scales[index], now)
            if self.bank.settle_deadline(index) <= now:  # no ramp: caproto posts the setpoint
                await self._publish_readback(index, now)
                self._request_model()
                return value
            await post(channel, float(value))
            self._ramp_wake.set()
            while (remaining := self.bank.settle_deadline(index) - time.monotonic()) > 0:
                await asyncio.sleep(remaining)
            await self._publish_readback(index, time.monotonic())
            self._request_model()
            return SkipWrite
        return hook

    async def _put_settle_time(self, channel: ChannelData, value: float) -> None:
        self.bank.settle_time = float(value)

    async def _put_vbsm_rate(self, channel: ChannelData, value: float) -> None:
        self.vbsm_period = 1.0 / float(value)

    def _put_fault(self, name: str):
        async def hook(channel: ChannelData, value: str) -> None:
            setattr(self.faults, name, value == "ON")
            await self._post_current()
        return hook

    async def _put_stuck(self, channel: ChannelData, value: str) -> None:
        name = value.strip()
        if name and name not in self.names:
            raise ValueError(f"no magnet named {name!r}; use a corrector name such as {self.names[0]!r} or ''")
        self.bank.stick(self.names.index(name) if name else None, time.monotonic())
        self._ramp_wake.set()

    async def _put_drift(self, channel: ChannelData, value: float) -> None:
        self.drift.set_rate(float(value) * 1e-6, time.monotonic())
        self._request_model()

    async def _put_clear(self, channel: ChannelData, value: str) -> Any:
        if value != "CLEAR":
            return None
        now = time.monotonic()
        self.faults.clear()
        self.bank.stick(None, now)
        self.drift.reset(now)
        for suffix, idle in (("BEAM_LOSS", "OFF"), ("VBSM_STALE", "OFF"), ("VBSM_NAN", "OFF"),
                             ("STUCK_MAGNET", ""), ("DRIFT_RATE", 0.0)):
            await post(self.sim[suffix], idle)
        self._ramp_wake.set()
        self._request_model()
        self.note("faults cleared")
        return SkipWrite

    # ----------------------------------------------------------------- background tasks
    def _request_model(self) -> None:
        self.model.request()

    def _magnet_values(self) -> np.ndarray:
        """What the magnets give the beam now [SI]: their outputs plus the drift."""
        now = time.monotonic()
        return self.bank.output(now) + self.drift.offset(now)

    async def _publish_readbacks(self) -> None:
        """Post the readbacks that changed."""
        values = self.bank.output(time.monotonic()) / self.scales
        for index, value in enumerate(values):
            await self._post_readback(index, float(value))

    async def _publish_readback(self, index: int, now: float) -> None:
        """Post the readback of magnet ``index`` if it changed (the scalar path of a setpoint write)."""
        await self._post_readback(index, self.bank.output_of(index, now) / float(self.scales[index]))

    async def _post_readback(self, index: int, value: float) -> None:
        if value != self._published_rb[index]:
            self._published_rb[index] = value
            await post(self.rb[index], value)

    async def _on_snapshot(self, snap: Snapshot) -> None:
        await post(self.sim["SIGY_TRUE"], snap.beam_size / self.vbsm_scale)
        await post(self.sim["EMITTANCE"], snap.emittance * 1e12)
        await post(self.sim["UPDATES"], snap.count)

    async def _ramp_loop(self) -> None:
        while True:
            await self._ramp_wake.wait()
            self._ramp_wake.clear()
            while True:
                await self._publish_readbacks()
                self._request_model()
                if not self.bank.ramping(time.monotonic()):
                    break
                await asyncio.sleep(RAMP_TICK)

    async def _drift_loop(self) -> None:
        while True:
            await asyncio.sleep(DRIFT_TICK)
            if self.drift.rate != 0.0:
                self._request_model()

    async def _vbsm_loop(self) -> None:
        next_time = time.monotonic()
        while True:
            next_time = max(next_time + self.vbsm_period, time.monotonic())
            await asyncio.sleep(next_time - time.monotonic())
            if self.faults.vbsm_stale or not self.model.idle:
                continue
            size = self.model.snapshot.beam_size
            if self.faults.beam_loss or not np.isfinite(size):
                await post(self.vbsm, float("nan"), severity=AlarmSeverity.INVALID_ALARM, status=AlarmStatus.READ)
            elif self.faults.vbsm_nan:
                await post(self.vbsm, float("nan"))
            else:
                reading = self.noise.sample(self._vbsm_rng, size, 1)[0]
                await post(self.vbsm, float(reading / self.vbsm_scale))

    async def _orbit_loop(self) -> None:
        while True:
            await asyncio.sleep(self.orbit_period)
            bpms, undulator = await self.model.orbit()
            invalid = self.faults.beam_loss
            alarm = ({"severity": AlarmSeverity.INVALID_ALARM, "status": AlarmStatus.READ} if invalid else {})
            for channels, values in ((self.bpms, bpms), (self.undulator_bpms, undulator)):
                for channel, value in zip(channels, values):
                    await post(channel, float("nan") if invalid else float(value / self.bpm_scale), **alarm)

    async def _heartbeat_loop(self) -> None:
        beats = 0
        while True:
            await asyncio.sleep(1.0)
            beats += 1
            await post(self.sim["HEARTBEAT"], beats)
            await self._post_current()

    async def _post_current(self) -> None:
        if self.faults.beam_loss:
            await post(self.current, 0.0, severity=AlarmSeverity.MAJOR_ALARM, status=AlarmStatus.LOLO)
        else:
            noise = self._current_rng.normal(0.0, self.settings.current_noise)
            await post(self.current, max(self.settings.beam_current + noise, 0.0))

    async def run(self) -> None:
        """Run every background task until cancelled."""
        tasks = [self.model.run(self._magnet_values, self._on_snapshot), self._ramp_loop(), self._drift_loop(),
                 self._vbsm_loop(), self._orbit_loop(), self._heartbeat_loop()]
        await asyncio.gather(*tasks)

    def close(self) -> None:
        """Stop the physics worker process."""
        self.model.close()
