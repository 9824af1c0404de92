"""The processes a campaign runs: a CA repeater, the soft IOC and the tuning daemon, on loopback.

Every process gets its own free port (the repeater too, so beacons of a restarted IOC reach the
daemon's libca at once, as a control room's caRepeater makes them do) and runs in its own
session, so a signal meant for one never reaches the harness.  Logs go to files in the work
directory, never to a pipe (libca's repeater would hold a pipe open).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import psutil
import yaml

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from iocsim.testing.epics_base import epics_base_bin  # noqa: E402
from iocsim.testing.ports import free_port  # noqa: E402
from tuner.config import load_config  # noqa: E402
from tuner.daemon.devices import corrector_names, setpoint_names  # noqa: E402
from tuner.daemon.settings import daemon_settings  # noqa: E402
from tuner.testing.knobs import raw_knob_file  # noqa: E402

#: Error seed of the simulated ring in every campaign.
IOC_SEED = 3
#: Magnet ramp time and VBSM rate of the campaign IOC: fast runs.
SETTLE_TIME, VBSM_RATE = 0.02, 50.0
#: The daemon's put-completion timeout [s]; ``slow_completion`` ramps slower than this.
WRITE_TIMEOUT = 4.0  # at load 40 on 2 cores the caproto IOC has taken over 2 s to complete a put to every corrector
READY_TIMEOUT = 120.0
#: The campaign machine's corrector setpoint PVs and names: those of the packaged configuration's ring.
_MACHINE = daemon_settings(load_config(None))["machine"]
SETPOINTS, CORRECTORS = setpoint_names(_MACHINE), corrector_names(_MACHINE)
#: The campaign IOC's simulation-control prefix and VBSM PV (the packaged ``ioc.pv``).
SIM, VBSM = load_config(None)["ioc"]["pv"]["sim_prefix"], load_config(None)["ioc"]["pv"]["vbsm"]
#: The daemon's limits in the campaign configuration (the defaults of ``daemon.limits``) [PV units].
LIMITS = {"kicker": {"low": -1000.0, "high": 1000.0, "max_step": 50.0},
          "skew": {"low": -0.05, "high": 0.05, "max_step": 0.005}}


def limits_of(pv: str) -> dict[str, float]:
    """The daemon's limits of setpoint ``pv``."""
    return LIMITS["kicker" if ":VKICK:" in pv else "skew"]


