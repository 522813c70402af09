"""Jobs on Dask workers behind the engine's one small interface: run(function, jobs, on_done).

The rest of Goral does not know whether jobs run here, on a local cluster or on a farm.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import queue
import statistics
import time
import uuid
import warnings
import weakref
from collections import deque
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .. import __version__
from ..core.errors import FarmError, FarmLost

PACKAGE = Path(__file__).resolve().parents[1]
# Arguments of these types travel inside each job; anything else that several jobs share
# (the scene's geometry, say) is sent to the workers once (see DaskRunner._share).
SMALL = (int, float, str, bool, type(None), tuple)
WATCH = 1.0  # seconds between looks at the workers while jobs run
# A call whose jobs all stop finishing for this many times the longest one that did
# (and at least the runner's timeout) is stuck: the workers running them are dropped,
# and their jobs go to the others. Before any job finished, the limit is this many
# times the timeout.
STALL_FACTOR = 10
# A job running this many times the median of its finished siblings (and this many
# seconds at least) is run a second time on another worker; the first run to end wins.
STRAGGLER_FACTOR = 10
STRAGGLER_SECONDS = 2.0
IN_FLIGHT = 2  # jobs handed to each worker thread at once: one running, one ready behind it


def code_fingerprint() -> tuple[str, str]:
    """Goral's version and a hash of what "the same bits" depends on, as this process has
    it: the engine and farm sources, and the numpy, embreex and BLAS they run on."""
    digest = hashlib.sha256()
    for path in sorted(PACKAGE.glob("core/*.py")) + sorted(PACKAGE.glob("farm/*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    for library in _numeric_libraries():
        digest.update(library.encode())
    return __version__, digest.hexdigest()[:16]


def _numeric_libraries() -> list[str]:
    """numpy's and embreex's versions, and the BLAS numpy calls: its kind, version and the
    kernels it picked for this CPU (OpenBLAS chooses them at run time)."""
    from importlib import metadata

    from threadpoolctl import threadpool_info

    found = [f"numpy {np.__version__}", f"embreex {metadata.version('embreex')}"]
    # Only numpy's own BLAS: which others are loaded (scipy's, say) depends on what this
    # process has imported so far, not on what the jobs compute with.
    found += sorted(f"{pool.get('internal_api')} {pool.get('version')} {pool.get('architecture')}"
                    for pool in threadpool_info() if pool.get("user_api") == "blas"
                    and Path(pool.get("filepath", "")).resolve().parent.name.startswith("numpy"))
    return found


def check_workers(client) -> int:
    """The workers that run this client's Goral, checked now and whenever one joins (see
    farm/gate.py: the others never get a job); returns how many there are now. Refuses a
    farm with none."""
    from .gate import SameGoral

    mine = code_fingerprint()
    client.register_plugin(SameGoral(mine))
    theirs = client.run(code_fingerprint)
    others = sorted((address, tuple(f)) for address, f in theirs.items() if tuple(f) != mine)
    if others and len(others) == len(theirs):
        address, fingerprint = others[0]
        raise FarmError(f"worker {address} runs Goral {fingerprint[0]} (code {fingerprint[1]}), this "
                        f"client {mine[0]} (code {mine[1]}): install the same Goral on every machine")
    return len(theirs) - len(others)


class DaskRunner:
    """Runs a stage's jobs on a Dask client's workers and returns results in job order.

    Parameters
    ----------
    client : distributed.Client
    timeout : seconds to wait while no worker is connected before giving up
    """

    def __init__(self, client, timeout: float = 60.0):
        from .gate import resource_name

        self.client = client
        self.timeout = timeout
        # Every job asks for this: only workers that run this client's code offer it.
        self.resource = {resource_name(code_fingerprint()): 1}
        self.bake_id = uuid.uuid4().hex[:12]   # keys of one bake never collide with another's
        self._calls = 0                         # nor those of two stages, or two bakes, of one runner
        self._sent = 0
        self._kept: dict[int, object] = {}      # id(object): its future, while the object lives

    def __call__(self, function: Callable, jobs: Sequence[tuple],
                 on_done: Callable[[int], None] | None = None) -> list:
        """Run jobs and bring their results here, in job order."""
        return self._run(function, jobs, on_done, keep=False)

    def keep(self, function: Callable, jobs: Sequence[tuple],
             on_done: Callable[[int], None] | None = None) -> list:
        """Run jobs and leave their results on the workers: returns futures, in job order."""
        return self._run(function, jobs, on_done, keep=True)

    def fetch(self, handles: Sequence) -> list:
        """Results of kept jobs, brought here (plain values pass through)."""
        from distributed import Future

        with self._speaking("handing back results"):
            return [self._results([h])[0] if isinstance(h, Future) else h for h in handles]

    def groups(self, handles: Sequence) -> list[list[int]]:
        """Indices of the handles, grouped by the worker holding each result (one round trip)."""
        from distributed import Future

        futures = [h for h in handles if isinstance(h, Future)]
        with self._speaking("saying where results are"):
            holders = self.client.sync(self.client.scheduler.who_has, keys=[f.key for f in futures],
                                       callback_timeout=self.timeout) if futures else {}
        by_worker: dict = {}
        for i, handle in enumerate(handles):
            where = holders.get(handle.key) if isinstance(handle, Future) else None
            by_worker.setdefault(min(where) if where else None, []).append(i)
        return list(by_worker.values())

    def release(self, handles: Sequence) -> None:
        from distributed import Future

        for handle in handles:
            if isinstance(handle, Future):
                handle.release()

    def _run(self, function: Callable, jobs: Sequence[tuple], on_done, keep: bool) -> list:
        """Hand out jobs as workers free up: at most IN_FLIGHT per worker thread at a time.

        Dask would otherwise assign every job at once, mostly to the worker holding the
        shared data; handing them out as others finish is the dynamic load balancing that
        lets a fast machine take more jobs than a slow or busy one. Finished jobs are
        announced by Dask's callbacks, so the next job leaves as soon as one ends. Jobs on
        results held on the farm (F's blocks, say) all leave at once: they run where
        their inputs are, so there is nothing to balance.
        """
        name = getattr(function, "__name__", "job")
        self._calls += 1
        # Dask names a task's group by the key's leading words: "goral.compute_block"
        # is what its dashboard shows for every form-factor job (docs/farm.md).
        prefix = f"goral.{name}-{self._calls}-{self.bake_id}"
        shared, call_only = {}, []
        with self._speaking("sending shared inputs"):
            for i in self._shared_positions(jobs):
                shared[i], lasting = self._share(jobs[0][i])
                if not lasting:
                    call_only.append(shared[i])
        held = _holds_futures(jobs)
        waiting = deque(enumerate(jobs))
        results: list = [None] * len(jobs)
        running: dict = {}                     # future: the index of its job
        arguments: dict = {}                   # index: the arguments it was sent with
        filled: set = set()                    # indices whose result is here
        again: dict = {}                       # index: its second run, for a straggler
        dropped: set = set()                   # the losing run of a job run twice
        ended: queue.SimpleQueue = queue.SimpleQueue()
        lonely_since = None
        submitted: dict = {}
        durations: list = []
        progressed = time.monotonic()

        def send(index: int, key: str, workers=None):
            placed = {"workers": workers, "allow_other_workers": False} if workers else {}
            future = self.client.submit(function, *arguments[index], key=key, pure=False, retries=2,
                                        resources=self.resource, **placed)
            running[future] = index
            submitted[future] = time.monotonic()
            future.add_done_callback(ended.put)
            return future

        try:
            with self._speaking(f"running {name} jobs"):
                threads, looked = self._threads(), time.monotonic()
                while waiting or running:
                    while waiting and (held or len(running) < IN_FLIGHT * max(1, threads)):
                        index, job = waiting.popleft()
                        arguments[index] = tuple(shared.get(i, v) for i, v in enumerate(job))
                        # A key names a result in Dask: reusing one while its future is held
                        # would hand back the old result, so every call gets keys of its own.
                        send(index, f"{prefix}-{index}")
                    done = [f for f in _drain(ended, WATCH) if f not in dropped]
                    now = time.monotonic()
                    durations += [now - submitted.pop(future, now) for future in done]
                    if done:
                        progressed = now
                    longest = max(durations, default=0.0)
                    limit = max(self.timeout, STALL_FACTOR * longest) if longest else STALL_FACTOR * self.timeout
                    if running and not done and now - progressed > limit:
                        self._drop_workers_running(list(running), now - progressed)
                        progressed = now
                    for future in done:
                        if future.status == "error":       # the job's own error, on every worker tried
                            raise FarmError(f"a {name} job failed on the farm: {self._failure(future)}")
                        if future.status != "finished":
                            raise FarmLost(f"a {name} job was lost on the farm: {self._failure(future)}")
                    values = done if keep else self._results(done)
                    newly = 0
                    for future, value in zip(done, values):
                        if future not in running:          # a twin whose run won earlier in this batch
                            continue
                        index = running.pop(future)
                        twin = next((f for f, i in running.items() if i == index), None)
                        if twin is not None:               # the first of two runs wins
                            dropped.add(twin)
                            running.pop(twin)
                            self.client.cancel([twin])
                        if index in filled:
                            continue
                        results[index] = value
                        filled.add(index)
                        newly += 1
                        if not keep:
                            future.release()
                    if newly and on_done is not None:
                        on_done(len(filled))
                    # (Not when every job left at once: their waits in line would look late.)
                    late = [] if held else self._stragglers(running, submitted, durations, again, threads, now)
                    if late:
                        elsewhere = self._workers_elsewhere([f.key for f, i in running.items() if i in late])
                        for index in late if elsewhere else []:    # none free: looked for again next round
                            again[index] = send(index, f"{prefix}-{index}-again", elsewhere)
                    if not done or time.monotonic() - looked > WATCH:
                        threads, looked = self._threads(), time.monotonic()
                        lonely_since = self._check_alive(threads, lonely_since)
            return results
        finally:
            for future in [*running, *call_only]:
                future.release()

    @staticmethod
    def _stragglers(running: dict, submitted: dict, durations: list, again: dict, threads: int,
                    now: float) -> list[int]:
        """Jobs to run a second time, elsewhere: running STRAGGLER_FACTOR times longer than
        the median of their finished siblings (and STRAGGLER_SECONDS at least), once each.
        Elsewhere, because each job holds one of its worker's thread resources: a second
        run can only start on a thread that is free."""
        if threads < 2 or len(durations) < 3:
            return []
        late = max(STRAGGLER_SECONDS, STRAGGLER_FACTOR * statistics.median(durations))
        return sorted({index for future, index in running.items()
                       if index not in again and now - submitted.get(future, now) > late})

    def _workers_elsewhere(self, keys: list) -> list:
        """The workers of this code that run none of these jobs: a second run on the worker
        that is slow with the first would only queue behind it."""
        keys = set(keys)
        busy = {address for address, running in self.client.processing().items() if keys.intersection(running)}
        workers = self.client.scheduler_info()["workers"]
        (name,) = self.resource
        return sorted(a for a, info in workers.items() if a not in busy and name in info.get("resources", {}))

    def _drop_workers_running(self, futures: list, stalled: float) -> None:
        """Remove from the farm the workers running these jobs (they answer heartbeats but
        finish nothing: paused at their memory limit, or stuck); the scheduler then gives
        their jobs, and what they held, to the others."""
        keys = [future.key for future in futures]

        async def drop(dask_scheduler, keys=keys, stalled=stalled):       # sent by value
            holders = {dask_scheduler.tasks[k].processing_on.address for k in keys
                       if k in dask_scheduler.tasks and dask_scheduler.tasks[k].processing_on is not None}
            for address in holders:
                await dask_scheduler.remove_worker(address, stimulus_id=f"goral-stalled-{stalled:.0f}s", close=True)
            return sorted(holders)

        dropped = self.client.run_on_scheduler(drop, callback_timeout=self.timeout)
        if dropped:
            warnings.warn(f"dropped worker(s) {', '.join(dropped)}: no job finished for {stalled:.0f} s",
                          RuntimeWarning, stacklevel=2)

    def _results(self, futures: list) -> list:
        """The values of finished jobs, brought here within the farm's timeout (a worker that
        stopped answering would otherwise hold the bake for ever)."""
        deadline = time.monotonic() + self.timeout
        return [future.result(timeout=max(0.1, deadline - time.monotonic())) for future in futures]

    @contextlib.contextmanager
    def _speaking(self, what: str):
        """Dask's own errors while ``what``, as one FarmError that says what was lost."""
        from distributed.client import FutureCancelledError

        try:
            yield
        except FarmError:
            raise
        except TimeoutError:
            raise FarmLost(f"the farm did not answer within {self.timeout:.0f} s while {what}: a worker or "
                           "the network may hang; check the farm, or raise --timeout") from None
        except (OSError, FutureCancelledError) as error:
            raise FarmLost(f"lost the farm while {what}: {self._lost(error)}") from None

    def _lost(self, error: BaseException) -> str:
        """What was lost: the scheduler (the client no longer reaches it) or workers."""
        if self.client.status != "running":
            return (f"its scheduler at {self.client.scheduler.address} stopped answering; "
                    "start it again and bake again")
        return f"the workers holding its results were lost ({type(error).__name__}); bake again"

    def _failure(self, future) -> str:
        if future.status == "error":
            return str(future.exception(timeout=self.timeout))
        if self.client.status != "running":
            return f"its scheduler at {self.client.scheduler.address} stopped answering"
        return f"it was {future.status} (its worker or its inputs were lost)"

    def _threads(self) -> int:
        """Threads of the workers connected now that run this client's code (one round trip)."""
        return int(sum(self._approved().values()))

    def _approved(self) -> dict[str, float]:
        """The workers that run this client's code, with their threads (one round trip)."""
        (name,) = self.resource

        def offered(dask_scheduler):                   # sent by value: the scheduler needs no Goral
            return {address: w.resources[name] for address, w in dask_scheduler.workers.items()
                    if w.resources.get(name)}

        return self.client.run_on_scheduler(offered, callback_timeout=self.timeout)

    @staticmethod
    def _shared_positions(jobs: Sequence[tuple]) -> set[int]:
        """Argument positions holding one and the same large object in every job."""
        from distributed import Future

        if len(jobs) < 2:
            return set()
        first = jobs[0]
        return {i for i, value in enumerate(first)
                if not _small(value) and not isinstance(value, Future) and all(job[i] is value for job in jobs)}

    def _share(self, value) -> tuple:
        """The value on the farm, and whether it stays there after this call.

        An object (the scene's geometry) stays while it lives here, so it is sent once
        however many stages use it. An array (a Jacobi sweep's B) is sent for one call:
        Dask's zero-copy pickling keeps an array alive as long as the job carrying it,
        so the array's own life cannot say when to let it go.
        """
        key = id(value)
        if key in self._kept:
            return self._kept[key], True
        future = self._send(value)
        if isinstance(value, np.ndarray):
            return future, False
        try:
            # Forgotten (and so released) before the object's id can name another.
            weakref.finalize(value, self._kept.pop, key, None)
        except TypeError:  # no weak references to it
            return future, False
        self._kept[key] = future
        return future, True

    def _send(self, value):
        """A job that carries the value and hands it back.

        A value sent with ``client.scatter`` cannot be made again: once the workers that
        held it die (and Dask keeps one copy), every job on it is cancelled, and so are
        F's blocks, which could otherwise be recomputed. The scheduler keeps a job's
        arguments, so a lost copy is made again, and everything computed from it too.
        """
        self._sent += 1
        with warnings.catch_warnings():  # the warning advises scatter, which is the problem
            for advice in ("Large object", "Sending large graph"):  # older Dask, newer Dask
                warnings.filterwarnings("ignore", message=advice, category=UserWarning)
            future = self.client.submit(_hold, value, key=f"goral.shared-{self._sent}-{self.bake_id}", pure=False,
                                        resources=self.resource)
        # Dask places a job only on workers that hold its inputs: with the value on one
        # worker, every other would wait to steal work. A worker that joins later gets
        # its copy with the first job it steals.
        approved = list(self._approved())
        if approved:
            self.client.replicate([future], workers=approved, callback_timeout=self.timeout)
        return future

    def _check_alive(self, threads: int, lonely_since: float | None) -> float | None:
        if threads:
            return None
        now = time.monotonic()
        if lonely_since is None:
            return now
        if now - lonely_since > self.timeout:
            raise FarmLost(f"no worker running this Goral has been connected to the scheduler for "
                            f"{self.timeout:.0f} s: start workers (python -m goral worker --scheduler ADDRESS) "
                            "with the same Goral, or raise --timeout")
        return lonely_since



# Bytes below which an array travels inside each job rather than being sent once.
SMALL_ARRAY = 1 << 16


def _small(value) -> bool:
    """Plain values, small arrays and frozen dataclasses of them (settings) travel inside
    each job; anything bigger is sent once and shared. (A frozen dataclass of arrays — the
    gather's node frames — inside each of hundreds of jobs took the scheduler to 3.8 GB.)"""
    if isinstance(value, np.ndarray):
        return value.nbytes < SMALL_ARRAY
    if dataclasses.is_dataclass(value) and value.__dataclass_params__.frozen:
        return all(_small(getattr(value, f.name)) for f in dataclasses.fields(value))
    return isinstance(value, SMALL)


def _hold(value):
    """Job: hands back its argument (see DaskRunner._send)."""
    return value


def _holds_futures(jobs: Sequence[tuple]) -> bool:
    from distributed import Future

    return any(isinstance(value, Future) for job in jobs for value in job)


def _drain(ended: queue.SimpleQueue, timeout: float) -> list:
    """Futures that ended: waits up to `timeout` for the first, then takes all there are."""
    try:
        done = [ended.get(timeout=timeout)]
    except queue.Empty:
        return []
    while not ended.empty():
        done.append(ended.get_nowait())
    return done
