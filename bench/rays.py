"""Ray throughput of the analytic form-factor stage against raw Embree on the very same rays."""

from __future__ import annotations

import statistics
import time
from collections import defaultdict
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass

import numpy as np
from embreex import mesh_construction, rtcore_scene

from goral.core import formfactors
from goral.core.bake import compute_form_factors
from goral.core.formfactors import FormFactorSettings
from goral.core.geometry import PatchGeometry
from goral.core.patches import Patches

from stages import summary

# What the breakdown times inside the stage, besides the tracer: the contour integrals
# (with their hemisphere clipping) and the two samplers of ray ends.
WORK = {"point_to_polygons": "point-to-polygon integrals",
        "_stratified_pairs": "sampling: stratified targets",
        "hemisphere_rays": "sampling: sky rays"}
# Timed too, but inside point_to_polygons: shown as a share of it, not summed.
INNER = {"_clip_above": "of which: clipping polygons to the hemisphere"}


@dataclass
class Call:
    """One ``EmbreeScene.run`` call as the tracer made it: float32 arrays, and its answer."""

    args: tuple
    kwargs: dict
    result: np.ndarray

    @property
    def rays(self) -> int:
        return len(self.args[0])


class RecordingScene:
    """Stands in for a tracer's EmbreeScene: times every ``run`` and keeps its rays.

    The arrays are the tracer's own float32 temporaries, kept by reference, so
    recording copies nothing inside the timed stage.
    """

    def __init__(self, scene):
        self._scene = scene
        self.calls: list[Call] = []
        self.seconds = 0.0

    def run(self, *args, **kwargs):
        clock = time.perf_counter()
        result = self._scene.run(*args, **kwargs)
        self.seconds += time.perf_counter() - clock
        self.calls.append(Call(args, kwargs, result))
        return result


@contextmanager
def timing(owner, name: str, totals: dict):
    """Replace ``owner.name`` (a function or bound method) by one that adds its seconds to totals."""
    original = getattr(owner, name)
    shadowed = name in vars(owner)

    def timed(*args, **kwargs):
        clock = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            totals[name] += time.perf_counter() - clock

    setattr(owner, name, timed)
    try:
        yield
    finally:
        if shadowed:
            setattr(owner, name, original)
        else:
            delattr(owner, name)  # uncovers the class's method again


def instrumented_stage(patches: Patches, settings: FormFactorSettings) -> dict:
    """Run the stage once with its tracer and inner functions timed, keeping every ray.

    Returns the wall seconds, the seconds of each timed part, the recorded Embree calls
    and the stage's own ray count.
    """
    geometry = PatchGeometry(patches)
    tracer = geometry.tracer
    if not hasattr(tracer, "_scene"):
        raise RuntimeError("goral.core.raycast.Tracer no longer keeps its EmbreeScene in "
                           "_scene; update bench/rays.py to the new seam")
    # The tracer's private scene is the only seam where Embree's own seconds can be read.
    recorder = tracer._scene = RecordingScene(tracer._scene)
    totals = defaultdict(float)
    with ExitStack() as stack:
        for name in ("occluded", "occluded_towards"):
            stack.enter_context(timing(tracer, name, totals))
        for name in (*WORK, *INNER):
            stack.enter_context(timing(formfactors, name, totals))
        clock = time.perf_counter()
        _, _, rays = compute_form_factors(geometry, settings)
        wall = time.perf_counter() - clock
    return {"wall": wall, "totals": dict(totals), "embree": recorder.seconds,
            "calls": recorder.calls, "rays": rays}


def stage_seconds(patches: Patches, settings: FormFactorSettings) -> tuple[float, int]:
    """Wall seconds and rays of the plain stage, on a fresh tracer as a bake has it."""
    geometry = PatchGeometry(patches)
    clock = time.perf_counter()
    _, _, rays = compute_form_factors(geometry, settings)
    return time.perf_counter() - clock, rays


