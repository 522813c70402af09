"""The memory guard's estimate against what a dense bake and a render really allocate
(tracemalloc sees numpy's arrays: F, its blocks and the solvers' systems and copies; the
render's tiles, image and samples), and sizes refused before anything is allocated."""

import dataclasses
import json
import os
import re
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from goral.core import images, methods, render
from goral.core.bake import BakeSettings, Here, bake
from goral.core.errors import SceneError
from goral.core.formfactors import FormFactorSettings
from goral.core.patches import subdivide
from goral.core.samples import cornell_box, cornell_camera
from goral.core.scene import Lamps, Scene, check


@pytest.fixture(scope="module")
def compiled():
    """A first bake loads the compiled kernels (numba's one-off, ~25 MiB of Python objects
    that tracemalloc counts), which is no part of a bake's arrays."""
    bake(cornell_box(), BakeSettings(patch_size=0.25, method="dense", gather_rays=0))


@pytest.mark.parametrize("solver", ["jacobi", "gauss_seidel", "progressive"])   # LU: below
def test_the_estimate_covers_a_dense_bake_s_peak_without_doubling_it(solver, compiled):
    settings = BakeSettings(patch_size=0.035, method="dense", solver=solver, gather_rays=0,
                            form_factors=FormFactorSettings(samples=1), tolerance=1e-4)
    tracemalloc.start()
    try:
        result = bake(cornell_box(), settings)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    estimate = methods.estimate("dense", len(result.patches), settings.form_factors, 0, solver)
    assert len(result.patches) > 1500
    assert peak <= estimate <= 2 * peak, (peak / 2 ** 20, estimate / 2 ** 20)


# In a process of its own: one that has run other tests holds freed pages the solve reuses,
# and its resident high-water mark would not rise.
LU_PEAK = r"""
import json
from goral.core import methods
from goral.core.bake import BakeSettings, bake
from goral.core.formfactors import FormFactorSettings
from goral.core.samples import cornell_box

def status(key):
    with open("/proc/self/status") as lines:
        return next(int(line.split()[1]) * 1024 for line in lines if line.startswith(key))

bake(cornell_box(), BakeSettings(patch_size=0.25, method="dense", gather_rays=0))   # kernels loaded
settings = BakeSettings(patch_size=0.035, method="dense", solver="lu", gather_rays=0,
                        form_factors=FormFactorSettings(samples=1), tolerance=1e-4)
with open("/proc/self/clear_refs", "w") as reset:
    reset.write("5")                              # the high-water mark restarts from here
start = status("VmRSS")
patches = len(bake(cornell_box(), settings).patches)
print(json.dumps({"peak": status("VmHWM") - start, "patches": patches,
                  "estimate": methods.estimate("dense", patches, settings.form_factors, 0, "lu")}))
"""


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux's /proc")
def test_the_lu_estimate_covers_its_peak_and_the_copy_numpy_s_lapack_factorises_without_doubling_it():
    """The resident peak sees what LAPACK allocates itself (numpy's gesv factorises a copy
    of each band's system), which tracemalloc does not."""
    done = subprocess.run([sys.executable, "-P", "-c", LU_PEAK], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])})
    assert done.returncode == 0, done.stderr[-2000:]
    found = json.loads(done.stdout.strip().splitlines()[-1])
    peak, estimate = found["peak"], found["estimate"]
    assert found["patches"] > 1500
    assert peak <= estimate <= 2 * peak, (peak / 2 ** 20, estimate / 2 ** 20)


# A point lamp over the Cornell box's floor, so the render lights samples itself where
# its shadows cross patches (render.PixelDirect), the render's heaviest samples.
def lit_cornell_box():
    lamp = Lamps(kind=np.array(["point"]), position=np.array([[-0.28, 0.28, 0.45]]),
                 direction=np.array([[0.0, 0.0, -1.0]]), power=np.full((1, 3), 100.0), spot_size=np.zeros(1),
                 spot_blend=np.zeros(1), radius=np.array([0.05]), soft_falloff=np.ones(1, bool),
                 angle=np.zeros(1))
    return dataclasses.replace(cornell_box(), lamps=lamp)


@pytest.mark.parametrize("width, height, aa, lit, png", [
    (256, 256, 2, True, False),        # tiles in flight dominate: samples lit by shadow rays
    (2048, 1024, 1, False, False),     # the pixels dominate: the tiles, then the image they make
    (1024, 1024, 1, False, True),      # and the PNG's copies of the image, written after
])
def test_the_render_estimate_covers_its_peak_without_doubling_it(tmp_path, width, height, aa, lit, png):
    result = bake(lit_cornell_box(), BakeSettings(patch_size=0.1, method="sparse", gather_rays=16,
                                                  pixel_emitters=True))
    direct = result.pixel_direct() if lit else None
    assert not lit or direct.sharp.mean() > 0.5                        # most samples lit per sample
    tracemalloc.start()
    try:
        image = render.render(result.geometry, result.node_irradiance, result.checked.scene.sky,
                              cornell_camera(width, height), aa=aa, run=Here(2), direct=direct)
        if png:
            images.write_png(tmp_path / "view.png", image)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    estimate = render.RenderSize(width, height, aa, png).bytes(threads=2, direct=lit)
    assert peak <= estimate <= 2 * peak, (peak / 2 ** 20, estimate / 2 ** 20)


