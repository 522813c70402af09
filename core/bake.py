"""The bake pipeline on scene arrays: patches, form factors, direct light, solve, shading."""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from threadpoolctl import threadpool_limits

from . import adaptive, bright, formfactors, gather, glossy, layers, lighting, methods, shading, solvers, sparse
from .cache import FormFactorCache, cache_key
from .errors import CacheError, SceneError
from .formfactors import FormFactorSettings
from .matrix import BlockMatrix
from .matrix import solve as solve_blocks
from .geometry import PatchGeometry
from .patches import Patches, recoloured, same_geometry, subdivide
from .scene import AreaEmitters, CheckedScene, Lamps, Scene, check

Progress = Callable[[str, int, int], None]


class Here:
    """The job interface every runner offers, running jobs in this process on a few threads.

    ``run(function, jobs, on_done)`` returns results in job order, calling on_done(count
    finished) as jobs end; ``keep`` returns handles to results left where the jobs ran
    (here: the results), ``groups`` says which handles live together (so one job can
    take each group), ``fetch`` brings kept results back, ``release`` lets them go.
    The farm's runner offers the same on Dask workers.

    Jobs are pure functions, so running them on threads (Embree and numpy release the GIL)
    changes no bit; BLAS is held to one thread meanwhile, as on every worker.
    """

    def __init__(self, threads: int | None = None):
        self.threads = threads

    def __call__(self, function: Callable, jobs: Sequence[tuple],
                 on_done: Callable[[int], None] | None = None) -> list:
        threads = min(self.threads or usable_cores(), len(jobs))
        if threads <= 1:
            results = []
            for done, arguments in enumerate(jobs, 1):
                results.append(function(*arguments))
                if on_done is not None:
                    on_done(done)
            return results
        pool = ThreadPoolExecutor(threads)
        try:
            with threadpool_limits(limits=1, user_api="blas"):
                futures = [pool.submit(function, *arguments) for arguments in jobs]
                for done, future in enumerate(as_completed(futures), 1):
                    future.result()  # a failed job stops the stage now
                    if on_done is not None:
                        on_done(done)
                return [future.result() for future in futures]
        finally:
            # Ctrl-C or a failure: jobs not started are dropped, not run to the end of the stage.
            pool.shutdown(wait=True, cancel_futures=True)

    keep = __call__

    def groups(self, handles: Sequence) -> list[list[int]]:
        """Handles that live together, as index lists (here: all of them)."""
        return [list(range(len(handles)))] if len(handles) else []

    def fetch(self, handles: Sequence) -> list:
        return list(handles)

    def release(self, handles: Sequence) -> None:
        pass


# Where cgroup v2 (containers, systemd slices, batch schedulers) caps this process's CPU time.
CGROUP_CPU_MAX = Path("/sys/fs/cgroup/cpu.max")


