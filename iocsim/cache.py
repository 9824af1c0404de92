"""A small on-disk cache for deterministic, slow-to-compute model data.

Entries live in ``TUNER_CACHE_DIR`` (default ``~/.cache/tuner``), named by a
hash of everything they depend on, including the package version; writes are
atomic (temporary file, then rename), so concurrent test workers never read a
half-written entry.  An unreadable entry is simply recomputed.
"""

from __future__ import annotations

import hashlib
import os
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from . import __version__

T = TypeVar("T")


def cache_dir() -> Path:
    """The cache directory (not created)."""
    return Path(os.environ.get("TUNER_CACHE_DIR") or Path.home() / ".cache" / "tuner")


def cached(kind: str, key: str, compute: Callable[[], T]) -> T:
    """Return the cached value for (``kind``, ``key``), computing and storing it if absent."""
    digest = hashlib.sha256(f"{__version__}|{kind}|{key}".encode()).hexdigest()[:20]
    path = cache_dir() / f"{kind}_{digest}.pickle"
    try:
        with path.open("rb") as f:
            return pickle.load(f)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError):
        pass
    value = compute()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        with tmp.open("wb") as f:
            pickle.dump(value, f)
        os.replace(tmp, path)
    except OSError:
        pass
    return value