def test_a_render_is_refused_with_the_resolution_that_fits():
    settings = FormFactorSettings(rays=256)
    huge = render.RenderSize(40_000, 40_000, 2, png=True)
    assert huge.bytes(threads=2) >= 40_000 ** 2 * 3 * 4 * 2           # the image and its tiles at least
    bake_alone = methods.plan("sparse", 10_000, settings, budget=4 << 30, gather_rays=256)
    with pytest.raises(SceneError, match=r"a 40000x40000 render at 2x2 samples a pixel needs about [\d.]+ GiB on "
                                         r"top of the bake's \d+ MiB, more than the memory budget of 4.00 GiB: "
                                         r"render at most (\d+)x\1 \(--resolution") as refused:
        methods.plan("sparse", 10_000, settings, budget=4 << 30, gather_rays=256, render=huge)
    side = int(re.search(r"at most (\d+)x", str(refused.value)).group(1))
    fitting = methods.plan("sparse", 10_000, settings, budget=4 << 30, gather_rays=256,
                           render=render.RenderSize(side, side, 2, png=True))
    assert fitting.render > 0 and fitting.bytes == bake_alone.bytes + fitting.render <= 4 << 30
    with pytest.raises(SceneError, match="render"):
        methods.plan("sparse", 10_000, settings, budget=4 << 30, gather_rays=256,
                     render=render.RenderSize(side + 2, side + 2, 2, png=True))


def test_refinement_is_planned_at_its_element_budget():
    settings = FormFactorSettings(rays=256)
    plain = methods.plan("sparse", 10_000, settings, budget=64 << 30)
    refined = methods.plan("sparse", 10_000, settings, budget=64 << 30, refine_passes=1)
    given = methods.plan("sparse", 10_000, settings, budget=64 << 30, refine_passes=2, element_budget=25_000)
    assert plain.bytes == methods.estimate("sparse", 10_000, settings)
    assert refined.bytes == methods.estimate("sparse", 40_000, settings)          # 4× the patches, as bake does
    assert given.bytes == methods.estimate("sparse", 25_000, settings)
    with pytest.raises(SceneError, match=r"10000 patches by the sparse method need about .* \(refined up to "
                                         r"40000 elements\), more than the memory budget"):
        methods.plan("sparse", 10_000, settings, budget=(plain.bytes + refined.bytes) // 2, refine_passes=1)


SQUARE = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
TRIANGLE = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]


# Both sides of a 1 m square (10⁶ × 10⁶ each), of a right triangle (its hypotenuse cut 1.4 × 10⁶ times).
@pytest.mark.parametrize("face, patches", [(SQUARE, "2000000000000"), (TRIANGLE, "40000024755..")])
def test_one_face_cut_into_a_trillion_patches_is_refused_from_arithmetic(face, patches):
    checked = check(Scene.from_polygons([face], rho=0.5, emission=1.0, two_sided=True))
    tracemalloc.start()
    try:
        with pytest.raises(SceneError, match=rf"patch size 1e-06 cuts the 1 face into {patches} patches, which "
                                             r"need at least [\d,.]+ TiB, more than the memory free now"):
            subdivide(checked, 1e-6)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20                                             # counted, never allocated


def test_a_bake_too_fine_for_memory_is_refused_before_subdividing_with_the_patch_size_that_fits():
    clock = time.perf_counter()
    with pytest.raises(SceneError, match=r"patch size 1e-06 cuts the 16 faces into \d{13} patches, which need at "
                                         r"least [\d,.]+ TiB, more than the memory free now \(.*\): raise the "
                                         r"patch size to at least"):
        bake(cornell_box(), BakeSettings(patch_size=1e-6))
    assert time.perf_counter() - clock < 5
    checked = check(cornell_box())
    budget = 64 << 20
    with pytest.raises(SceneError, match=r"more than the memory budget \(64 MiB\): raise the patch size to at "
                                         r"least ([\d.e-]+), or raise the memory budget") as refused:
        subdivide(checked, 1e-6, budget)
    least = float(re.search(r"patch size to at least ([\d.e-]+),", str(refused.value)).group(1))
    made = subdivide(checked, least, budget)                           # the size it names fits
    assert methods.least_bytes(len(made)) <= budget
    with pytest.raises(SceneError, match="memory budget"):             # and below it (2 digits) none does
        subdivide(checked, least / 1.2, budget)
