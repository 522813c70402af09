"""One bake's connection to a farm: local by default, a remote scheduler when given."""

from __future__ import annotations

import asyncio
import time
from contextlib import contextmanager
from pathlib import Path

from ..core.errors import FarmError, FarmLost
from ..core.bake import usable_cores
from .local import LocalFarm
from .runner import DaskRunner, check_workers


# Keep Dask's log lines (reconnection attempts, tracebacks of lost connections) out of the
# terminal: what went wrong reaches the user as one FarmError line. The CLI sets it unless
# --verbose; Blender's console keeps them.
quiet_logs = False


def _quiet_dask() -> None:
    """Every logger of Dask's (distributed gives several their own stderr handler) says nothing."""
    import logging

    prefixes = ("distributed", "tornado", "asyncio")
    names = [n for n in logging.root.manager.loggerDict if n.split(".")[0] in prefixes]
    for name in {*prefixes, *names}:
        logger = logging.getLogger(name)
        logger.handlers[:] = [logging.NullHandler()]
        logger.propagate = False


@contextmanager
def farm_runner(scheduler: str | None = None, workers: int | None = None, tls_dir: Path | None = None,
                timeout: float = 60.0, memory_limit: str = "4GiB"):
    """Yield a DaskRunner for the bake; everything it started or held is gone afterwards.

    With no ``scheduler`` a local farm of ``workers`` processes (one per usable core by
    default) is started on loopback, speaking TLS with its own credentials, and torn
    down at the end.
    """
    import distributed  # noqa: F401  (first: it sets its loggers' levels on import)

    if quiet_logs:
        _quiet_dask()
    local = None
    client = None
    try:
        if scheduler is None:       # inside the try: a farm that fails to start is torn down too
            local = LocalFarm(workers or usable_cores(), memory_limit=memory_limit)
            scheduler, tls_dir = local.start(), local.tls_dir
        client = _connect(scheduler, tls_dir, timeout)
        try:
            client.wait_for_workers(1 if local is None else local.workers, timeout=timeout)
        except TimeoutError:
            raise FarmError(f"no worker joined {scheduler} within {timeout:.0f} s: start workers with "
                            f"python -m goral worker --scheduler {scheduler}, or raise --timeout") from None
        check_workers(client)
        yield DaskRunner(client, timeout=timeout)
    except FarmError as error:
        if local is None or str(local.folder) in str(error):
            raise
        local.keep_logs = True                    # the error points at them
        raise FarmError(f"{error} (the local farm's logs: {local.folder})") from None
    finally:
        if client is not None:
            client.close()
        if local is not None:
            local.close()


def _connect(address: str, tls_dir: Path | None, timeout: float):
    from distributed import Client

    from .addresses import check_scheduler

    address = str(check_scheduler(address, tls_dir))    # the command line and the add-on checked it first
    security = None
    if tls_dir is not None:
        from .security import security_for
        security = security_for("client", tls_dir)
    try:
        # A Client that fails to connect keeps its IO-loop thread running (distributed
        # 2026.11), one more per failed bake in a long-lived Blender; knocking first on a
        # loop of our own leaves nothing behind when the scheduler is not there.
        asyncio.run(_knock(address, security, timeout))
        return Client(address, security=security, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError) as error:
        raise FarmError(f"cannot reach the scheduler at {address} ({error}): check the address, that "
                        "python -m goral scheduler runs there, and --tls-dir") from None


async def _knock(address: str, security, timeout: float) -> None:
    """Open and close one connection to the scheduler, as a client would (TLS included)."""
    from distributed.comm import connect
    from distributed.security import Security

    arguments = (security or Security()).get_connection_args("client")
    comm = await connect(address, timeout=timeout, **arguments)
    await comm.close()


# Form-factor jobs (each ~0.2 s of work, formfactors.JOB_EVALUATIONS) a bake needs before
# a local farm pays for its start-up: ~1 s to start and tear down here, and bench/farm.py
# measured the break-even at 633–702 patches of analytic form factors, 13–16 jobs. Other
# stages' jobs are cheap (render tiles take milliseconds, less than Dask's per-job
# cost), so they go to a farm only when one was asked for, or when their inputs already
# live on its workers.
FARM_MIN_JOBS = 16
HEAVY_JOBS = {"compute_block", "gather_block"}
LOSS_POLICIES = ("local", "fail")
# A local farm shares this machine's cores with the bake's own threads, so it pays only
# where those threads leave cores idle (jobs that hold the GIL) by more than the farm
# costs. That is measured on each heavy stage's first jobs, run here (a round of a job per
# core, then a warm round, timed: ``farm_pays``), with the farm's costs from bench/farm.py:
# start and teardown with the scene sent (0.85 + 0.18 s), the gap between two jobs on a
# worker (0.027–0.034 s), a worker's busy share.
FARM_START_SECONDS = 1.1
FARM_JOB_SECONDS = 0.03
FARM_EFFICIENCY = 0.97


