"""A farm on this machine, started on demand: one scheduler and N worker processes on loopback.

Workers are explicit ``python -m goral worker`` subprocesses connected over
``tcp://127.0.0.1``, never multiprocessing children: inside Blender, spawning re-runs
the main script, and a script that imports bpy fails in the child. Inside Blender the
interpreter is Blender's bundled Python, which knows neither the installed extension
nor the wheels it ships: ``child_environment`` hands them over.

The farm ends with the process that started it, however that ends. Each child's stdin is
a pipe only the owner holds, its lifeline (``--lifeline``, farm/services.py): when the
owner is gone, SIGKILLed even, the pipe ends and the children close, the scheduler
removing the farm's folder after them. A pipe works on every system and from any thread,
where Linux's parent-death signal fires when the thread that started the child ends.
Should the scheduler be killed with its owner, the next LocalFarm removes the folder.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..core.errors import FarmError
from .services import ONE_THREAD

START_TIMEOUT = 60.0
OWNER_FILE = "owner"        # "PID CREATE_TIME HOST" of the process whose farm it is


class LocalFarm:
    """Scheduler and workers as child processes; a context manager that tears them down.

    The farm speaks mutual TLS with certificates made for it alone, in a folder only this
    user can read (mode 0700), so another user of the machine cannot connect and run
    code as this one. The folder goes with the farm; its logs stay when it failed.

    Parameters
    ----------
    workers : how many worker processes
    memory_limit : per worker, e.g. "4GiB" (Blender itself needs RAM too)
    python : the interpreter that runs them (this one by default)
    nthreads : threads per worker (one: two Embree scenes scale, two threads on one do not)
    tls_dir : certificates from ``goral farm-certs`` to use instead of the farm's own
    tls : False for plain TCP, which any user of the machine could use: only for
        bench/tls.py, which measures what TLS costs
    """

    def __init__(self, workers: int = 2, memory_limit: str = "4GiB", python: str | None = None,
                 nthreads: int = 1, tls_dir: Path | None = None, tls: bool = True):
        if workers < 1:
            raise FarmError(f"a local farm needs at least one worker, got {workers}")
        self.workers = workers
        self.memory_limit = memory_limit
        self.python = python or _python()
        self.nthreads = nthreads
        sweep_orphans()
        self.folder = Path(tempfile.mkdtemp(prefix="goral-farm-"))      # mode 0700
        (self.folder / OWNER_FILE).write_text(_owner())
        self.tls_dir = (tls_dir or self.folder / "tls") if tls else None
        self.address: str | None = None
        self.processes: list[subprocess.Popen] = []
        self.keep_logs = False

    def __enter__(self) -> LocalFarm:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> str:
        if self.tls_dir is not None and not self.tls_dir.exists():
            from .certs import write_farm_certificates

            write_farm_certificates(self.tls_dir, hosts=("127.0.0.1", "localhost"), days=2)
        tls = [] if self.tls_dir is None else ["--tls-dir", str(self.tls_dir)]
        address_file = self.folder / "scheduler-address"
        self.processes.append(self._spawn(["scheduler", "--port", "0", "--address-file", str(address_file), *tls,
                                           "--farm-folder", str(self.folder)], self.folder / "scheduler.log"))
        try:
            self.address = _wait_for_file(address_file, self.processes[0])
        except FarmError as error:
            self.keep_logs = True
            raise FarmError(f"{error}; its log: {self.folder / 'scheduler.log'}") from None
        for index in range(self.workers):
            self.processes.append(self._spawn(["worker", "--scheduler", self.address,
                                               "--nthreads", str(self.nthreads),
                                               "--memory-limit", self.memory_limit,
                                               "--name", f"local-{index}", *tls],
                                              self.folder / f"worker-{index}.log"))
        return self.address

    def worker_processes(self) -> list[subprocess.Popen]:
        return self.processes[1:]

    def client(self, timeout: float = 30.0):
        """A Dask client of this farm, with its credentials (tests, benchmarks)."""
        from distributed import Client

        from .security import security_for

        security = None if self.tls_dir is None else security_for("client", self.tls_dir)
        return Client(self.address, security=security, timeout=timeout,
                      set_as_default=False)

    def close(self) -> None:
        """Stop the processes and remove the folder. An exception a signal raises meanwhile
        (a second Ctrl-C) waits until both are done: the steps start again, the keys go."""
        pending = None
        while True:
            try:
                self._close()
                break
            except Exception:
                raise
            except BaseException as error:     # KeyboardInterrupt, SystemExit, the CLI's Terminated
                pending = pending or error
        if pending is not None:
            raise pending

    def _close(self) -> None:
        for process in reversed(self.processes):
            if process.poll() is None:
                process.terminate()
        deadline = time.monotonic() + 10
        for process in self.processes:
            try:
                process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for process in self.processes:       # only now: a broken lifeline would remove the folder
            process.stdin.close()
        self.processes.clear()
        if self.keep_logs:          # what the error named: the logs, and nothing else
            for path in self.folder.iterdir():
                if path.suffix != ".log":
                    shutil.rmtree(path) if path.is_dir() else path.unlink()
        else:
            shutil.rmtree(self.folder, ignore_errors=True)

    def _spawn(self, arguments: list[str], log: Path) -> subprocess.Popen:
        # Dask's scratch space (spilled data, locks) in the farm's folder: gone with it.
        environment = {**child_environment(), "DASK_TEMPORARY_DIRECTORY": str(self.folder / "scratch")}
        with open(log, "wb") as output:
            return subprocess.Popen([self.python, "-m", "goral", *arguments, "--lifeline"], stdout=output,
                                    stderr=subprocess.STDOUT, stdin=subprocess.PIPE, env=environment)


def child_environment() -> dict[str, str]:
    """The environment of the farm's processes: one BLAS thread each, and ``import goral``
    finding these same files and the packages this process imports.

    An installed extension lives in a folder named ``goral`` that is on no path (Blender
    imports it as ``bl_ext.<repo>.goral``), and its wheels sit in a site-packages folder
    Blender adds to ``sys.path`` at start-up; a child Python sees neither by itself. So the
    folder holding this package comes first, then this process's site-packages folders.
    """
    package = Path(__file__).resolve().parents[1]
    paths = [str(package.parent)] if package.name == "goral" else []
    paths += [entry for entry in sys.path if Path(entry).name in ("site-packages", "dist-packages")]
    inherited = os.environ.get("PYTHONPATH")
    if inherited:
        paths.append(inherited)
    return {**os.environ, **ONE_THREAD, "PYTHONPATH": os.pathsep.join(dict.fromkeys(paths))}


def sweep_orphans(folder: Path | None = None) -> list[Path]:
    """Remove the farm folders in ``folder`` (the temporary one) whose owner is dead; the
    ones removed. A folder without an owner file (being made, or the logs a failed farm
    kept), of another host (a shared /tmp) or of a live owner stays."""
    removed = []
    for path in Path(folder or tempfile.gettempdir()).glob("goral-farm-*"):
        try:
            pid, started, host = (path / OWNER_FILE).read_text().split()
            if host == socket.gethostname() and not _alive(int(pid), float(started)):
                shutil.rmtree(path, ignore_errors=True)
                removed.append(path)
        except (OSError, ValueError):          # another user's, or not a farm's: not ours to judge
            continue
    return removed


def _owner() -> str:
    import psutil

    return f"{os.getpid()} {psutil.Process().create_time()!r} {socket.gethostname()}\n"


def _alive(pid: int, started: float) -> bool:
    """Whether process ``pid`` runs and is the one that started at ``started`` (a pid is reused)."""
    import psutil

    try:
        process = psutil.Process(pid)
        return process.status() != psutil.STATUS_ZOMBIE and abs(process.create_time() - started) < 1.0
    except psutil.NoSuchProcess:
        return False
    except psutil.Error:                       # access denied: someone's, so alive
        return True


def _wait_for_file(path: Path, process: subprocess.Popen) -> str:
    deadline = time.monotonic() + START_TIMEOUT
    while time.monotonic() < deadline:
        if path.exists():
            return path.read_text().strip()
        if process.poll() is not None:
            raise FarmError(f"the local scheduler exited at start (code {process.returncode}); "
                            "run 'python -m goral scheduler' by hand to see why")
        time.sleep(0.05)
    raise FarmError(f"the local scheduler did not start within {START_TIMEOUT:.0f} s")


def _python() -> str:
    """The Python that can run ``-m goral``: inside Blender sys.executable is Blender itself."""
    executable = Path(sys.executable)
    if executable.name.startswith("python"):
        return str(executable)
    found = sorted(Path(sys.prefix).glob("bin/python3*")) or sorted(Path(sys.prefix).glob("python*.exe"))
    if not found:
        raise FarmError(f"cannot find a Python interpreter beside {executable} to start local workers")
    return str(found[0])
