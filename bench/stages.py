"""Per-stage wall seconds of a Cornell box bake: patches, form factors, solvers and render."""

from __future__ import annotations

import statistics
import time
from typing import Callable

import numpy as np

from goral.core import lighting, render, samples, solvers
from goral.core.bake import Bake, BakeSettings, bake, compute_form_factors
from goral.core.formfactors import FormFactorSettings
from goral.core.geometry import PatchGeometry
from goral.core.patches import subdivide
from goral.core.scene import CheckedScene, Scene

SOLVERS = ("lu", "jacobi", "gauss_seidel", "progressive")
# Patch sizes searched, metres: 20 mm (about 6000 patches) to 200 mm (about 70).
GRID = np.arange(0.020, 0.2001, 0.0005)


def summary(runs: list[float]) -> dict:
    """Wall seconds of repeated runs: every run, the best and the median."""
    return {"runs": runs, "min": min(runs), "median": statistics.median(runs)}


def timed(function: Callable[[], object], repeats: int) -> tuple[dict, object]:
    """Call ``function`` ``repeats`` times; its :func:`summary` and the last result."""
    runs, result = [], None
    for _ in range(repeats):
        clock = time.perf_counter()
        result = function()
        runs.append(time.perf_counter() - clock)
    return summary(runs), result


def patch_size_for(checked: CheckedScene, target: int) -> tuple[float, int, list]:
    """The patch size, on a 0.5 mm grid, whose patch count is closest to ``target``.

    The count falls in steps as the size grows; among the sizes of the best step the
    middle one is taken, so a small change in subdivision does not flip the count.

    Returns
    -------
    size : float, metres
    count : int
    tried : list of (size, count)
    """
    tried = [(size, len(subdivide(checked, size))) for size in np.round(GRID, 4)]
    best = min(abs(count - target) for _, count in tried)
    plateau = [(size, count) for size, count in tried if abs(count - target) == best]
    size, count = plateau[len(plateau) // 2]
    return float(size), count, tried


def row(stage: str, variant: str, seconds: dict, paper: str | None, detail: str = "") -> dict:
    """One line of the stage table; ``paper`` names the paper's stage it compares with."""
    return {"stage": stage, "variant": variant, "seconds": seconds, "paper": paper, "detail": detail}


def measure(scene: Scene, patch_size: float, resolution: tuple[int, int],
            repeats: int) -> tuple[Bake, list[dict]]:
    """Bake once (analytic form factors, LU), then time every stage but the analytic
    form factors, which :mod:`rays` times side by side with raw Embree.

    Returns the bake (its form factors and radiance feed the solve and render rows)
    and the rows of the stage table.
    """
    baked = bake(scene, BakeSettings(patch_size=patch_size))
    patches, checked = baked.patches, baked.checked
    rows = []

    seconds, _ = timed(lambda: PatchGeometry(subdivide(checked, patch_size)), repeats)
    rows.append(row("patches", "subdivide + triangles", seconds, None, f"{len(patches)} patches"))

    hemisphere = FormFactorSettings(method="hemisphere")
    seconds, (_, _, rays) = timed(lambda: compute_form_factors(PatchGeometry(patches), hemisphere),
                                  repeats)
    rows.append(row("form factors", f"hemisphere, {hemisphere.rays} rays/patch", seconds,
                    "form_factors", f"{rays:,} rays"))

    settings = BakeSettings()
    lights = lighting.DirectLights(scene.lamps, scene.area_emitters, lighting.face_emitters(baked.checked),
                                   scene.sky)
    seconds, _ = timed(lambda: lighting.direct_irradiance(
        baked.geometry, lights, baked.escape, 0, len(patches), settings.light_samples,
        settings.form_factors.seed), repeats)
    rows.append(row("direct light", "lamps, emitters, sky", seconds, None,
                    f"{len(scene.lamps)} lamps, {len(scene.area_emitters)} area emitters; "
                    "in bake's 'solve' seconds"))

    for method in SOLVERS:
        seconds, solution = timed(lambda: solvers.solve(method, baked.form_factors, patches.rho,
                                                        baked.emitted, patches.areas,
                                                        settings.tolerance), repeats)
        rows.append(row("solve", f"{method}, 3 bands", seconds, "solve",
                        f"{solution.iterations} iterations, residual {solution.residual:.1e}"))

    camera = samples.cornell_camera(*resolution)
    for aa in (1, 2):
        seconds, _ = timed(lambda: render.render(baked.geometry, baked.node_irradiance,
                                                 checked.scene.sky, camera, aa=aa), repeats)
        rows.append(row("render", f"{resolution[0]}×{resolution[1]}, aa={aa}", seconds, "render",
                        f"{resolution[0] * resolution[1] * aa * aa:,} camera rays"))
    return baked, rows