def farm_pays(probed: int, wall: float, cpu: float, remaining: int, workers: int, warm_up: float = 0.0,
              idle: float | None = None) -> tuple[bool, float, float]:
    """Whether a local farm of ``workers`` processes would finish ``remaining`` jobs sooner
    than this process, which ran ``probed`` of them in ``wall`` seconds using ``cpu``
    seconds of its threads once warm; with both estimates (seconds here, on the farm).

    ``warm_up`` is what this process's first jobs took longer (the ray tracer's build,
    compiled kernels): every new worker pays it again, side by side. ``idle`` is the
    machine's idle CPU seconds meanwhile (None: unknown, as if every core were free):
    workers can only use cores that neither this process nor another one kept busy."""
    cores = workers if idle is None else min(workers, (cpu + idle) / max(wall, 1e-9))
    here = wall * remaining / probed
    farm = (FARM_START_SECONDS + warm_up + cpu / probed * remaining / (max(cores, 1e-9) * FARM_EFFICIENCY)
            + FARM_JOB_SECONDS * remaining / workers)
    return farm < here, here, farm


def idle_seconds() -> float | None:
    """The machine's idle CPU seconds so far, all cores summed (None where unknown)."""
    try:
        import psutil

        return float(psutil.cpu_times().idle)
    except Exception:
        return None


