"""The ``studies:`` section of the configuration: defaults and checking.

Every key has its default here, so an empty section works; unknown keys are
refused with an error naming them.  Gene half-widths are in *scaled units*
of the knobs (``knobs.families.*.scale``): the knobs are orthonormal there,
so a box of the same half-width is comparable for knobs and raw magnets.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from tuner.config import ConfigError, check_keys, load_config

#: Gene sets of the GA study, in the paper's table order.
GENE_SETS = ("knobs8", "mixed8", "knobs16", "knobs81", "magnets81")

#: Defaults of the ``studies:`` section.
DEFAULTS: dict[str, Any] = {
    "out_dir": "data/studies",
    "seed": 2024,
    # Knobs come from this separate model lattice (never one being tuned).
    "model_seed": 10000,
    "knob_count": {
        "lattices": 20,
        "first_lattice": 1,
        "states": ["uncorrected", "corrected"],
        # One-dimensional search along knob j within +-min(half_width_k15 * k15_j, max_half_width).
        "half_width_k15": 3.0,
        "max_half_width": 10.0,
        "xatol": 1.0e-3,
    },
    "ga_genes": {
        "lattices": 20,
        "first_lattice": 1,
        "state": "uncorrected",
        "gene_sets": list(GENE_SETS),
        # Narrow search box: every gene within +-half_width scaled units; wide = wide_factor times that.
        "half_width": 3.0,
        "ranges": {"narrow": 1.0, "wide": 10.0},
        "population": 30,
        "generations": 30,
        # Objectives measured with VBSM noise and the averaging rule (ioc.vbsm_noise, algorithms.measurement).
        "noise": True,
    },
    "surrogate": {
        # flag: lift the surrogate's range limits and flag trials that leave them;
        # relinearise: re-linearise on the full ring whenever a point leaves them (slow).
        "validity": "flag",
    },
}

MODELS = ("surrogate", "full")
VALIDITY = ("flag", "relinearise")
STATES = ("uncorrected", "corrected")


def study_settings(config: Mapping[str, Any] | str | None = None) -> dict[str, Any]:
    """The ``studies`` section merged over :data:`DEFAULTS`, with values checked.

    Args:
        config: a configuration path, mapping of sections, or ``None`` (packaged file).

    Raises:
        ConfigError: an unknown key or an out-of-range value, named with its dotted path.
    """
    section = load_config(config)["studies"]
    s = check_keys(section, DEFAULTS, "studies")
    for study in ("knob_count", "ga_genes"):
        sub = s[study]
        for key in ("lattices", "first_lattice"):
            _positive_int(sub[key], f"studies.{study}.{key}", minimum=1 if key == "lattices" else 0)
    kc, ga = s["knob_count"], s["ga_genes"]
    bad = [x for x in kc["states"] if x not in STATES]
    if bad or not kc["states"]:
        raise ConfigError(f"studies.knob_count.states must be a non-empty subset of {list(STATES)}, got {kc['states']}")
    if ga["state"] not in STATES:
        raise ConfigError(f"studies.ga_genes.state must be one of {list(STATES)}, got {ga['state']!r}")
    bad = [g for g in ga["gene_sets"] if g not in GENE_SETS]
    if bad or len(ga["gene_sets"]) < 2 or len(set(ga["gene_sets"])) != len(ga["gene_sets"]):
        raise ConfigError(f"studies.ga_genes.gene_sets must be at least two distinct of {list(GENE_SETS)}, "
                          f"got {ga['gene_sets']}")
    for key in ("population", "generations"):
        _positive_int(ga[key], f"studies.ga_genes.{key}", minimum=2 if key == "population" else 1)
    for where, value in (("knob_count.half_width_k15", kc["half_width_k15"]),
                         ("knob_count.max_half_width", kc["max_half_width"]), ("knob_count.xatol", kc["xatol"]),
                         ("ga_genes.half_width", ga["half_width"]), *((f"ga_genes.ranges.{k}", v)
                                                                        for k, v in ga["ranges"].items())):
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
            raise ConfigError(f"studies.{where} must be a positive number, got {value!r}")
    if not ga["ranges"]:
        raise ConfigError("studies.ga_genes.ranges must name at least one range factor")
    if s["surrogate"]["validity"] not in VALIDITY:
        raise ConfigError(f"studies.surrogate.validity must be one of {list(VALIDITY)}, "
                          f"got {s['surrogate']['validity']!r}")
    _positive_int(s["seed"], "studies.seed", minimum=0)
    _positive_int(s["model_seed"], "studies.model_seed", minimum=0)
    return s


def _positive_int(value: Any, where: str, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{where} must be an integer >= {minimum}, got {value!r}")
