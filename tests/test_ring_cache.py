"""The model cache (:mod:`ringmodel.cache`): processes asking for one entry at once compute it once."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from pathlib import Path

from ringmodel.cache import cached


def _ask(cache: Path, log: Path, computing, second_asks, second: bool) -> None:
    os.environ["TUNER_CACHE_DIR"] = str(cache)

    def compute() -> int:
        with log.open("a") as f:
            f.write(f"{os.getpid()}\n")
        computing.set()
        if not second:
            assert second_asks.wait(60)
            time.sleep(0.5)  # the second process asks meanwhile: it must wait for this entry, not compute it
        return 42

    if second:
        second_asks.set()
    assert cached("test", "entry", compute) == 42


def test_an_entry_asked_for_by_two_processes_at_once_is_computed_once(tmp_path):
    context = mp.get_context("spawn")
    computing, second_asks = context.Event(), context.Event()
    log = tmp_path / "computed"
    first = context.Process(target=_ask, args=(tmp_path / "cache", log, computing, second_asks, False))
    first.start()
    assert computing.wait(60), "the first process did not start computing"
    second = context.Process(target=_ask, args=(tmp_path / "cache", log, computing, second_asks, True))
    second.start()
    for p in (first, second):
        p.join(60)
        assert p.exitcode == 0
    assert len(log.read_text().splitlines()) == 1
