"""Bad input for the tuner: its configuration sections, broken knob files, bad control-PV values.

:func:`tuner_sections` gives each of the tuner's configuration sections with its defaults and
checker, for :func:`ringconfig.fuzz.check_case`.  :func:`knob_file_cases` writes broken copies of a
knob file; :meth:`~tuner.knobs.KnobSet.load` must refuse each with a KnobFileError naming the file
(:func:`check_knob_case`).  :data:`BAD_VALUES` are writes a run-parameter PV must refuse
(:func:`bad_for` moves a number its range admits above the range).
"""

from __future__ import annotations

import functools
import json
import zipfile
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

#: Values written to the run-parameter PVs, each bad for every parameter (after :func:`bad_for`).
BAD_VALUES: tuple[Any, ...] = (float("nan"), float("inf"), float("-inf"), 1e300, -1e300, -1.0, -1e6, 1e9, 0.5,
                               "abc", "", "1e400", [], [1.0, 2.0], [1.0] * 7, [float("nan")] * 3)


def tuner_sections() -> dict[str, tuple[Mapping[str, Any], Callable[[dict[str, Any]], Any]]]:
    """Section name -> (defaults, checker of a section mapping), for the tuner's sections."""
    from tuner.algorithms.config import DEFAULTS as ALGORITHMS
    from tuner.algorithms.config import algorithm_settings
    from tuner.daemon.settings import daemon_settings
    from tuner.daemon.settings import defaults as daemon_defaults
    from tuner.knobs.settings import DEFAULTS as KNOBS
    from tuner.knobs.settings import knob_settings
    from tuner.studies.settings import DEFAULTS as STUDIES
    from tuner.studies.settings import study_settings

    return {
        "daemon": (daemon_defaults(), lambda s: daemon_settings({"daemon": s})),
        "algorithms": (ALGORITHMS, algorithm_settings),
        "knobs": (KNOBS, lambda s: knob_settings({"knobs": s})),
        "studies": (STUDIES, lambda s: study_settings({"studies": s})),
    }


def knob_file_cases(good: Path, out: Path) -> Iterator[tuple[str, Path]]:
    """Broken copies of the knob file ``good``, written under ``out``: (what is wrong, path)."""
    raw = good.read_bytes()
    for fraction in (0.0, 0.1, 0.5, 0.9, 0.999):
        path = out / f"truncated-{fraction}.npz"
        path.write_bytes(raw[: int(len(raw) * fraction)])
        yield f"truncated to {fraction:.1%}", path
    with np.load(good, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    meta = json.loads(str(arrays["metadata"]))

    def write(tag: str, arrays_: dict[str, Any], meta_: dict[str, Any] | str) -> Path:
        path = out / f"{tag}.npz"
        text = meta_ if isinstance(meta_, str) else json.dumps(meta_)
        np.savez(path, **{**arrays_, "metadata": np.array(text)})
        return path

    for key in ("vectors", "eigenvalues", "scales", "k15"):
        bad = {**arrays, key: np.where(np.arange(arrays[key].size).reshape(arrays[key].shape) == 0, np.nan,
                                       arrays[key])}
        yield f"NaN in {key}", write(f"nan-{key}", bad, meta)
    names = list(meta["corrector_names"])
    yield "a corrector renamed", write("renamed", arrays, {**meta, "corrector_names": ["VKICK99", *names[1:]]})
    yield "correctors in another order", write("swapped", arrays,
                                               {**meta, "corrector_names": [names[1], names[0], *names[2:]]})
    fewer = {**arrays, "vectors": arrays["vectors"][:-1], "scales": arrays["scales"][:-1]}
    if "hessian" in arrays:
        fewer["hessian"] = arrays["hessian"][:-1, :-1]
    if "phases" in arrays:
        fewer["phases"] = arrays["phases"][:-1]
    yield "one corrector fewer", write("fewer", fewer, {**meta, "corrector_names": names[:-1],
                                                        "corrector_units": meta["corrector_units"][:-1]})
    yield "metadata not JSON", write("badmeta", arrays, "{not json")
    yield "another format version", write("version", arrays, {**meta, "format_version": 999})
    yield "no vectors", write("novectors", {k: v for k, v in arrays.items() if k != "vectors"}, meta)
    text = out / "text.npz"
    text.write_text("not a knob file\n")
    yield "a text file", text
    zipped = out / "empty-zip.npz"
    with zipfile.ZipFile(zipped, "w"):
        pass
    yield "an empty zip", zipped


def check_knob_case(path: Path, corrector_names: list[str]) -> tuple[str, str]:
    """Load a broken knob file: ``("refused", msg)`` for a KnobFileError naming the file, else
    ``("accepted", "")``, ``("unnamed", msg)`` or ``("crash", "Type: msg")``."""
    from tuner.knobs import KnobSet
    from tuner.knobs.knobfile import KnobFileError

    try:
        KnobSet.load(path, corrector_names)
    except KnobFileError as exc:
        return ("refused" if str(path) in str(exc) else "unnamed"), str(exc)
    except Exception as exc:  # noqa: BLE001 - anything but a KnobFileError is what the fuzz looks for
        return "crash", f"{type(exc).__name__}: {exc}"
    return "accepted", ""


@functools.lru_cache(maxsize=1)
def _packaged_params() -> dict[str, Any]:
    """The run parameters of the packaged configuration by suffix (resolving its ring takes seconds)."""
    from tuner.daemon.pv_schema import machine_params
    from tuner.daemon.settings import daemon_settings

    return {p.suffix: p for p in machine_params(daemon_settings(None)["machine"])}


def bad_for(suffix: str, value: Any) -> Any:
    """``value``, or for a real run parameter whose range admits it, a number above that range."""
    param = _packaged_params().get(suffix)
    if param is not None and param.kind is float and isinstance(value, float) and param.low <= value <= param.high:
        return 10.0 * param.high
    return value
