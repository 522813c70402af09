"""Farm processes for the farm benchmark: local farms of any shape, plain or TLS, and CPU meters.

`goral.farm.local.LocalFarm` starts the processes (the same ``python -m goral scheduler`` /
``worker`` commands a farm runs); a Cluster adds a client and times each start-up step.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import psutil

from goral.farm.local import LocalFarm
from goral.farm.runner import DaskRunner, check_workers
from goral.farm.security import security_for

START_TIMEOUT = 60.0


def write_certificates(folder: Path) -> Path:
    """A farm CA and role certificates in ``folder``, written by the ``farm-certs`` command."""
    subprocess.run([sys.executable, "-m", "goral", "farm-certs", str(folder)], check=True,
                   capture_output=True)
    return folder


class Cluster(LocalFarm):
    """A LocalFarm of ``workers`` processes × ``nthreads`` threads, with a client to it.

    Parameters
    ----------
    workers, nthreads : the shape
    tls_dir : certificates from farm-certs: everything speaks tls:// (None: tcp://)
    """

    def __init__(self, workers: int, nthreads: int = 1, tls_dir: Path | None = None,
                 memory_limit: str = "4GiB"):
        super().__init__(workers, memory_limit=memory_limit, nthreads=nthreads, tls_dir=tls_dir)
        self.tls_dir = tls_dir
        self.client = None
        self.startup: dict = {}

    @property
    def label(self) -> str:
        protocol = "tls" if self.tls_dir else "tcp"
        return f"{self.workers} proc × {self.nthreads} thr, {protocol}"

    def start(self) -> str:
        """Start the processes and connect a client; ``startup`` gets the seconds of each step."""
        from distributed import Client

        clock = time.perf_counter()
        address = super().start()
        scheduler_ready = time.perf_counter()
        security = None if self.tls_dir is None else security_for("client", self.tls_dir)
        self.client = Client(address, security=security, timeout=START_TIMEOUT, set_as_default=False)
        connected = time.perf_counter()
        self.client.wait_for_workers(self.workers, timeout=START_TIMEOUT)
        workers_ready = time.perf_counter()
        check_workers(self.client)
        checked = time.perf_counter()
        self.startup = {"scheduler_ready": scheduler_ready - clock, "client_connected": connected - clock,
                        "workers_ready": workers_ready - clock, "code_checked": checked - clock}
        return address

    def runner(self) -> DaskRunner:
        """A fresh runner: its own bake id, so no job key of an earlier bake is reused."""
        return DaskRunner(self.client, timeout=START_TIMEOUT)

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        super().close()


def farm_pids(client) -> dict[str, int]:
    """Process ids of a client's scheduler and workers (any farm, however it was started)."""
    pids = {"scheduler": client.run_on_scheduler(os.getpid)}
    for address, pid in sorted(client.run(os.getpid).items()):
        pids[f"worker {address}"] = pid
    return pids


class CpuMeter:
    """CPU seconds (user + system) used by named processes between start() and stop()."""

    def __init__(self, pids: dict[str, int]):
        self.processes = {name: psutil.Process(pid) for name, pid in pids.items()}
        self._start: dict[str, float] = {}

    def _now(self) -> dict[str, float]:
        now = {}
        for name, process in self.processes.items():
            try:
                times = process.cpu_times()
                now[name] = times.user + times.system
            except psutil.NoSuchProcess:
                now[name] = float("nan")
        return now

    def start(self) -> None:
        self._start = self._now()

    def stop(self) -> dict[str, float]:
        return {name: seconds - self._start[name] for name, seconds in self._now().items()}