def usable_cores() -> int:
    """Cores this process may use: its CPU affinity (taskset, a render manager), capped by
    its cgroup's CPU quota (a container given 1.5 CPUs gets 2), not all the machine has."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    try:
        quota, period = CGROUP_CPU_MAX.read_text().split()[:2]
        if quota != "max":
            cores = min(cores, math.ceil(int(quota) / int(period)))
    except (OSError, ValueError):
        pass                                 # no cgroup v2 limit readable: affinity alone
    return max(1, cores)


run_here = Here()
JobRunner = Here


@dataclass(frozen=True)
class BakeSettings:
    """Every knob of a bake on arrays (the CLI's --quality presets fill these in).

    Attributes
    ----------
    patch_size : largest patch edge, world metres
    split_over : a face's side longer than this × patch_size is cut in two at least (0: never;
        the presets' 0.5, core/patches.py ``pieces``)
    method : light transport, "dense", "sparse" or "auto" (see ``methods``)
    form_factors : how F is computed (and cached); ``sparse`` casts ``rays`` per patch
    solver : "lu", "jacobi", "gauss_seidel" or "progressive" for dense (None: "lu");
        sparse solves by Jacobi sweeps next to its rows (None or "jacobi")
    tolerance : relative residual at which iterative solvers stop
    reciprocity : average A_i F_ij and A_j F_ji before solving (dense)
    light_samples : points per patch edge for lamps and area emitters
    gather_rays : rays per shading node of the final gather; 0 shows patch values
        averaged at the nodes instead
    memory_budget : bytes a bake may take (None: half the free memory); a bigger bake
        is refused before it starts
    pixel_emitters : whether the render lights camera samples by area lights and emissive
        faces too where their light varies across a patch (lamps always): sharper soft
        shadows, ~10× the render's time (bench/cycles_compare.py)
    refine_passes : rounds of adaptive refinement: patches whose light varies across them
        by more than ``refine_threshold`` (relative) split 2×2, down to patch_size / 8,
        while the elements stay within ``element_budget`` (None: 4× the initial patches)
    bright_patches : at most this many of the brightest patches are integrated exactly at
        the gather's nodes instead of sampled by its rays (``core/bright.py``); 0: none
    """

    patch_size: float = 0.1
    split_over: float = 0.0
    method: str = "dense"
    form_factors: FormFactorSettings = field(default_factory=FormFactorSettings)
    solver: str | None = None
    tolerance: float = 1e-6
    reciprocity: bool = False
    light_samples: int = 2
    gather_rays: int = 0
    memory_budget: int | None = None
    refine_passes: int = 0
    pixel_emitters: bool = False
    refine_threshold: float = 0.5
    element_budget: int | None = None
    bright_patches: int = bright.MOST


@dataclass
class Bake:
    """Everything a bake computed, as arrays.

    Attributes
    ----------
    checked : the validated scene (skipped faces counted there)
    patches, geometry : the patches and their ray tracer
    matrix : F in row blocks, held by the runner (``form_factors`` fetches all of it)
    escape : (n,) float32 share of each hemisphere open to sky
    direct : (n, 3) irradiance from lamps, area emitters and sky
    emitted : (n, 3) E of the system: π·L_e + ρ·direct
    solution : the solver's result (radiosity B (n, 3))
    irradiance : (n, 3) all light arriving at each patch, H = direct + F·B
    node_radiance : (q, 3) radiance B/π averaged at shading nodes
    node_irradiance : (q, 3) H/π averaged at shading nodes (lighting without albedo)
    corner_radiance, corner_irradiance : (c, 3) the same at the scene's corners: the front
        side, or the back for the objects in ``backlit``
    seconds : per stage, summed over the refinement passes ("refine": choosing what to
        refine); passes : each pass's own seconds, the first bake's first; rays : all rays
        cast (those of direct light only when it ran in this process)
    cache_status : "hit", "miss" or "off" for the form-factor cache, "reused" for F taken
        from an earlier bake
    method : the light-transport method that ran ("dense" or "sparse")
    gather : the final gather's rows and frames (None without a final gather)
    key : what F depends on (geometry and settings), as the cache keys it
    settings : the settings the bake ran with, the method's defaults filled in
    lights_key : what the direct light depends on besides geometry (a digest of the lights)
    node_direct : (q, 3) direct irradiance at the gather's nodes (None without a gather)
    node_lamp_direct : (q, 3) the lamps' part of it (what samples replace where their
        shadows cross a patch)
    gather_cache_status : as cache_status, for the final gather's rows
    elements : {"initial": patches subdivision made, "final": after adaptive refinement}
    backlit : (k,) int64 ids of the objects lit on the backs of their faces, whose corners
        show the back side (``shading.backlit_objects``)
    bright : the gather's brightest patches and their exact rows (None without a gather)
    warnings : one-line messages for the user (a discarded cache file, say)
    """

    checked: CheckedScene
    patches: Patches
    geometry: PatchGeometry
    matrix: BlockMatrix
    escape: np.ndarray
    direct: np.ndarray
    emitted: np.ndarray
    solution: solvers.Solution
    irradiance: np.ndarray
    node_radiance: np.ndarray
    node_irradiance: np.ndarray
    corner_radiance: np.ndarray
    corner_irradiance: np.ndarray
    seconds: dict
    rays: int
    cache_status: str = "off"
    warnings: list = field(default_factory=list)
    method: str = "dense"
    gather: gather.GatherMap | None = None
    key: str = ""
    settings: BakeSettings | None = None
    lights_key: str = ""
    node_direct: np.ndarray | None = None
    node_lamp_direct: np.ndarray | None = None
    gather_cache_status: str = "off"
    elements: dict = field(default_factory=dict)
    backlit: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    passes: list = field(default_factory=list)
    bright: bright.BrightLight | None = None

    @property
    def shown(self) -> np.ndarray:
        """(p,) bool: the patches on the side the corners show (the front, or the back of
        a backlit object's faces): what a report's means are taken over."""
        owner = self.checked.scene.object_id
        if owner is None or len(self.backlit) == 0:
            return self.patches.side > 0
        back = np.isin(owner[self.patches.face], self.backlit)
        return np.where(back, self.patches.side < 0, self.patches.side > 0)

    @property
    def patch_radiance(self) -> np.ndarray:
        """The diffuse radiance each patch shows along its normal, (n, 3): B/π for Lambert,
        less what layers reflect (which the system carries on, but Cycles' diffuse passes
        do not show)."""
        return _shown_radiance(self.patches, self.irradiance)

    def pixel_direct(self):
        """What a render needs to light samples directly where a shadow edge or a light's
        falloff crosses a patch, or None without lights or a final gather
        (``render.PixelDirect``).

        Lamps by shadow rays per sample (PIXEL_SHADOW_RAYS to a lamp with a size, for its
        soft shadow); with ``settings.pixel_emitters``, area lights and emissive faces too,
        integrated exactly (the contour integral) with PIXEL_SHADOW_RAYS shadow rays per
        sample, which the samples of a pixel average. What the samples replace is the very
        light the nodes were given, so their noise does not show as patches.
        """
        from .render import PixelDirect

        scene = self.checked.scene
        faces = lighting.face_emitters(self.checked) if self.settings.pixel_emitters else None
        faces = faces if faces is not None else AreaEmitters.none()
        area = scene.area_emitters if self.settings.pixel_emitters else AreaEmitters.none()
        if self.gather is None or not (len(scene.lamps) or len(area) or len(faces)):
            return None
        lights = lighting.DirectLights(scene.lamps, area, faces, np.zeros(3), PIXEL_SHADOW_RAYS)
        frames = self.gather.frames
        # Nodes that gathered from their inner point, half way into their patch: on a
        # contact's outline, or buried (most rays on backs; a ceiling over a two-sided lamp
        # 20 mm down is too).
        moved = np.all(self.gather.points == frames.inner, axis=1)
        # The nodes' own direct light of the same lights is what the samples replace: the
        # lamps' alone, or everything that lights directly.
        node_direct = self.node_direct if self.settings.pixel_emitters else self.node_lamp_direct
        return PixelDirect.where_sharp(self.patches, lights, node_direct, frames.normals, moved)

    @property
    def form_factors(self) -> np.ndarray:
        """All of F, (n, n) float32, fetched from wherever its blocks are."""
        return self.matrix.dense()


# The two kinds of F: the job that makes a row block, and how blocks come back from the cache.
JOBS = {"dense": formfactors.compute_block, "sparse": sparse.compute_block}


def form_factor_matrix(geometry: PatchGeometry, settings: FormFactorSettings,
                       run: JobRunner = run_here, progress: Progress | None = None,
                       kind: str = "dense") -> BlockMatrix:
    """All rows of F (dense or sparse) as independent row-block jobs, kept where they were computed."""
    n = len(geometry.patches)
    jobs = [(geometry, lo, hi, settings) for lo, hi in formfactors.row_blocks(n, settings)]
    tick = None if progress is None else (lambda done: progress("form_factors", done, len(jobs)))
    return BlockMatrix(run, run.keep(JOBS[kind], jobs, tick), n)


def compute_form_factors(geometry: PatchGeometry, settings: FormFactorSettings,
                         run: JobRunner = run_here, progress: Progress | None = None
                         ) -> tuple[np.ndarray, np.ndarray, int]:
    """All of F (n, n) float32 here, the escape fractions (n,) and the rays cast."""
    matrix = form_factor_matrix(geometry, settings, run, progress)
    try:
        escape, rays = matrix.summaries()
        return matrix.dense(), escape, rays
    finally:
        matrix.release()


def cached_form_factors(geometry: PatchGeometry, settings: FormFactorSettings,
                        cache: FormFactorCache | None, run: JobRunner = run_here,
                        progress: Progress | None = None, warnings: list | None = None,
                        kind: str = "dense"):
    """F (in blocks, dense or sparse) and escape from the cache when it has them, else
    computed and stored.

    Returns (matrix, escape, rays, status); a cache that cannot be written costs a
    warning, not the bake. Computed blocks stay where they were made; only the cache
    file sees all of F, streamed to it block by block.
    """
    warnings = [] if warnings is None else warnings
    n = len(geometry.patches)
    boundaries = formfactors.row_blocks(n, settings)
    key = cache_key(geometry.patches, settings, kind) if cache is not None else None
    if cache is not None:
        found = cache.load(key, n, boundaries if kind == "sparse" else None)
        if found.warning:
            warnings.append(found.warning)
        if found.status == "hit":
            blocks = found.matrix if kind == "sparse" else [
                formfactors.FormFactorBlock(lo, hi, found.matrix[lo:hi], found.escape[lo:hi], 0)
                for lo, hi in boundaries]
            return BlockMatrix(run_here, blocks, n), found.escape, 0, "hit"
    matrix = form_factor_matrix(geometry, settings, run, progress, kind)
    escape, rays = matrix.summaries()
    if cache is None:
        return matrix, escape, rays, "off"
    try:
        if kind == "sparse":
            cache.store_sparse(key, matrix.blocks(), escape)
        else:
            cache.store(key, matrix.row_blocks(), escape)
    except CacheError as error:
        warnings.append(str(error))
    return matrix, escape, rays, "miss"


def cached_gather(geometry: PatchGeometry, settings: BakeSettings, cache: FormFactorCache | None,
                  run: JobRunner = run_here, progress: Progress | None = None,
                  warnings: list | None = None) -> tuple[gather.GatherMap, str]:
    """The final gather's rows (kept where computed) from the cache or computed and stored.

    Like F, they depend on geometry and settings alone, so a re-bake after a colour or
    light change gathers again without a ray.
    """
    warnings = [] if warnings is None else warnings
    patches = geometry.patches
    frames = gather.node_frames(patches)
    rays, q = settings.gather_rays, len(frames)
    boundaries = gather.node_blocks(q, rays)
    key = None
    if cache is not None:
        key = cache_key(patches, replace(settings.form_factors, rays=rays, method="hemisphere"), "gather")
        found = cache.load(key, q, boundaries, columns=len(patches), extra=3)   # with each node's point
        if found.warning:
            warnings.append(found.warning)
        if found.status == "hit":
            blocks = [gather.GatherRows(rows, found.extra[rows.start:rows.stop]) for rows in found.matrix]
            return gather.GatherMap(frames, BlockMatrix(run_here, blocks, q), found.extra, found.escape, rays), "hit"
    matrix = gather.gather_matrix(geometry, frames, rays, settings.form_factors.seed, run, progress)
    escape, cast = matrix.summaries()
    points = gather.gathered_points(matrix)
    found = gather.GatherMap(frames, matrix, points, escape, rays, cast)
    if cache is None:
        return found, "off"
    try:
        cache.store_sparse(key, (block.rows for block in matrix.blocks()), escape, columns=len(patches),
                           extra=points)
    except CacheError as error:
        warnings.append(str(error))
    return found, "miss"


def bake(scene: Scene, settings: BakeSettings = BakeSettings(), run: JobRunner = run_here,
         progress: Progress | None = None, cache: FormFactorCache | None = None,
         announce: Callable[[str], None] | None = None, reuse: Bake | None = None,
         preview: Callable[[str, np.ndarray], None] | None = None) -> Bake:
    """Bake diffuse global illumination for a scene given as arrays.

    ``preview`` receives what the colours look like so far, as (what it is, (c, 3)
    radiance at the scene's corners): the direct light as soon as it is known, then the
    solved light before the final gather, for each round of refinement.

    ``announce`` receives one line saying which method runs and the memory it needs,
    before any work; a bake over the memory budget raises SceneError instead.
    ``reuse`` is an earlier bake whose form factors and gather stay valid if the geometry
    and settings are the same (a re-solve after a colour, emission or light change):
    they are taken from it, and no ray is cast for them.
    """
    clock = time.perf_counter()
    checked = check(scene)
    kept = (reuse is not None and same_geometry(reuse.checked.scene, scene)
            and reuse.settings.patch_size == settings.patch_size)
    if kept:
        # A re-solve keeps the earlier bake's elements (refined or not), so its F stays valid;
        # only their materials are read anew, without subdividing or refining again.
        patches, initial = recoloured(reuse.patches, checked), reuse.elements["initial"]
    else:
        patches = subdivide(checked, settings.patch_size, settings.memory_budget, progress, settings.split_over)
        initial = len(patches)
    result = _bake_elements(scene, checked, patches, settings, run, progress, cache, announce, reuse,
                            time.perf_counter() - clock, preview)
    budget = settings.element_budget or 4 * initial
    result.passes = [dict(result.seconds)]
    refining = 0.0                            # choosing the elements to refine, every pass
    for _ in range(0 if kept else settings.refine_passes):
        clock = time.perf_counter()
        finer = adaptive.refine(checked, result.patches, result.node_irradiance, settings.refine_threshold,
                                settings.patch_size / 8, budget)
        refining += time.perf_counter() - clock
        if finer is None:
            break
        earlier = result
        result = _bake_elements(scene, checked, finer, settings, run, progress, cache, announce, None, 0.0,
                                preview)
        earlier.matrix.release()
        if earlier.bright is not None:
            earlier.bright.release()
        result.passes = earlier.passes + [dict(result.seconds)]
        result.seconds = {k: result.seconds[k] + earlier.seconds.get(k, 0.0) for k in result.seconds}
        result.rays += earlier.rays
        result.warnings = earlier.warnings + result.warnings
    result.seconds["refine"] = refining
    result.elements = {"initial": initial, "final": len(result.patches)}
    skipped = checked.skipped_warning()
    # Once each: F and the gather (and every refinement pass) share one cache, whose
    # trouble each would report again.
    result.warnings = list(dict.fromkeys(([skipped] if skipped else []) + result.warnings))
    return result


def _bake_elements(scene: Scene, checked: CheckedScene, patches: Patches, settings: BakeSettings, run: JobRunner,
                   progress: Progress | None, cache: FormFactorCache | None,
                   announce: Callable[[str], None] | None, reuse: Bake | None, subdivided: float,
                   preview: Callable[[str, np.ndarray], None] | None = None) -> Bake:
    """The bake of one set of elements: transport, direct light, solve and display."""
    seconds = {}
    warnings: list[str] = []
    clock = time.perf_counter()
    plan = methods.plan(settings.method, len(patches), settings.form_factors, settings.memory_budget,
                        settings.gather_rays, settings.solver)
    if announce is not None:
        announce(plan.describe())
    settings = _resolved(settings, plan.method)
    kind = "sparse" if plan.method == "sparse" else "dense"
    key = cache_key(patches, settings.form_factors, kind)
    same = reuse is not None and reuse.key == key and reuse.settings.reciprocity == settings.reciprocity
    geometry = reuse.geometry.recoloured(patches) if same else PatchGeometry(patches)
    if progress is not None:
        progress("patches", 1, 1)             # the patches and their ray tracer are made; a cancel stops here
    faces = lighting.face_emitters(checked)
    exact_faces = faces if faces is not None else AreaEmitters.none()
    # Emissive faces are integrated exactly for display always, and for the patches too by
    # the sparse method, whose sampled rows would otherwise find a small lamp by chance.
    faces_direct = plan.method == "sparse"
    seconds["patches"] = subdivided + time.perf_counter() - clock

    clock = time.perf_counter()
    if same:
        matrix, escape, rays, cache_status = reuse.matrix, reuse.escape, 0, "reused"
    else:
        matrix, escape, rays, cache_status = cached_form_factors(geometry, settings.form_factors, cache, run,
                                                                 progress, warnings, kind)
        if settings.reciprocity and kind == "dense":  # needs F and its transpose together: done here, for small scenes
            F = formfactors.enforce_reciprocity(matrix.dense(), patches.areas)
            matrix.release()
            matrix = BlockMatrix(run_here, [formfactors.FormFactorBlock(lo, hi, F[lo:hi], escape[lo:hi], 0)
                                            for lo, hi in formfactors.row_blocks(len(patches),
                                                                                 settings.form_factors)],
                                 len(patches))
    seconds["form_factors"] = time.perf_counter() - clock
    solvers.check_steady_state(patches.rho, escape)

    clock = time.perf_counter()
    before = geometry.tracer.all_rays
    patch_lights = lighting.DirectLights(scene.lamps, scene.area_emitters,
                                         exact_faces if faces_direct else AreaEmitters.none(), scene.sky)
    lights_key = patch_lights.fingerprint()
    # Direct light depends on geometry and lights alone: a re-solve after a colour change
    # keeps it; one after a lamp change casts its shadow rays again.
    same_lights = same and reuse.lights_key == lights_key
    direct = reuse.direct if same_lights else _direct(geometry, patch_lights, escape, settings, run)
    rays += geometry.tracer.all_rays - before
    own = np.pi * patches.emission  # what emitters give by themselves
    transported = faces_direct and faces is not None
    # The specular share of the lights' direct light goes where the lobes send it (core/glossy.py).
    sent = glossy.redirect(geometry, patch_lights, direct - np.pi * np.asarray(scene.sky)[None, :] * escape[:, None],
                           settings.form_factors.seed)
    reflected = (np.maximum(_direct_reflectance(patches, patch_lights) * direct - sent.taken, 0.0)
                 + patches.rho * sent.landed)
    emitted = reflected if transported else own + reflected
    on_sweep = _bounce_previews(preview, patches, direct + sent.landed, settings.solver, matrix, emitted)
    solution = solve_blocks(settings.solver, matrix, patches.rho, emitted, patches.areas, settings.tolerance,
                            on_sweep)
    if transported:  # solved for the reflected light only; emitters add their own
        solution = replace(solution, radiosity=solution.radiosity + own)
    emitted = own + reflected
    seconds["solve"] = time.perf_counter() - clock

    # What reaches others through the form factors: all of B, less the emission of faces
    # that are integrated exactly as lights.
    exact_own = own if faces is not None else 0.0
    irradiance = direct + sent.landed + matrix.product(solution.radiosity - (own if transported else 0.0))
    if preview is not None:
        preview("solved", _corner_preview(patches, irradiance))
    clock = time.perf_counter()
    found = node_direct = node_lamp_direct = lit = None
    gather_status = "off"
    if settings.gather_rays > 0:
        if same and reuse.gather is not None and reuse.gather.rays == settings.gather_rays:
            found, gather_status = reuse.gather, "reused"
        else:
            found, gather_status = cached_gather(geometry, settings, cache, run, progress, warnings)
        if same_lights and found is reuse.gather and reuse.node_direct is not None:
            node_direct, node_lamp_direct = reuse.node_direct, reuse.node_lamp_direct
        else:
            before = geometry.tracer.all_rays
            node_lamp_direct, node_direct = _node_direct(geometry, scene, exact_faces, found, settings, run)
            rays += geometry.tracer.all_rays - before
        exitance = solution.radiosity - exact_own
        earlier = (reuse.bright if same and found is reuse.gather and reuse.bright is not None
                   and reuse.settings.bright_patches == settings.bright_patches else None)
        lit = bright.bright_light(geometry, found, exitance, settings.form_factors.seed, run,
                                  settings.bright_patches, earlier)
        rays += 0 if lit is earlier else lit.rays_cast
        node_irradiance = (gather.irradiance(found, node_direct, lit.sampled(exitance), scene.sky)
                           + lit.product(exitance, len(found.frames))
                           + shading.node_values(patches, sent.landed)) / np.pi
        rays += found.rays_cast if gather_status != "reused" else 0
        node_radiance = (shading.node_values(patches, patches.shown()) * node_irradiance
                         + shading.node_values(patches, patches.emission))
    else:
        # B/π, but with what layers reflect left out of what is shown (the same for Lambert).
        node_radiance = shading.node_values(patches, _shown_radiance(patches, irradiance))
        node_irradiance = shading.node_values(patches, irradiance / np.pi)
    seconds["gather"] = time.perf_counter() - clock
    backlit = shading.backlit_objects(patches, scene.object_id, irradiance)
    back = shading.corners_of_objects(scene.face_starts, scene.object_id, backlit)
    return Bake(checked, patches, geometry, matrix, escape, direct, emitted, solution, irradiance,
                node_radiance, node_irradiance, shading.corner_values(patches, node_radiance, back),
                shading.corner_values(patches, node_irradiance, back), seconds, rays, cache_status, warnings,
                plan.method, found, key, settings, lights_key, node_direct, node_lamp_direct, gather_status,
                backlit=backlit, bright=lit)


def _node_direct(geometry, scene, exact_faces, found, settings: BakeSettings, run) -> tuple:
    """Direct irradiance at the gather's nodes, (q, 3): the lamps' part and the whole."""
    rays = display_shadow_rays(settings.gather_rays)
    seed = settings.form_factors.seed
    none = AreaEmitters.none()
    lamps = np.zeros((len(found.frames), 3))
    if len(scene.lamps):
        lamps = gather.direct(geometry, lighting.DirectLights(scene.lamps, none, none, np.zeros(3), rays),
                              found, seed, run)
    if not (len(scene.area_emitters) or len(exact_faces)):
        return lamps, lamps
    others = lighting.DirectLights(Lamps.none(), scene.area_emitters, exact_faces, scene.sky, rays)
    return lamps, lamps + gather.direct(geometry, others, found, seed, run)


# The live preview shows a new bounce at most this often (seconds): each costs a pass
# over the corners here and a write-back in Blender.
PREVIEW_SECONDS = 0.25


def _bounce_previews(preview, patches: Patches, arriving: np.ndarray, solver: str, matrix: BlockMatrix,
                     emitted: np.ndarray):
    """The live preview while the light bounces: the direct light now; then, for Jacobi,
    what each sweep has gathered (returned as its ``on_sweep``), at most every
    PREVIEW_SECONDS; a direct solver has no sweeps, so its one bounce (F·E, one product)
    is shown before it starts. None without a preview."""
    if preview is None:
        return None
    preview("direct light", _corner_preview(patches, arriving))
    if solver != "jacobi":
        preview("one bounce", _corner_preview(patches, arriving + matrix.product(emitted)))
        return None
    shown = [-np.inf]

    def on_sweep(sweep: int, gathered: np.ndarray) -> None:
        if time.perf_counter() - shown[0] >= PREVIEW_SECONDS:
            preview(f"{sweep} bounce{'s' if sweep > 1 else ''}", _corner_preview(patches, arriving + gathered))
            shown[0] = time.perf_counter()

    return on_sweep


def _corner_preview(patches: Patches, irradiance: np.ndarray) -> np.ndarray:
    """Radiance shown at the scene's corners under patch irradiance H, (c, 3): patch values
    averaged at the nodes, before the final gather refines them."""
    return shading.corner_values(patches, shading.node_values(patches, _shown_radiance(patches, irradiance)))


def _shown_radiance(patches: Patches, irradiance: np.ndarray) -> np.ndarray:
    """Radiance each patch shows along its normal under irradiance H, (p, 3)."""
    return patches.shown() * irradiance / np.pi + patches.emission


def _direct_reflectance(patches: Patches, lights) -> np.ndarray:
    """Reflectance of each patch for its direct light, (p, 3): ``rho``, but a layer reflects
    light from a lamp overhead less than the light from everywhere ``rho`` assumes."""
    if not patches.layers:
        return patches.rho
    rho = patches.rho.copy()
    weights, cosines = lighting.incidence(lights, patches.centres, patches.normals)
    for index, layer in enumerate(patches.layers):
        chosen = patches.layer == index
        rho[chosen] = layers.direct_transport(layer, patches.base[chosen], weights[chosen], cosines[chosen])
    return rho


# Shadow rays per camera sample and area light where light is computed per sample: a
# pixel's samples (aa²) average their noise.
PIXEL_SHADOW_RAYS = 4


def display_shadow_rays(gather_rays: int) -> int:
    """Shadow rays per shading node and area light: a penumbra on display needs more than
    the patches' 4 (16 for the medium preset's 256 gather rays, 64 for high's 1024)."""
    return max(16, gather_rays // 16)


def _resolved(settings: BakeSettings, method: str) -> BakeSettings:
    """Settings with the method's own defaults filled in; a solver it cannot use is refused."""
    if method == "dense":
        return replace(settings, method=method, solver=settings.solver or "lu")
    if settings.solver not in (None, "jacobi"):
        raise SceneError(f"the sparse method solves by Jacobi sweeps next to its rows, not by "
                         f"{settings.solver!r}: leave the solver out, or choose the dense method")
    return replace(settings, method=method, solver="jacobi",
                   form_factors=replace(settings.form_factors, method="hemisphere"))


def _direct(geometry: PatchGeometry, lights, escape: np.ndarray, settings: BakeSettings,
            run: JobRunner) -> np.ndarray:
    """Direct irradiance of every patch (n, 3), as row-block jobs of the form-factor stage's
    size, and one job per lamp whose light falls between some patch's sample points: its
    rays bring that light to those patches (``lighting.lamp_flux``)."""
    n = len(geometry.patches)
    samples, seed = settings.light_samples, settings.form_factors.seed
    jobs = [(geometry, lights, escape[lo:hi], lo, hi, samples, seed)
            for lo, hi in formfactors.row_blocks(n, settings.form_factors)]
    parts = run(lighting.direct_irradiance, jobs)
    direct = np.concatenate(parts) if parts else np.zeros((0, 3))
    narrow = [(geometry, lights.lamps, index, samples, seed)
              for index in lighting.footprint_lamps(lights.lamps, geometry.patches, samples)]
    for patch, irradiance in run(lighting.lamp_flux, narrow) if narrow else ():
        direct[patch] += irradiance
    return direct
