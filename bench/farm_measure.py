"""Timed runs for the farm benchmark: a bake and render on any runner, with where each call's time went.

A `Recorder` stands between the engine and a runner (in-process or Dask): every
``run`` / ``keep`` / ``fetch`` the engine makes is timed, with the CPU seconds each
process (client, scheduler, workers) spent meanwhile. On a farm, Dask's task stream
then says, per worker thread ("lane"), how a call's wall time splits into waiting
for the first job, computing, waiting between jobs, and waiting at the end.
"""

from __future__ import annotations

import hashlib
import math
import operator
import statistics
import time
from collections import defaultdict

import numpy as np

from goral.core import render
from goral.core.bake import Here, bake, cached_form_factors
from goral.core.geometry import PatchGeometry
from goral.core.matrix import solve as solve_blocks

from farm_cluster import CpuMeter


def summary(runs: list[float]) -> dict:
    return {"runs": runs, "min": min(runs), "median": statistics.median(runs)}


class Recorder:
    """A runner that times every call it passes on to ``runner``.

    ``calls`` gets one dict per call: the job function, how many jobs, wall seconds,
    the wall-clock window (``time.time()``, the clock of Dask's task stream) and what
    the meter measured of every process during the call, under the meter's ``kind``
    ("cpu" seconds for a CpuMeter).
    """

    def __init__(self, runner, meter: CpuMeter | None = None):
        self.runner, self.meter = runner, meter
        self.calls: list[dict] = []
        # In this process jobs end one at a time, so the seconds between on_done calls are
        # each job's own; a farm reports them in batches and the task stream has them instead.
        self.per_job = isinstance(runner, Here)
        self._stamps: list[float] = []

    def __call__(self, function, jobs, on_done=None):
        return self._timed("run", function.__name__, len(jobs),
                           lambda: self.runner(function, jobs, self._ticker(on_done)))

    def keep(self, function, jobs, on_done=None):
        return self._timed("keep", function.__name__, len(jobs),
                           lambda: self.runner.keep(function, jobs, self._ticker(on_done)))

    def groups(self, handles):
        return self.runner.groups(handles)

    def fetch(self, handles):
        return self._timed("fetch", "fetch", len(handles), lambda: self.runner.fetch(handles))

    def release(self, handles):
        self.runner.release(handles)

    def _ticker(self, on_done):
        def tick(done):
            self._stamps.append(time.perf_counter())
            if on_done is not None:
                on_done(done)
        return tick

    def _timed(self, call: str, name: str, jobs: int, work):
        if self.meter is not None:
            self.meter.start()
        self._stamps = []
        start, clock = time.time(), time.perf_counter()
        result = work()
        seconds = time.perf_counter() - clock
        measured = self.meter.stop() if self.meter is not None else {}
        entry = {"call": call, "function": name, "jobs": jobs, "seconds": seconds,
                 "window": (start, start + seconds), getattr(self.meter, "kind", "cpu"): measured}
        if self.per_job and len(self._stamps) == jobs and jobs:
            ends = [clock, *self._stamps]
            entry["job_seconds"] = [b - a for a, b in zip(ends, ends[1:])]
        self.calls.append(entry)
        return result


def stage_calls(calls: list[dict], functions: tuple[str, ...]) -> dict:
    """Jobs, wall seconds and CPU seconds per process of the calls to ``functions``."""
    chosen = [c for c in calls if c["function"] in functions]
    cpu: dict[str, float] = defaultdict(float)
    by_function: dict[str, dict] = {}
    for c in chosen:
        for name, seconds in c["cpu"].items():
            cpu[name] += seconds
        entry = by_function.setdefault(c["function"], {"calls": 0, "jobs": 0, "seconds": 0.0})
        entry["calls"] += 1
        entry["jobs"] += c["jobs"]
        entry["seconds"] += c["seconds"]
    return {"calls": len(chosen), "jobs": sum(c["jobs"] for c in chosen),
            "seconds": sum(c["seconds"] for c in chosen), "cpu": dict(cpu), "by_function": by_function}


