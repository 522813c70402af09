"""The bake pipeline on scene arrays: patches, form factors, direct light, solve, shading."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from . import formfactors, lighting, shading, solvers
from .cache import FormFactorCache, cache_key
from .errors import CacheError, SceneError
from .formfactors import FormFactorSettings
from .geometry import PatchGeometry
from .patches import Patches, subdivide
from .scene import CheckedScene, Scene, check

# run(function, argument tuples, on_done) -> results in the same order, calling
# on_done(count finished) as jobs end. The default runs jobs here, one after another;
# the farm passes one that runs them on Dask workers.
JobRunner = Callable[[Callable, Sequence[tuple], Callable[[int], None] | None], list]
Progress = Callable[[str, int, int], None]


def run_here(function: Callable, jobs: Sequence[tuple], progress: Callable[[int], None] | None = None) -> list:
    """Run jobs in this process, in order."""
    results = []
    for done, arguments in enumerate(jobs, 1):
        results.append(function(*arguments))
        if progress is not None:
            progress(done)
    return results


@dataclass(frozen=True)
class BakeSettings:
    """Every knob of a bake on arrays (the CLI's --quality presets fill these in).

    Attributes
    ----------
    patch_size : largest patch edge, world metres
    form_factors : how F is computed (and cached)
    solver : "lu", "jacobi", "gauss_seidel" or "progressive"
    tolerance : relative residual at which iterative solvers stop
    reciprocity : average A_i F_ij and A_j F_ji before solving
    light_samples : points per patch edge for lamps and area emitters
    """

    patch_size: float = 0.1
    form_factors: FormFactorSettings = field(default_factory=FormFactorSettings)
    solver: str = "lu"
    tolerance: float = 1e-6
    reciprocity: bool = False
    light_samples: int = 2


@dataclass
class Bake:
    """Everything a bake computed, as arrays.

    Attributes
    ----------
    checked : the validated scene (skipped faces counted there)
    patches, geometry : the patches and their ray tracer
    form_factors : (n, n) float32; escape : (n,) float32 share of each hemisphere open to sky
    direct : (n, 3) irradiance from lamps, area emitters and sky
    emitted : (n, 3) E of the system: π·L_e + ρ·direct
    solution : the solver's result (radiosity B (n, 3))
    irradiance : (n, 3) all light arriving at each patch, H = direct + F·B
    node_radiance : (q, 3) radiance B/π averaged at shading nodes
    node_irradiance : (q, 3) H/π averaged at shading nodes (lighting without albedo)
    corner_radiance, corner_irradiance : (c, 3) the same at the scene's corners, front side
    seconds : per stage; rays : all rays cast
    cache_status : "hit", "miss" or "off" for the form-factor cache
    warnings : one-line messages for the user (a discarded cache file, say)
    """

    checked: CheckedScene
    patches: Patches
    geometry: PatchGeometry
    form_factors: np.ndarray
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


def compute_form_factors(geometry: PatchGeometry, settings: FormFactorSettings,
                         run: JobRunner = run_here, progress: Progress | None = None
                         ) -> tuple[np.ndarray, np.ndarray, int]:
    """All rows of F, computed as independent row-block jobs."""
    n = len(geometry.patches)
    jobs = [(geometry, lo, hi, settings) for lo, hi in formfactors.row_blocks(n, settings)]
    tick = None if progress is None else (lambda done: progress("form_factors", done, len(jobs)))
    blocks = run(formfactors.compute_block, jobs, tick)
    return formfactors.assemble(blocks, n)


def cached_form_factors(geometry: PatchGeometry, settings: FormFactorSettings,
                        cache: FormFactorCache | None, run: JobRunner = run_here,
                        progress: Progress | None = None, warnings: list | None = None):
    """F and escape from the cache when it has them, else computed and stored.

    Returns (F, escape, rays, status); a cache that cannot be written costs a warning,
    not the bake.
    """
    warnings = [] if warnings is None else warnings
    if cache is None:
        return (*compute_form_factors(geometry, settings, run, progress), "off")
    key = cache_key(geometry.patches, settings)
    found = cache.load(key, len(geometry.patches))
    if found.warning:
        warnings.append(found.warning)
    if found.status == "hit":
        return found.matrix, found.escape, 0, "hit"
    F, escape, rays = compute_form_factors(geometry, settings, run, progress)
    try:
        cache.store(key, F, escape)
    except CacheError as error:
        warnings.append(str(error))
    return F, escape, rays, "miss"


def _check_memory(patch_count: int) -> None:
    """Refuse a dense F that cannot fit, before spending hours on it.

    F is float32 and the solvers work on a float64 copy: 12 bytes per entry.
    """
    needed = 12 * patch_count ** 2
    try:
        available = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return
    if needed > 0.6 * available:
        raise SceneError(f"{patch_count} patches need {needed / 2**30:.1f} GiB for the form-factor matrix, "
                         f"more than this machine's {available / 2**30:.1f} GiB allows: raise --patch-size, "
                         "use --quality draft, or reduce subdivision levels")


def bake(scene: Scene, settings: BakeSettings = BakeSettings(), run: JobRunner = run_here,
         progress: Progress | None = None, cache: FormFactorCache | None = None) -> Bake:
    """Bake diffuse global illumination for a scene given as arrays."""
    seconds = {}
    warnings: list[str] = []
    clock = time.perf_counter()
    checked = check(scene)
    patches = subdivide(checked, settings.patch_size)
    _check_memory(len(patches))
    geometry = PatchGeometry(patches)
    seconds["patches"] = time.perf_counter() - clock

    clock = time.perf_counter()
    F, escape, rays, cache_status = cached_form_factors(geometry, settings.form_factors, cache, run,
                                                        progress, warnings)
    if settings.reciprocity:
        F = formfactors.enforce_reciprocity(F, patches.areas)
    seconds["form_factors"] = time.perf_counter() - clock

    clock = time.perf_counter()
    before = geometry.tracer.rays_cast
    direct = lighting.direct_irradiance(geometry, scene.lamps, scene.area_emitters, scene.sky,
                                        escape, 0, len(patches), settings.light_samples,
                                        settings.form_factors.seed)
    rays += geometry.tracer.rays_cast - before
    emitted = np.pi * patches.emission + patches.rho * direct
    solution = solvers.solve(settings.solver, F, patches.rho, emitted, patches.areas,
                             settings.tolerance)
    seconds["solve"] = time.perf_counter() - clock

    irradiance = direct + F.astype(np.float64) @ solution.radiosity
    node_radiance = shading.node_values(patches, shading.radiance(solution.radiosity))
    node_irradiance = shading.node_values(patches, irradiance / np.pi)
    return Bake(checked, patches, geometry, F, escape, direct, emitted, solution, irradiance,
                node_radiance, node_irradiance, shading.corner_values(patches, node_radiance),
                shading.corner_values(patches, node_irradiance), seconds, rays, cache_status, warnings)