@dataclass
class Ports:
    """Loopback ports of one campaign: IOC, daemon and CA repeater."""

    ioc: int
    daemon: int
    repeater: int

    @classmethod
    def free(cls) -> Ports:
        ports: list[int] = []
        while len(ports) < 3:
            if (port := free_port()) not in ports:
                ports.append(port)
        return cls(*ports)

    def client_env(self) -> dict[str, str]:
        """What a CA client of this campaign needs: both servers in its search list, our repeater."""
        return {"EPICS_CA_ADDR_LIST": f"127.0.0.1:{self.ioc} 127.0.0.1:{self.daemon}",
                "EPICS_CA_AUTO_ADDR_LIST": "NO", "EPICS_CA_REPEATER_PORT": str(self.repeater)}

    def server_env(self, port: int, search: list[int]) -> dict[str, str]:
        """Environment of a server on ``port`` that searches ``search`` as a client."""
        env = dict(os.environ)
        env.pop("TUNER_DATA_DIR", None)
        env.update(EPICS_CA_SERVER_PORT=str(port), EPICS_CAS_INTF_ADDR_LIST="127.0.0.1",
                   EPICS_CAS_AUTO_BEACON_ADDR_LIST="NO", EPICS_CAS_BEACON_ADDR_LIST="127.0.0.1",
                   EPICS_CAS_BEACON_PORT=str(self.repeater), EPICS_CA_REPEATER_PORT=str(self.repeater),
                   EPICS_CA_ADDR_LIST=" ".join(f"127.0.0.1:{p}" for p in search), EPICS_CA_AUTO_ADDR_LIST="NO",
                   OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        return env


class Proc:
    """A started process with its log file."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.args, self.log = args, log
        self.offset = 0
        if log.exists():  # a fresh file per start: a file-size limit on the process leaves its log writable
            log.rename(log.with_name(f"{log.stem}-{time.time_ns()}{log.suffix}"))
        with log.open("a") as out:
            self.popen = subprocess.Popen(args, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT,
                                          start_new_session=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def text(self) -> str:
        """What the process has logged since it started."""
        return self.log.read_text(errors="replace")[self.offset:]

    def wait_for(self, text: str, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.text():
            if not self.alive():
                raise RuntimeError(f"{self.args[2:4]} exited ({self.popen.returncode}) before {text!r}:\n"
                                   f"{self.text()[-3000:]}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {text!r} within {timeout} s in {self.log}")
            time.sleep(0.05)

    def signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, sig)

    def stop(self, timeout: float = 15.0) -> int | None:
        """SIGTERM, then SIGKILL the process group if it lingers; the exit code."""
        if self.alive():
            self.signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.pid, signal.SIGKILL)
                self.popen.wait(5)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, signal.SIGKILL)  # children left behind (the IOC's model worker)
        return self.popen.returncode

    def resources(self) -> dict[str, int]:
        """Resident memory [bytes] and open file descriptors of the process and its children."""
        proc = psutil.Process(self.pid)
        family = [proc, *proc.children(recursive=True)]
        rss = fds = 0
        for member in family:
            with contextlib.suppress(psutil.Error):
                rss += member.memory_info().rss
                fds += member.num_fds()
        return {"rss": rss, "fds": fds}


def ioc_features() -> set[str]:
    """Which optional ``iocsim`` options this checkout has: ``server``, ``audit``, ``access``."""
    text = subprocess.run([sys.executable, "-m", "iocsim.cli", "--help"], cwd=ROOT, capture_output=True,
                          text=True, timeout=60).stdout
    return {name for name in ("server", "audit", "access") if f"--{name}" in text}


def daemon_config(work: Path, knob_file: Path, access: dict[str, list[str]] | None = None) -> Path:
    """A fast daemon configuration: short settle, small budgets (12 evaluations), 4 s write timeout."""
    config: dict[str, Any] = {"daemon": {
        "knob_file": str(knob_file), "data_dir": str(work / "runs"),
        "machine": {"write_timeout": WRITE_TIMEOUT, "connect_timeout": 3.0},
        "limits": LIMITS,
        "measure": {"settle_time": 0.02, "n_readings": 4, "min_good": 2},
        "watch": {"vbsm_max_age": 3.0},  # a loaded machine delays 50 Hz readings by a second or more
        "run": {"n_knobs": 4, "rcds_max_evals": 12, "ga_population": 4, "ga_generations": 3},
        "heartbeat_period": 0.2,
    }}
    if access:
        config["daemon"]["access"] = access
    path = work / "daemon.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


class Stack:
    """Repeater, IOC and daemon of one campaign (``server``: ``caproto`` or ``epics``).

    Args:
        work: directory for logs, the knob file, the run archives and the IOC audit.
        server: which IOC implementation serves the machine.
        ports: the campaign's ports.
        features: ``iocsim`` options available (:func:`ioc_features`).
        access: the daemon's ``access`` lists (None: this user on this host).
        ioc_cpu: the IOC's ``--cpu`` (None: unpinned).
    """

    def __init__(self, work: Path, server: str, ports: Ports, features: set[str],
                 access: dict[str, list[str]] | None = None, ioc_cpu: int | None = None) -> None:
        if server == "epics" and "server" not in features:
            raise NotImplementedError("iocsim has no --server option on this checkout (room epics)")
        self.work, self.server, self.ports, self.features = work, server, ports, features
        self.ioc_cpu = ioc_cpu
        work.mkdir(parents=True, exist_ok=True)
        self.audit = work / "audit.jsonl" if "audit" in features else None
        self.knob_file = raw_knob_file(work / "raw-knobs.npz")
        self.config = daemon_config(work, self.knob_file, access)
        self.data_dir = work / "runs"
        self.repeater: Proc | None = None
        self.ioc: Proc | None = None
        self.daemon: Proc | None = None
        self.token = ""

    def start(self) -> Stack:
        self.start_repeater()
        self.start_ioc()
        self.start_daemon()
        return self

    def start_repeater(self) -> None:
        env = dict(os.environ, EPICS_CA_REPEATER_PORT=str(self.ports.repeater))
        self.repeater = Proc([str(epics_base_bin("caRepeater"))], env, self.work / "repeater.log")

    def start_ioc(self, extra: list[str] | None = None) -> None:
        self.token = uuid.uuid4().hex
        args = [sys.executable, "-m", "iocsim.cli", "--seed", str(IOC_SEED), "--settle-time", str(SETTLE_TIME),
                "--rate", str(VBSM_RATE), "--token", self.token, "--parent-pid", str(os.getpid())]
        if self.server == "epics":
            args += ["--server", "epics"]
        if self.audit is not None:
            args += ["--audit", str(self.audit)]
        if self.ioc_cpu is not None:
            args += ["--cpu", str(self.ioc_cpu)]
        args += extra or []
        self.ioc = Proc(args, self.ports.server_env(self.ports.ioc, [self.ports.ioc]), self.work / "ioc.log")
        self.ioc.wait_for("iocsim ready", READY_TIMEOUT)

    def start_daemon(self) -> None:
        args = [sys.executable, "-m", "tuner.daemon", "--config", str(self.config)]
        self.daemon = Proc(args, self.ports.server_env(self.ports.daemon, [self.ports.ioc]), self.work / "daemon.log")
        self.daemon.wait_for("tuner.daemon INFO ready", READY_TIMEOUT)

    def restart_ioc(self, sig: int = signal.SIGKILL, down: float = 0.0) -> None:
        """Kill the IOC with ``sig``, wait ``down`` seconds, start it again on the same port."""
        self.ioc.signal(sig)
        self.ioc.popen.wait(15)
        self.ioc.stop()
        time.sleep(down)
        self.start_ioc()

    def kill_daemon(self, sig: int, timeout: float = 20.0) -> int | None:
        """Send ``sig`` to the daemon and wait for it to exit; its exit code (None: it did not exit)."""
        self.daemon.signal(sig)
        try:
            return self.daemon.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def close(self) -> None:
        for proc in (self.daemon, self.ioc, self.repeater):
            if proc is not None:
                proc.stop()
