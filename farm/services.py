"""The farm's long-running processes: a Dask scheduler and workers, started by ``goral``.

The process ``goral worker`` starts is the worker itself (no nanny child): stopping or
killing it loses exactly that worker, and any Python process that can import ``goral``
— a headless Blender included — can be one.
"""

from __future__ import annotations

import asyncio
import ctypes
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

# Job code runs numpy and LAPACK; one BLAS thread per worker keeps results identical
# whatever the number of workers, and leaves the cores to the workers themselves.
ONE_THREAD = {name: "1" for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
# Dask's statistical profiler samples every worker thread each 10 ms, and its system
# monitor wakes each process every 0.5 s; a farm's jobs are numpy and Embree kernels
# whose profiles tell an operator nothing, and on a machine whose cores all work the
# wake-ups come out of the jobs (a 2-worker form-factor stage took 1–8 % longer with
# both on over three probes, bench/farm_probes.py).
WORKER_TTL = "20s"
QUIET = {"distributed.worker.profile.enabled": False, "distributed.admin.system-monitor.interval": "2s"}
# The Dask settings of a scheduler that serves Goral, whoever starts it (`goral
# scheduler`, or a dask-jobqueue cluster on a head node: docs/farm.md). A bake copies
# its scene to every worker (DaskRunner._share), so that any of them can take the next
# job; the memory manager's ReduceReplicas would drop the copies. A worker whose
# heartbeats stop (stopped, or its machine gone) is dropped after WORKER_TTL rather
# than Dask's five minutes, and its jobs go to the others.
SCHEDULER_CONFIG = {"distributed.scheduler.active-memory-manager.policies": [],
                    "distributed.scheduler.worker-ttl": WORKER_TTL, **QUIET}
# A process of an on-demand farm (farm/local.py) reads its stdin, a pipe whose other end
# only its owner holds: at its end the owner is gone, however it ended (SIGKILL, the OOM
# killer), and the process closes. Past LIFELINE_GRACE it exits whatever it was doing;
# its scheduler waits up to LIFELINE_DRAIN for the workers to leave before it closes and
# removes the farm's folder, keys included, which nobody else would.
LIFELINE_GRACE = 20.0
LIFELINE_DRAIN = 5.0


def run_scheduler(host: str = "127.0.0.1", port: int = 8786, security=None, dashboard: bool = False,
                  address_file: Path | None = None, announce=print, lifeline: bool = False,
                  farm_folder: Path | None = None) -> None:
    """Run a scheduler until interrupted; writes its address to ``address_file`` once listening.

    With ``lifeline`` it also ends when its stdin does, and then removes ``farm_folder``.
    """
    line = Lifeline() if lifeline else None     # from the start: an owner may die while this one starts
    asyncio.run(_scheduler(host, port, security, dashboard, address_file, announce, line))
    if line is not None and line.broken.is_set() and farm_folder is not None:
        _remove_folder(Path(farm_folder))


async def _scheduler(host, port, security, dashboard, address_file, announce, lifeline=None):
    import dask
    from distributed import Scheduler

    protocol = "tls" if security is not None else "tcp"
    dask.config.set(SCHEDULER_CONFIG)
    # Dask serves HTTP diagnostics even without the dashboard, outside TLS: keep it on loopback.
    scheduler = Scheduler(host=f"{protocol}://{host}", port=port, security=security,
                          dashboard=dashboard, dashboard_address="127.0.0.1:8787" if dashboard else "127.0.0.1:0")
    async with scheduler:
        announce(f"scheduler listening at {scheduler.address}")
        if dashboard:
            announce(_dashboard_address(scheduler))
        if address_file is not None:
            _write_atomically(address_file, scheduler.address)
        await _until_stopped(scheduler, lifeline, before_close=lambda: _workers_gone(scheduler))


def keep_freed_memory() -> None:
    """Let glibc keep freed memory for reuse instead of handing it back to the system.

    A job makes arrays of a few megabytes by the thousand; glibc maps each of them anew
    until its adaptive thresholds catch up, and every fresh page is a fault: a form-factor
    job in a fresh process ran 14–15 % slower than with these thresholds (bench/farm_probes.py).
    Called by the processes that work for Goral (a worker, the command line), never by
    the add-on in an artist's Blender.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc: nothing to tune
        return
    libc.mallopt(M_MMAP_THRESHOLD, 64 << 20)  # arrays up to 64 MiB come from the heap
    libc.mallopt(M_TRIM_THRESHOLD, 128 << 20)  # and stay there until 128 MiB lie free


def run_worker(scheduler_address: str, nthreads: int = 1, memory_limit: str | int = "4GiB",
               security=None, name: str | None = None, port: int = 0, death_timeout: float | None = None,
               local_directory: Path | None = None, announce=print, lifeline: bool = False) -> None:
    """Run one worker in this very process until the scheduler goes away or it is stopped
    (or, with ``lifeline``, its stdin ends).

    ``port`` 0 listens on any free port; a firewall between machines wants a fixed one.
    """
    os.environ.update(ONE_THREAD)
    keep_freed_memory()
    options = {"port": port, "death_timeout": death_timeout,
               "local_directory": None if local_directory is None else str(local_directory)}
    line = Lifeline() if lifeline else None
    asyncio.run(_worker(scheduler_address, nthreads, memory_limit, security, name, options, announce, line))


async def _worker(scheduler_address, nthreads, memory_limit, security, name, options, announce, lifeline=None):
    import dask
    from distributed import Worker

    from ..core.errors import FarmError
    from .gate import resource_name
    from .runner import code_fingerprint
    from .security import InsecureAddress

    dask.config.set(QUIET)
    loopback = scheduler_address.split("://")[-1].startswith(("127.", "localhost", "[::1]"))
    if not loopback and security is None:
        # Its peers reach it on every interface, and Dask runs the pickled code it receives.
        raise InsecureAddress(f"refusing to join {scheduler_address} without TLS: a worker of a farm beyond "
                              "this machine listens for its peers on the network, and Dask runs the code it "
                              "receives; pass --tls-dir with the farm's certificates")
    # Offered from the start (farm/gate.py checks it again): a job waiting for a worker of
    # this code is placed the moment this one joins.
    resources = {resource_name(code_fingerprint()): nthreads}
    worker = Worker(scheduler_address, nthreads=nthreads, memory_limit=memory_limit, security=security,
                    name=name, host="127.0.0.1" if loopback else None, dashboard_address="127.0.0.1:0",
                    resources=resources, **options)
    try:
        await worker
    except TimeoutError:
        raise FarmError(f"no scheduler answered at {scheduler_address} within {options['death_timeout']:g} s "
                        "(--death-timeout): check the address, and that the scheduler runs") from None
    async with worker:
        announce(f"worker {worker.address} joined {scheduler_address}")
        await _until_stopped(worker, lifeline)


def _dashboard_address(scheduler) -> str:
    import importlib.util

    if importlib.util.find_spec("bokeh") is None:
        return ("no dashboard: it needs the bokeh package, which a clone's .venv has and the Blender "
                "extension does not bundle; run this scheduler from the .venv to see it")
    server = scheduler.http_server
    return f"dashboard at http://127.0.0.1:{server.port}/status" if server else "no dashboard: it did not start"


async def _until_stopped(server, lifeline: Lifeline | None = None, before_close=None) -> None:
    """Wait for the server to finish, for SIGTERM/SIGINT, or for the lifeline to break,
    then close it cleanly (after ``before_close()`` when the lifeline broke)."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGTERM, signal.SIGINT):
        try:
            loop.add_signal_handler(signum, stop.set)
        except (NotImplementedError, RuntimeError):
            pass
    if lifeline is not None:
        lifeline.on_break(lambda: loop.call_soon_threadsafe(stop.set))
    finished = asyncio.ensure_future(server.finished())
    stopped = asyncio.ensure_future(stop.wait())
    await asyncio.wait({finished, stopped}, return_when=asyncio.FIRST_COMPLETED)
    stopped.cancel()
    if lifeline is not None and lifeline.broken.is_set() and before_close is not None:
        await before_close()
    if not finished.done():
        await server.close()


class Lifeline:
    """This process's stdin, watched from a thread of its own: ``broken`` once it ends; the
    process exits LIFELINE_GRACE seconds later if it is still there, whatever it was doing
    (starting up, say). A blocking read in a thread works on a pipe on every system (an
    event loop's readers do not on Windows)."""

    def __init__(self):
        self.broken = threading.Event()
        self._lock = threading.Lock()
        self._callback = None
        threading.Thread(target=self._watch, name="goral-lifeline", daemon=True).start()

    def on_break(self, callback) -> None:
        """Call ``callback`` (from the watching thread) when the lifeline breaks; now if it has."""
        with self._lock:
            self._callback = callback
            broken = self.broken.is_set()
        if broken:
            _quietly(callback)

    def _watch(self) -> None:
        try:
            while os.read(sys.stdin.fileno(), 512):
                pass
        except (OSError, ValueError, AttributeError):    # closed, or no stdin at all: broken too
            pass
        exit_anyway = threading.Timer(LIFELINE_GRACE, os._exit, (1,))
        exit_anyway.daemon = True
        exit_anyway.start()
        with self._lock:
            self.broken.set()
            callback = self._callback
        if callback is not None:
            _quietly(callback)


def _quietly(callback) -> None:
    try:
        callback()
    except RuntimeError:            # the event loop has ended already: so has the server
        pass


async def _workers_gone(scheduler) -> None:
    """Until no worker is left (they read their own lifelines), for LIFELINE_DRAIN seconds at most."""
    deadline = time.monotonic() + LIFELINE_DRAIN
    while scheduler.workers and time.monotonic() < deadline:
        await asyncio.sleep(0.05)


def _remove_folder(folder: Path) -> None:
    """Remove a farm's folder whose owner is gone. Workers may still be finishing (their
    logs, Dask's scratch space), so again until it stays gone, for LIFELINE_DRAIN seconds at
    most; this process's own log is let go of first (Windows removes no open file)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
            os.dup2(devnull, stream.fileno())
        except (OSError, ValueError, AttributeError):
            pass
    deadline = time.monotonic() + LIFELINE_DRAIN
    while folder.exists() and time.monotonic() < deadline:
        shutil.rmtree(folder, ignore_errors=True)
        time.sleep(0.2)


def _write_atomically(path: Path, text: str) -> None:
    path = Path(path)
    temporary = path.with_name(f".{path.name}.tmp")
    temporary.write_text(text)
    os.replace(temporary, path)