def lanes(records: list[dict], window: tuple[float, float], function: str, lane_count: int) -> dict:
    """How the lanes (worker threads) spent a call's window, from Dask's task stream.

    Per lane: ``lead`` until its first job started, ``busy`` computing, ``gaps`` between
    its jobs, ``tail`` after its last job until the call returned; they add up to the
    window. Lanes that ran no job are idle for all of it. Means over ``lane_count`` lanes.
    """
    t0, t1 = window
    per_lane: dict = defaultdict(list)
    transfer = 0.0
    for record in records:
        if not str(record["key"]).startswith(f"goral.{function}-"):
            continue
        for step in record["startstops"]:
            if step["action"] == "compute" and t0 <= step["start"] <= t1:
                per_lane[(record["worker"], record.get("thread"))].append((step["start"], step["stop"]))
            elif step["action"] == "transfer" and t0 <= step["start"] <= t1:
                transfer += step["stop"] - step["start"]
    wall = t1 - t0
    parts = {"lead": 0.0, "busy": 0.0, "gaps": 0.0, "tail": 0.0}
    durations = []
    for spans in per_lane.values():
        spans.sort()
        durations += [stop - start for start, stop in spans]
        parts["lead"] += max(0.0, spans[0][0] - t0)
        parts["busy"] += sum(stop - start for start, stop in spans)
        parts["gaps"] += sum(max(0.0, b[0] - a[1]) for a, b in zip(spans, spans[1:]))
        parts["tail"] += max(0.0, t1 - spans[-1][1])
    idle_lanes = max(0, lane_count - len(per_lane))
    parts["tail"] += idle_lanes * wall
    mean = {k: v / lane_count for k, v in parts.items()}
    return {"wall": wall, "lanes": lane_count, "lanes_used": len(per_lane), "jobs": len(durations),
            "mean_per_lane": mean, "utilisation": parts["busy"] / (lane_count * wall) if wall else math.nan,
            "compute_sum": parts["busy"], "transfer_sum": transfer,
            "job_seconds": ({"median": statistics.median(durations), "min": min(durations),
                             "max": max(durations)} if durations else None)}


class TaskStream:
    """Dask's task stream of a client for the span of a ``with`` block (empty without a client)."""

    def __init__(self, client):
        self.client, self.data = client, []

    def __enter__(self):
        if self.client is not None:
            from distributed import get_task_stream

            self._stream = get_task_stream(self.client)
            self._stream.__enter__()
        return self

    def __exit__(self, *exc):
        if self.client is not None:
            self._stream.__exit__(*exc)
            self.data = list(self._stream.data)


FF_CALLS = ("compute_block", "block_summary")
SOLVE_CALLS = ("block_product", "solve_band_lu", "solve_on_one_worker")


def bake_and_render(scene, settings, camera, runner, client=None, meter=None, lane_count=1) -> dict:
    """One bake and one render (aa=1) on ``runner``: the bake's own stage seconds, wall
    seconds, rays, iterations, and per stage the recorded calls and lanes."""
    recorder = Recorder(runner, meter)
    with TaskStream(client) as stream:
        clock = time.perf_counter()
        baked = bake(scene, settings, run=recorder)
        bake_wall = time.perf_counter() - clock
        clock = time.perf_counter()
        render.render(baked.geometry, baked.node_irradiance, baked.checked.scene.sky, camera, aa=1,
                      run=recorder)
        render_wall = time.perf_counter() - clock
    out = {"seconds": {**baked.seconds, "render": render_wall, "bake_wall": bake_wall},
           "patches": len(baked.patches), "rays": int(baked.rays),
           "iterations": baked.solution.iterations, "residual": baked.solution.residual,
           "calls": {"form_factors": stage_calls(recorder.calls, FF_CALLS),
                     "solve": stage_calls(recorder.calls, SOLVE_CALLS),
                     "render": stage_calls(recorder.calls, ("render_tile",))}}
    here_jobs = _first(recorder.calls, "compute_block").get("job_seconds")
    if here_jobs:
        out["here_job_seconds"] = {"median": statistics.median(here_jobs), "min": min(here_jobs),
                                   "max": max(here_jobs), "sum": sum(here_jobs)}
    if client is not None:
        out["lanes"] = {name: lanes(stream.data, call["window"], call["function"], lane_count)
                        for name, call in (("form_factors", _first(recorder.calls, "compute_block")),
                                           ("render", _first(recorder.calls, "render_tile")))}
        out["lanes"]["jacobi_products"] = _product_lanes(stream.data, recorder.calls, lane_count)
        bands = [c for c in recorder.calls if c["function"] == "solve_band_lu"]
        out["lanes"]["lu_bands"] = (lanes(stream.data, bands[0]["window"], "solve_band_lu", lane_count)
                                    if bands else None)
    baked.matrix.release()
    return out


def _first(calls, function):
    return next(c for c in calls if c["function"] == function)


