"""The memory guard's estimate against what a dense bake really allocates (tracemalloc
sees numpy's arrays: F, its blocks and the solvers' systems and copies)."""

import tracemalloc

import pytest

from goral.core import methods
from goral.core.bake import BakeSettings, bake
from goral.core.formfactors import FormFactorSettings
from goral.core.samples import cornell_box


@pytest.mark.parametrize("solver", ["lu", "jacobi", "gauss_seidel", "progressive"])
def test_the_estimate_covers_a_dense_bake_s_peak_without_doubling_it(solver):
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