class OnDemandFarm:
    """The default runner: jobs run here until a stage is big enough to pay for a farm,
    which is then started once (locally, or by connecting to ``scheduler``) and reused.

    When the farm is lost mid-bake (its scheduler, or every worker), ``on_farm_loss``
    says what happens: "local" (the default) finishes the bake in this process, making
    again from their jobs whatever results the farm held (jobs are pure functions, so the
    bits are the same); "fail" raises the FarmLost. ``announce`` hears the switch, in one line.
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None,
                 tls_dir: Path | None = None, timeout: float = 60.0, memory_limit: str = "4GiB",
                 on_farm_loss: str = "local", announce=None, always: bool | None = None):
        if on_farm_loss not in LOSS_POLICIES:
            raise FarmError(f"unknown --on-farm-loss {on_farm_loss!r}: use one of {', '.join(LOSS_POLICIES)}")
        self.options = dict(scheduler=scheduler, workers=workers, tls_dir=tls_dir, timeout=timeout,
                            memory_limit=memory_limit)
        # A farm for every stage when one was named (a scheduler, a worker count), unless
        # ``always`` says otherwise: the add-on's Local Workers start only where they pay.
        self.always = (scheduler is not None or workers is not None) if always is None else always
        self.started = False                          # whether a farm was started or reached
        self.started_for = ""                         # the job (function) it was started for
        self.seconds = {"start": 0.0, "stop": 0.0}    # its start and its teardown (the report's)
        self.decisions: list[dict] = []               # each measured stage: here or the farm, and why
        self.on_farm_loss = on_farm_loss
        self.announce = announce
        self.lost: str | None = None                  # why the farm was given up, once it was
        self._context = None
        self._runner = None
        self._recipes: dict = {}                      # a kept result's key: (function, its job)
        self._remade: dict = {}                       # a kept result's key: its value, made here

    @property
    def near(self) -> bool:
        """Whether results the farm holds are cheap to bring into this process: its own
        local farm (loopback), not a scheduler elsewhere (core.matrix.BlockMatrix.near)."""
        return self.options["scheduler"] is None and self.lost is None

    def __enter__(self) -> OnDemandFarm:
        return self

    def __exit__(self, *exc) -> None:
        self._close(*exc)

    def __call__(self, function, jobs, on_done=None) -> list:
        return self._measured(function, list(jobs), on_done, keep=False)

    def keep(self, function, jobs, on_done=None) -> list:
        handles = self._measured(function, list(jobs), on_done, keep=True)
        for handle, job in zip(handles, jobs):
            key = getattr(handle, "key", None)
            if key is not None:
                self._recipes[key] = (function, job)
        return handles

    def groups(self, handles) -> list[list[int]]:
        return self._guarded(lambda runner: runner.groups(self._here(handles, runner, flat=True)))

    def fetch(self, handles) -> list:
        return self._guarded(lambda runner: runner.fetch(self._here(handles, runner, flat=True)))

    def release(self, handles) -> None:
        if self._runner is not None:
            self._runner.release(handles)

    def _measured(self, function, jobs: list, on_done, keep: bool) -> list:
        """The jobs on the runner for them; a heavy stage that a local farm might speed up
        first runs a job per core here, and the farm starts if ``farm_pays`` says so."""
        from ..core.bake import run_here

        head = []
        if self._probes(function, jobs):
            count = usable_cores()
            timed = []                                # a first round of a job per core, then a warm one
            for round_ in range(2):
                clock, cpu, idle = time.perf_counter(), time.process_time(), idle_seconds()
                head += run_here(function, jobs[round_ * count:(round_ + 1) * count],
                                 None if on_done is None else (lambda done, ahead=len(head): on_done(ahead + done)))
                after = idle_seconds()
                timed.append((time.perf_counter() - clock, time.process_time() - cpu,
                              None if idle is None or after is None else max(0.0, after - idle)))
            (first, _, _), (wall, cpu, idle) = timed
            workers = self.options["workers"] or usable_cores()
            pays, here, farm = farm_pays(count, wall, cpu, max(0, len(jobs) - 2 * count), workers,
                                         max(0.0, first - wall), idle)
            self.decisions.append({"job": function.__name__, "jobs": len(jobs), "probed": 2 * count,
                                   "warm_up_seconds": max(0.0, first - wall), "cpu_seconds": cpu,
                                   "idle_seconds": idle, "wall_seconds": wall, "seconds_here": here,
                                   "seconds_on_farm": farm, "started": pays})
            if pays:
                self.start(function.__name__)
            jobs = jobs[2 * count:]
            if on_done is not None:
                on_done = (lambda done, report=on_done, ahead=len(head): report(ahead + done))
        if not jobs:
            return head
        if keep:
            rest = self._guarded(lambda runner: runner.keep(function, self._here(jobs, runner), on_done),
                                 function, jobs)
        else:
            rest = self._guarded(lambda runner: runner(function, self._here(jobs, runner), on_done), function, jobs)
        return head + list(rest)

    def _probes(self, function, jobs) -> bool:
        """Whether this stage is measured before a local farm is started for it."""
        return (self._runner is None and self.lost is None and not self.always and self.near
                and getattr(function, "__name__", "") in HEAVY_JOBS and len(jobs) >= FARM_MIN_JOBS)

    def start(self, reason: str = "") -> None:
        """Starts (or reaches) the farm now, unless it runs or was given up: for ``reason``,
        the job it is started for ("" when a bake starts one it was told to use, before
        its stages, so the start is a stage of its own)."""
        if self._runner is not None or self.lost is not None:
            return
        clock = time.perf_counter()
        self._context = farm_runner(**self.options)
        self._runner = self._context.__enter__()
        self.started, self.started_for = True, reason
        self.seconds["start"] += time.perf_counter() - clock

    def _guarded(self, call, function=None, jobs=()):
        """``call(runner)`` on the runner for these jobs; if the farm is lost meanwhile,
        again here (policy "local") or the loss raised (policy "fail")."""
        from ..core.bake import run_here

        runner = self._for(function, jobs) if function is not None else self._holder()
        if runner is run_here:
            return call(run_here)
        try:
            return call(runner)
        except FarmLost as error:
            if self.on_farm_loss == "fail":
                raise
            self._give_up(error)
            return call(run_here)

    def _give_up(self, error: FarmLost) -> None:
        self.lost = str(error)
        if self.announce is not None:
            self.announce(f"{error}; finishing the bake in this process")
        self._close(None, None, None)

    def _here(self, items, runner, flat: bool = False):
        """Jobs (or handles, ``flat``) as ``runner`` can take them: for this process, every
        result the lost farm held made again from its own job."""
        from ..core.bake import run_here

        if runner is not run_here or not self._recipes:
            return items
        if flat:
            return [self._remake(item) for item in items]
        return [tuple(self._remake(value) for value in job) for job in items]

    def _remake(self, value):
        key = getattr(value, "key", None)
        if key is None or key not in self._recipes:
            return value
        if key not in self._remade:
            function, job = self._recipes[key]
            self._remade[key] = function(*(self._remake(v) for v in job))
        return self._remade[key]

    def _close(self, *exc) -> None:
        if self._context is not None:
            context, self._context, self._runner = self._context, None, None
            clock = time.perf_counter()
            try:
                context.__exit__(*exc)
            except Exception:
                # A farm already lost may fail to close in any way its client library has
                # (seen: a reconnect racing the close, tornado's "IOStream is not idle; cannot
                # convert to SSL", which crashed a bake that had said it would finish here).
                if self.lost is None:
                    raise
            finally:
                self.seconds["stop"] += time.perf_counter() - clock

    def _holder(self):
        """The runner that holds kept results: the farm once started, else this process."""
        from ..core.bake import run_here

        return self._runner or run_here

    def _for(self, function, jobs):
        """The farm for heavy stages big enough to pay for it, and for jobs whose inputs
        it holds; this process for the rest."""
        from ..core.bake import run_here

        heavy = getattr(function, "__name__", "") in HEAVY_JOBS
        if self.lost is not None:
            return run_here                   # the farm was given up: everything here from now on
        # A local farm starts by measurement (``_measured``), a scheduler elsewhere by count.
        if self._runner is None and (self.always or (heavy and len(jobs) >= FARM_MIN_JOBS and not self.near)):
            self.start(getattr(function, "__name__", ""))
        if self._runner is None:
            return run_here
        from distributed import Future      # here: importing Dask costs a bake that needs no farm 0.3 s

        held = any(isinstance(value, Future) for job in jobs for value in job)
        return self._runner if self.always or heavy or held else run_here