def raw_embree(triangles: np.ndarray, calls: list[Call]) -> tuple[float, float, bool]:
    """Re-cast the recorded calls through a fresh EmbreeScene of the same triangles.

    Only the ``run`` calls are timed; the arrays were prepared by the tracer already
    (float32, contiguous), and the BVH is built by a one-ray call first.

    Returns
    -------
    seconds : float, in ``run`` over all calls
    build : float, seconds of the first (BVH-building) call
    same : bool, every call answered exactly as it did inside the stage
    """
    scene = rtcore_scene.EmbreeScene(robust=True)  # as the tracer builds it
    mesh_construction.TriangleMesh(scene, np.ascontiguousarray(triangles, np.float32))
    clock = time.perf_counter()
    scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32), query="OCCLUDED")
    build = time.perf_counter() - clock
    seconds, same = 0.0, True
    for call in calls:
        clock = time.perf_counter()
        result = scene.run(*call.args, **call.kwargs)
        seconds += time.perf_counter() - clock
        same = same and np.array_equal(result, call.result)
    return seconds, build, same


def breakdown(run: dict) -> list[dict]:
    """Where the instrumented stage's wall seconds went: exclusive parts, and inner ones."""
    totals, wall = run["totals"], run["wall"]
    part = lambda label, seconds, inner=False: {"part": label, "seconds": seconds,
                                                "share": seconds / wall, "inner": inner}
    tracer = totals.get("occluded", 0.0) + totals.get("occluded_towards", 0.0)
    rows = [part("Embree run() calls", run["embree"]),
            part("tracer wrapper (normalise, float32 casts)", tracer - run["embree"])]
    for name, label in WORK.items():
        rows.append(part(label, totals.get(name, 0.0)))
        if name == "point_to_polygons":
            rows += [part(within, totals.get(inner, 0.0), True) for inner, within in INNER.items()]
    counted = sum(row["seconds"] for row in rows if not row["inner"])
    rows.append(part("rest (ray ends, indexing, means, assembly)", wall - counted))
    return rows


def measure(patches: Patches, settings: FormFactorSettings, repeats: int) -> dict:
    """Record the stage's rays once, then time the stage and raw Embree in alternation.

    Each repetition times the plain stage and then the re-cast of its rays, so every
    ratio compares two timings taken seconds apart on the same machine state.
    """
    recorded = instrumented_stage(patches, settings)
    calls = recorded["calls"]
    triangles = PatchGeometry(patches).triangles
    stage_runs, raw_runs, builds, same, stage_rays = [], [], [], True, set()
    for _ in range(repeats):
        seconds, rays = stage_seconds(patches, settings)
        stage_runs.append(seconds)
        stage_rays.add(rays)
        seconds, build, identical = raw_embree(triangles, calls)
        raw_runs.append(seconds)
        builds.append(build)
        same = same and identical
    rays = sum(call.rays for call in calls)
    evaluations = len(patches) ** 2 * settings.samples ** 2
    segments = sum(call.rays for call in calls if call.kwargs.get("dists") is not None)
    ratios = [s / r for s, r in zip(stage_runs, raw_runs)]
    return {
        "rays": rays,
        "segment_rays": segments,
        "sky_rays": rays - segments,
        "embree_calls": len(calls),
        "point_to_polygon_evaluations": evaluations,
        "stage_ray_counts": sorted(stage_rays | {recorded["rays"]}),
        "same_answers": same,
        "stage_seconds": summary(stage_runs),
        "raw_seconds": summary(raw_runs),
        "bvh_build_seconds": statistics.median(builds),
        "stage_rays_per_second": {"median": rays / statistics.median(stage_runs),
                                  "best": rays / min(stage_runs)},
        "raw_rays_per_second": {"median": rays / statistics.median(raw_runs),
                                "best": rays / min(raw_runs)},
        "ratio": {"runs": ratios, "median": statistics.median(ratios), "min": min(ratios)},
        "instrumented_wall_seconds": recorded["wall"],
        "breakdown": breakdown(recorded),
    }
