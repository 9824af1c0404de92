"""The ``ioc`` section of the configuration: PV names, units, limits, rates.

Every key has a default here, so an empty section works.  PV name templates
are Python format strings with the fields ``n``, the 1-based index of the
device within its role (``SR:VKICK:{n:02d}:SP`` gives ``SR:VKICK:05:SP``),
and ``name``, the device's element name in the ring model.  Their defaults are
the packaged configuration's ``ioc.pv`` (the machine's names are written there
only).
Magnet limits and values on the PVs are in operator units (``egu``); the
ring works in SI units, converted with :data:`UNIT_SCALES`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from ringmodel.vbsm import DEFAULTS as VBSM_NOISE_DEFAULTS
from ringconfig import ConfigError, check_keys, load_config

#: SI value of one operator unit, for the units a PV may be given.
UNIT_SCALES: dict[str, float] = {
    "rad": 1.0,
    "mrad": 1e-3,
    "urad": 1e-6,
    "1/m": 1.0,
    "m": 1.0,
    "mm": 1e-3,
    "um": 1e-6,
}

_MAGNET_DEFAULTS = {"egu": "", "precision": 3, "drvl": 0.0, "drvh": 0.0}

DEFAULTS: dict[str, Any] = {
    "settle_time": 0.5,
    "vbsm_rate": 10.0,
    "orbit_rate": 5.0,
    "beam_current": 200.0,
    "current_noise": 0.05,
    "pv": dict(load_config(None)["ioc"]["pv"]),
    "kickers": {**_MAGNET_DEFAULTS, "egu": "urad", "precision": 3, "drvl": -2000.0, "drvh": 2000.0},
    "skew_quads": {**_MAGNET_DEFAULTS, "egu": "1/m", "precision": 6, "drvl": -0.05, "drvh": 0.05},
    "bpm": {"egu": "mm", "precision": 4},
    "vbsm": {"egu": "um", "precision": 2},
    "vbsm_noise": dict(VBSM_NOISE_DEFAULTS),
}


@dataclass(frozen=True)
class MagnetFamily:
    """PV layout of one magnet family (kickers or skew quads)."""

    sp: str
    rb: str
    egu: str
    precision: int
    drvl: float
    drvh: float

    @property
    def scale(self) -> float:
        """SI value of one operator unit."""
        return UNIT_SCALES[self.egu]

    def sp_name(self, n: int, name: str = "") -> str:
        """Setpoint PV of the ``n``-th magnet (1-based), element ``name``."""
        return self.sp.format(n=n, name=name)

    def rb_name(self, n: int, name: str = "") -> str:
        """Readback PV of the ``n``-th magnet (1-based), element ``name``."""
        return self.rb.format(n=n, name=name)


@dataclass(frozen=True)
class IocSettings:
    """Checked contents of the ``ioc`` section (see :data:`DEFAULTS`)."""

    settle_time: float
    vbsm_rate: float
    orbit_rate: float
    beam_current: float
    current_noise: float
    pv: dict[str, str]
    kickers: MagnetFamily
    skew_quads: MagnetFamily
    bpm: dict[str, Any]
    vbsm: dict[str, Any]
    vbsm_noise: dict[str, float]

    def sim(self, suffix: str) -> str:
        """Name of a simulation-control PV, e.g. ``sim("TOKEN")``."""
        return self.pv["sim_prefix"] + suffix

    def bpm_name(self, n: int, name: str = "") -> str:
        """PV of the ``n``-th ring BPM (1-based), element ``name``."""
        return self.pv["bpm"].format(n=n, name=name)

    def undulator_bpm_name(self, n: int, name: str = "") -> str:
        """PV of the ``n``-th undulator BPM (1-based), element ``name``."""
        return self.pv["undulator_bpm"].format(n=n, name=name)

    def device_pv_names(self, kickers: Sequence[str], skews: Sequence[str], bpms: Sequence[str],
                        undulator_bpms: Sequence[str]) -> dict[str, list[str]]:
        """Every device PV for the ring's device names, by role; refuses templates giving one name twice.

        Raises:
            ConfigError: two devices get the same PV name (the template lacks ``{n}`` or ``{name}`` where
                names repeat), or a device PV equals a fixed one.
        """
        out = {
            "kicker_sp": [self.kickers.sp_name(i + 1, n) for i, n in enumerate(kickers)],
            "kicker_rb": [self.kickers.rb_name(i + 1, n) for i, n in enumerate(kickers)],
            "skew_sp": [self.skew_quads.sp_name(i + 1, n) for i, n in enumerate(skews)],
            "skew_rb": [self.skew_quads.rb_name(i + 1, n) for i, n in enumerate(skews)],
            "bpm": [self.bpm_name(i + 1, n) for i, n in enumerate(bpms)],
            "undulator_bpm": [self.undulator_bpm_name(i + 1, n) for i, n in enumerate(undulator_bpms)],
        }
        seen: dict[str, str] = {self.pv["vbsm"]: "vbsm", self.pv["current"]: "current"}
        for key, names in out.items():
            for name in names:
                if name in seen:
                    raise ConfigError(f"ioc.pv.{key} gives the PV name {name!r} twice (also from ioc.pv.{seen[name]}): "
                                      "use {n} or {name} in the templates so every device has its own PV")
                seen[name] = key
        return out


def _number(where: str, value: Any, low: float | None = None, high: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ConfigError(f"{where} must be finite, got {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        raise ConfigError(f"{where} = {value!r} is outside [{low}, {high}]")
    return float(value)


def _egu(where: str, value: Any) -> str:
    if value not in UNIT_SCALES:
        raise ConfigError(f"{where} = {value!r} is not a supported unit; known: {sorted(UNIT_SCALES)}")
    return value


def _template(where: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where} must be a non-empty string, got {value!r}")
    try:
        value.format(n=1, name="X")
    except (KeyError, IndexError, ValueError) as exc:
        raise ConfigError(f"{where} = {value!r} is not a valid name template with fields {{n}} and {{name}}: "
                          f"{exc}") from exc
    return value


def _family(where: str, values: Mapping[str, Any], sp: str, rb: str) -> MagnetFamily:
    drvl = _number(f"{where}.drvl", values["drvl"])
    drvh = _number(f"{where}.drvh", values["drvh"])
    if not drvl < drvh:
        raise ConfigError(f"{where}: drvl ({drvl}) must be below drvh ({drvh})")
    return MagnetFamily(
        sp=sp,
        rb=rb,
        egu=_egu(f"{where}.egu", values["egu"]),
        precision=int(_number(f"{where}.precision", values["precision"], 0, 12)),
        drvl=drvl,
        drvh=drvh,
    )


def load_settings(section: Mapping[str, Any] | None) -> IocSettings:
    """Check the ``ioc`` section and return it as :class:`IocSettings`.

    Raises:
        ConfigError: an unknown key or a bad value, named in the message.
    """
    values = check_keys(section or {}, DEFAULTS, "ioc")
    pv = {key: _template(f"ioc.pv.{key}", value) for key, value in values["pv"].items()}
    for key in ("bpm", "vbsm"):
        _egu(f"ioc.{key}.egu", values[key]["egu"])
        _number(f"ioc.{key}.precision", values[key]["precision"], 0, 12)
    return IocSettings(
        settle_time=_number("ioc.settle_time", values["settle_time"], 0.0, 600.0),
        vbsm_rate=_number("ioc.vbsm_rate", values["vbsm_rate"], 0.01, 1000.0),
        orbit_rate=_number("ioc.orbit_rate", values["orbit_rate"], 0.01, 1000.0),
        beam_current=_number("ioc.beam_current", values["beam_current"], 0.0),
        current_noise=_number("ioc.current_noise", values["current_noise"], 0.0),
        pv=pv,
        kickers=_family("ioc.kickers", values["kickers"], pv["kicker_sp"], pv["kicker_rb"]),
        skew_quads=_family("ioc.skew_quads", values["skew_quads"], pv["skew_sp"], pv["skew_rb"]),
        bpm=dict(values["bpm"]),
        vbsm=dict(values["vbsm"]),
        vbsm_noise=dict(values["vbsm_noise"]),
    )
