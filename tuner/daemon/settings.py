"""The ``daemon:`` section of the configuration, checked against the packaged defaults.

PV values are in the units the PVs use (operator units); each ``*_scale`` key
converts one PV unit to SI (e.g. ``kicker_scale: 1.0e-6`` for urad -> rad).
The daemon writes only the setpoint PVs built from ``machine``.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tuner.algorithms.chain import parse_stages
from tuner.config import DEFAULT_CONFIG_PATH, ConfigError, check_keys, load_config
from tuner.daemon.devices import resolve_devices

def defaults() -> dict[str, Any]:
    """The ``daemon:`` section of the packaged configuration: every key, with its default.

    It is the only source of the daemon's defaults; a site file is checked against it
    (unknown keys refused, kinds as here).
    """
    return load_config(DEFAULT_CONFIG_PATH)["daemon"]


#: The algorithms a run may use (the states of ``TUNER:ALGO``, in order).
ALGORITHMS = ("RCDS", "GA", "BO", "SCAN", "CHAIN")
ON_FINISH = ("best", "keep")
MODEL_STATES = ("uncorrected", "corrected", "ideal")
ON_ABORT = ("restore", "keep", "best")
#: The states of ``TUNER:BO:PRIOR``: BO without a prior, or with the knob set's model Hessian of the squared beam size.
BO_PRIORS = ("NONE", "MODEL")
#: The highest Channel Access priority (``CA_PROTO_PRIORITY_MAX``; 0 is the lowest and every client's default).
CA_PRIORITY_MAX = 99


def daemon_settings(config: Mapping[str, Any] | str | None = None) -> dict[str, Any]:
    """Return the checked ``daemon:`` section merged over the packaged :func:`defaults`.

    Args:
        config: a whole configuration (path, mapping or ``None`` for the packaged file).

    Raises:
        ConfigError: an unknown key or a value of the wrong kind, named by its dotted path.
    """
    whole = load_config(config)
    section = whole["daemon"]
    known = defaults()
    merged = copy.deepcopy(check_keys(section, known, "daemon"))
    for group in ("machine", "watch", "measure", "run", "model"):
        for key, value in merged[group].items():
            default = known[group][key]
            if isinstance(default, float) and not _number(value):
                raise ConfigError(f"daemon.{group}.{key} must be a finite number, got {value!r}")
            if isinstance(default, int) and not isinstance(default, bool) and not _integer(value):
                raise ConfigError(f"daemon.{group}.{key} must be an integer, got {value!r}")
    resolve_devices(merged["machine"], whole)
    for family in ("kicker", "skew"):
        lim = merged["limits"][family]
        if not all(_number(lim[k]) for k in lim) or not lim["low"] < lim["high"] or lim["max_step"] <= 0:
            raise ConfigError(f"daemon.limits.{family} needs finite low < high and max_step > 0, got {lim}")
    for key in ("heartbeat_period", "display_period"):
        if not _number(merged[key]) or merged[key] <= 0:
            raise ConfigError(f"daemon.{key} must be a positive number of seconds, got {merged[key]!r}")
    if not Path(merged["data_dir"]).expanduser().is_absolute():
        raise ConfigError(f"daemon.data_dir must be an absolute path or start with ~ (a relative one would "
                          f"depend on the directory the daemon is started from), got {merged['data_dir']!r}")
    if not 0 <= merged["machine"]["ca_priority"] <= CA_PRIORITY_MAX:
        raise ConfigError(f"daemon.machine.ca_priority must be a Channel Access priority from 0 to {CA_PRIORITY_MAX}, "
                          f"got {merged['machine']['ca_priority']!r}")
    pva = merged["pva"]
    if not isinstance(pva["enabled"], bool) or not _integer(pva["port"]) or not 1 <= pva["port"] <= 65535:
        raise ConfigError(f"daemon.pva needs enabled true or false and a TCP port from 1 to 65535, got {pva}")
    model = merged["model"]
    if model["state"] not in MODEL_STATES or model["seed"] < 0 or model["count"] < 1:
        raise ConfigError(f"daemon.model needs seed >= 0, state in {MODEL_STATES} and count >= 1, got {model}")
    if merged["watch"]["vbsm_alarm"] not in ("MAJOR", "INVALID"):
        raise ConfigError(f"daemon.watch.vbsm_alarm must be MAJOR or INVALID, got {merged['watch']['vbsm_alarm']!r}")
    run = merged["run"]
    if run["algorithm"] not in ALGORITHMS:
        raise ConfigError(f"daemon.run.algorithm must be one of {ALGORITHMS}, got {run['algorithm']!r}")
    if run["on_finish"] not in ON_FINISH:
        raise ConfigError(f"daemon.run.on_finish must be one of {ON_FINISH}, got {run['on_finish']!r}")
    if run["on_abort"] not in ON_ABORT:
        raise ConfigError(f"daemon.run.on_abort must be one of {ON_ABORT}, got {run['on_abort']!r}")
    if run["bo_prior"] not in BO_PRIORS:
        raise ConfigError(f"daemon.run.bo_prior must be one of {BO_PRIORS}, got {run['bo_prior']!r}")
    try:
        parse_stages(run["chain"])
    except ValueError as exc:
        raise ConfigError(f"daemon.run.chain: {exc}") from None
    if run["max_size_ratio"] <= 1.0:
        raise ConfigError(f"daemon.run.max_size_ratio must be above 1 (a multiple of the initial beam size), got "
                          f"{run['max_size_ratio']!r}")
    if run["seed"] is not None and not (_integer(run["seed"]) and 0 <= run["seed"] < 2**32):
        raise ConfigError(f"daemon.run.seed must be null (from the clock) or an integer from 0 to 2**32 - 1, "
                          f"got {run['seed']!r}")
    if len(run["orbit_target"]) != len(merged["machine"]["undulator_bpms"]):
        raise ConfigError("daemon.run.orbit_target needs one value per daemon.machine.undulator_bpms entry")
    return merged


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _integer(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)
