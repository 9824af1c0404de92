"""A small on-disk cache for deterministic, slow-to-compute model data.

Entries live in ``TUNER_CACHE_DIR`` (default ``~/.cache/tuner``), named by a
hash of their key and of the ``ringmodel`` sources (:func:`source_fingerprint`),
so a change to the model code never reuses an old entry; writes are
atomic (temporary file, then rename), so concurrent processes never read a
half-written entry, and an entry is computed under an exclusive lock on its own
lock file, so processes asking for it at the same time compute it once (the
others wait and read it).  An unreadable entry is simply recomputed.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import importlib
import os
import pickle
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


@functools.lru_cache(maxsize=8)
def source_fingerprint(*packages: str) -> str:
    """Hex SHA-256 of every ``*.py`` file directly in the named packages (their subpackages excluded)."""
    digest = hashlib.sha256()
    for name in packages:
        directory = Path(importlib.import_module(name).__file__).parent
        for path in sorted(directory.glob("*.py")):
            digest.update(f"{name}/{path.name}".encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def cache_dir() -> Path:
    """The cache directory (not created)."""
    return Path(os.environ.get("TUNER_CACHE_DIR") or Path.home() / ".cache" / "tuner")


def cached(kind: str, key: str, compute: Callable[[], T]) -> T:
    """Return the cached value for (``kind``, ``key``), computing and storing it if absent."""
    digest = hashlib.sha256(f"{source_fingerprint('ringmodel')}|{kind}|{key}".encode()).hexdigest()[:20]
    path = cache_dir() / f"{kind}_{digest}.pickle"
    found, value = _load(path)
    if found:
        return value
    with _locked(path.with_name(f"{path.name}.lock")):
        found, value = _load(path)  # computed by another process while this one waited
        if found:
            return value
        value = compute()
        _store(path, value)
    return value


def _load(path: Path) -> tuple[bool, Any]:
    """(True, the entry) or (False, None) when it is absent or unreadable."""
    try:
        with path.open("rb") as f:
            return True, pickle.load(f)
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError):
        return False, None


@contextlib.contextmanager
def _locked(lock: Path) -> Iterator[None]:
    """Hold an exclusive lock on the file ``lock`` (none when the cache directory is not writable)."""
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        handle = lock.open("a")
    except OSError:
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield


def _store(path: Path, value: Any) -> None:
    """Write the entry atomically; a cache that cannot be written is no error."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        with tmp.open("wb") as f:
            pickle.dump(value, f)
        os.replace(tmp, path)
    except OSError:
        pass
