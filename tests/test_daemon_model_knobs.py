"""The cache key of knobs built from the model: seed, state and the configuration that shapes them."""

from __future__ import annotations

from pathlib import Path

from tuner.config import load_config
from tuner.daemon.model_knobs import cache_path


def test_cache_file_is_keyed_by_model_and_shaping_configuration(tmp_path: Path):
    config = load_config(None)
    model = {"seed": 1000, "state": "corrected", "count": 8}
    path = cache_path(tmp_path, model, config)
    assert path.parent == tmp_path / "model-knobs" and path.name.startswith("model-s1000-corrected-")
    assert cache_path(tmp_path, {**model, "count": 16}, config) == path  # the count only subsets the set
    others = [
        cache_path(tmp_path, {**model, "seed": 1001}, config),
        cache_path(tmp_path, {**model, "state": "uncorrected"}, config),
        cache_path(tmp_path, model, {**config, "knobs": {**config["knobs"], "count": 4}}),
        cache_path(tmp_path, model, {**config, "ring": {"errors": {"seed_offset": 1}}}),
    ]
    assert len({path, *others}) == 5
    # sections that do not shape the knobs leave the key alone
    assert cache_path(tmp_path, model, {**config, "daemon": {"prefix": "X:"}}) == path
