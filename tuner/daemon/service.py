"""Start-up of the daemon: settings, knobs, the control PV server and the worker thread."""

from __future__ import annotations

import asyncio
import logging
import queue
import signal
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from caproto.asyncio.server import start_server

from tuner.config import load_config
from tuner.daemon.control import ControlServer, knob_file_checker
from tuner.daemon.journal import data_dir
from tuner.daemon.machine import Machine, corrector_names
from tuner.daemon.model_knobs import model_knobs
from tuner.daemon.runner import Runner
from tuner.daemon.settings import daemon_settings

log = logging.getLogger("tuner.daemon")


def knob_loader(settings: Mapping[str, Any], config: Mapping[str, Any], directory: Path):
    """A callable giving ``(KnobSet, description)``: the configured knob file, else knobs built
    from the model named in ``daemon.model`` (a misaligned model lattice, not the machine),
    cached under ``directory``."""
    names = corrector_names(settings["machine"])

    def load() -> tuple[Any, str]:
        if settings["knob_file"]:
            from tuner.knobs import KnobSet

            knobs = KnobSet.load(settings["knob_file"], names)
            return knobs, f"knobs from file {settings['knob_file']} ({knobs.count} knobs)"
        return model_knobs(settings["model"], config, names, directory)

    return load


async def _serve(settings: Mapping[str, Any], config: Mapping[str, Any], stop: threading.Event) -> None:
    commands: queue.Queue = queue.Queue()
    interrupt = threading.Event()
    names = corrector_names(settings["machine"])
    control = ControlServer(settings, commands, interrupt, knob_file_checker(len(names)))
    loop = asyncio.get_running_loop()
    control.bind(loop)
    machine = Machine(settings["machine"], settings["watch"], interrupt)
    directory = data_dir(settings["data_dir"])
    knobs = knob_loader(settings, config, directory)
    runner = Runner(settings, machine, knobs, control.publish, commands, directory)
    worker = threading.Thread(target=runner.serve, args=(stop,), name="tuner-worker", daemon=True)
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    updates = loop.create_task(control.run_updates())
    server = loop.create_task(start_server(control.pvdb))
    log.info("serving %d control PVs with prefix %s; run archives in %s", len(control.pvdb), control.prefix,
             directory)
    worker.start()
    while not stop.is_set():
        await asyncio.sleep(0.1)
        if server.done():
            break
    worker.join(timeout=10)
    for task in (server, updates):
        task.cancel()
    await asyncio.gather(server, updates, return_exceptions=True)


def run_daemon(config_path: str | Path | None = None) -> int:
    """Run the daemon until SIGINT/SIGTERM; returns the exit code."""
    config = load_config(config_path)
    settings = daemon_settings(config)
    stop = threading.Event()
    asyncio.run(_serve(settings, config, stop))
    return 0