def _product_lanes(records, calls, lane_count) -> dict | None:
    """Lanes summed over all F·B product calls of a solve (Jacobi makes one per sweep)."""
    products = [c for c in calls if c["function"] == "block_product"]
    if not products:
        return None
    parts = [lanes(records, c["window"], "block_product", lane_count) for c in products]
    wall = sum(p["wall"] for p in parts)
    busy = sum(p["compute_sum"] for p in parts)
    jobs = sum(p["jobs"] for p in parts)
    return {"calls": len(parts), "jobs": jobs, "wall": wall, "compute_sum": busy,
            "utilisation": busy / (lane_count * wall), "wall_per_job": wall / max(jobs, 1),
            "compute_per_job": busy / max(jobs, 1)}


def form_factor_stage(patches, ff_settings, runner, client=None, meter=None, lane_count=1,
                      digest: bool = False) -> dict:
    """The bake's form-factor stage alone (jobs, then summaries), on a fresh geometry;
    with ``digest``, a hash of all of F (fetched after the timing) to compare farms' bits."""
    recorder = Recorder(runner, meter)
    geometry = PatchGeometry(patches)
    with TaskStream(client) as stream:
        clock = time.perf_counter()
        matrix, _, rays, _ = cached_form_factors(geometry, ff_settings, None, recorder)
        seconds = time.perf_counter() - clock
    out = {"seconds": seconds, "rays": int(rays), "calls": stage_calls(recorder.calls, FF_CALLS)}
    if digest:
        out["f_sha256"] = hashlib.sha256(matrix.dense().tobytes()).hexdigest()[:16]
    if client is not None:
        out["lanes"] = lanes(stream.data, _first(recorder.calls, "compute_block")["window"],
                             "compute_block", lane_count)
    matrix.release()
    return out


def solve_and_render(baked, camera, runner, client, lane_count) -> dict:
    """A Jacobi solve of a bake's F (kept on the farm) and a render, each timed, with lanes."""
    recorder = Recorder(runner)
    baked.matrix.run = recorder
    patches = baked.patches
    with TaskStream(client) as stream:
        clock = time.perf_counter()
        solution = solve_blocks("jacobi", baked.matrix, patches.rho, baked.emitted, patches.areas, 1e-6)
        solve_seconds = time.perf_counter() - clock
        clock = time.perf_counter()
        render.render(baked.geometry, baked.node_irradiance, baked.checked.scene.sky, camera, aa=1,
                      run=recorder)
        render_seconds = time.perf_counter() - clock
    baked.matrix.run = runner
    return {"solve": solve_seconds, "render": render_seconds, "iterations": solution.iterations,
            "products": _product_lanes(stream.data, recorder.calls, lane_count),
            "render_lanes": lanes(stream.data, _first(recorder.calls, "render_tile")["window"],
                                  "render_tile", lane_count)}


def empty_jobs(runner, client, count: int = 200) -> dict:
    """Seconds per job of jobs that do nothing: through the runner, and through Dask alone
    (client.map then gather), and one submit-to-result round trip."""
    jobs = [(i,) for i in range(count)]
    clock = time.perf_counter()
    runner(operator.index, jobs)
    through_runner = time.perf_counter() - clock
    clock = time.perf_counter()
    futures = client.map(operator.index, range(count), pure=False)
    client.gather(futures)
    through_dask = time.perf_counter() - clock
    del futures
    trips, counts, results = [], [], []
    for i in range(20):
        clock = time.perf_counter()
        finished = client.submit(operator.index, i, pure=False)
        finished.result()
        trips.append(time.perf_counter() - clock)
        clock = time.perf_counter()
        client.gather([finished])  # once more: a job already done, as the runner gathers them
        results.append(time.perf_counter() - clock)
        clock = time.perf_counter()
        client.nthreads()  # the runner counts threads once a call and once a WATCH
        counts.append(time.perf_counter() - clock)
    return {"jobs": count, "runner_per_job": through_runner / count, "dask_map_per_job": through_dask / count,
            "round_trip": summary(trips), "result_of_done_job": summary(results),
            "nthreads": summary(counts)}


def same_f_twice_on_one_runner(scene, first, second, runner) -> dict:
    """Two bakes with different form-factor settings on one runner: is the second F the first's?"""
    a = bake(scene, first, run=runner)
    b = bake(scene, second, run=runner)
    here = bake(scene, second)
    Fa, Fb = a.form_factors, b.form_factors
    out = {"second_equals_first": bool(np.array_equal(Fa, Fb)),
           "second_equals_in_process": bool(np.array_equal(Fb, here.form_factors)),
           "rays": [int(a.rays), int(b.rays), int(here.rays)]}
    a.matrix.release()
    b.matrix.release()
    return out
