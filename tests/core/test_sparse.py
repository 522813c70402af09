"""The sparse method against the dense oracle, the furnace's closed form and its own error rate."""

import dataclasses

import numpy as np
import pytest

from goral.core import formfactors, sparse
from goral.core.bake import BakeSettings, bake
from goral.core.errors import SceneError
from goral.core.formfactors import FormFactorSettings
from goral.core.geometry import PatchGeometry
from goral.core.methods import estimate, plan
from goral.core.patches import subdivide
from goral.core.samples import cornell_box, furnace_box
from goral.core.scene import Lamps, check


def sparse_settings(rays: int, seed: int = 0, patch_size: float = 0.1) -> BakeSettings:
    return BakeSettings(patch_size=patch_size, method="sparse", tolerance=1e-8,
                        form_factors=FormFactorSettings(rays=rays, seed=seed))


@pytest.fixture(scope="module")
def dense_cornell():
    """The paper's full matrix with analytic form factors: the oracle."""
    return bake(cornell_box(), BakeSettings(patch_size=0.1, form_factors=FormFactorSettings(samples=3)))


def relative_error(result, oracle) -> float:
    """Area-weighted relative L1 error of patch radiosity against the oracle."""
    weight = oracle.patches.areas[:, None]
    return float((weight * np.abs(result.solution.radiosity - oracle.solution.radiosity)).sum()
                 / (weight * oracle.solution.radiosity).sum())


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_furnace_gives_emission_over_one_minus_rho(rho):
    result = bake(furnace_box(rho=rho, emission=2.0), sparse_settings(64, patch_size=0.25))
    assert result.method == "sparse"
    assert np.allclose(result.solution.radiosity, np.pi * 2.0 / (1 - rho), rtol=1e-2)


def test_rows_of_a_closed_box_sum_to_one_and_never_exceed_it():
    patches = subdivide(check(furnace_box()), 0.25)
    block = sparse.compute_block(PatchGeometry(patches), 0, len(patches), FormFactorSettings(rays=64))
    rows = block.matrix.sum(axis=1)
    assert np.allclose(rows, 1.0, atol=1e-6) and np.all(block.escape == 0)
    assert np.all(block.matrix[np.arange(len(patches)), np.arange(len(patches))] == 0)


def test_sparse_rows_estimate_the_analytic_rows_without_bias():
    """Averaged over seeds, sampled rows tend to the exact rows (each seed is an independent estimate)."""
    patches = subdivide(check(cornell_box()), 0.15)
    geometry = PatchGeometry(patches)
    exact = formfactors.compute_block(geometry, 0, len(patches), FormFactorSettings(samples=4)).matrix
    mean = np.mean([sparse.compute_block(geometry, 0, len(patches), FormFactorSettings(rays=256, seed=s)).matrix
                    for s in range(16)], axis=0)
    big = exact > 0.05
    # no bias: the differences average out ...
    assert abs((mean[big] - exact[big]).mean()) < 0.01 * exact[big].mean()
    # ... and each is within the binomial noise of 16 × 256 independent rays (less, stratified)
    sigma = np.sqrt(exact[big] * (1 - exact[big]) / (16 * 256))
    assert np.sqrt(np.mean(((mean[big] - exact[big]) / sigma) ** 2)) < 1.5
    # rows as a whole too (single rows differ more where a patch is partly hidden under a
    # block: there the analytic 4×4 midpoints are a quadrature of their own)
    assert mean.sum(axis=1).mean() == pytest.approx(exact.sum(axis=1).mean(), abs=0.005)


def test_cornell_box_agrees_with_the_dense_oracle(dense_cornell):
    result = bake(cornell_box(), sparse_settings(1024))
    assert relative_error(result, dense_cornell) < 0.02
    # the patches' light as a whole is right to a fraction of a per cent
    total = lambda r: (r.patches.areas[:, None] * r.solution.radiosity).sum(axis=0)
    assert total(result) == pytest.approx(total(dense_cornell), rel=5e-3)


def test_error_falls_as_one_over_the_square_root_of_the_rays(dense_cornell):
    """Quadrupling the rays halves the Monte Carlo error (here 16 → 256 rays: a quarter)."""
    def mean_error(rays):
        return np.mean([relative_error(bake(cornell_box(), sparse_settings(rays, seed)), dense_cornell)
                        for seed in range(3)])

    coarse, fine = mean_error(16), mean_error(256)
    assert 2.5 < coarse / fine < 6.0, (coarse, fine)


def test_a_block_is_a_pure_function_of_its_rows():
    patches = subdivide(check(cornell_box()), 0.1)
    settings = FormFactorSettings(rays=64)
    one = sparse.compute_block(PatchGeometry(patches), 10, 40, settings)
    two = sparse.compute_block(PatchGeometry(patches), 10, 40, settings)
    for name in ("indptr", "indices", "values", "escape"):
        assert np.array_equal(getattr(one, name), getattr(two, name))


def test_sparse_products_match_the_dense_rows():
    patches = subdivide(check(cornell_box()), 0.1)
    block = sparse.compute_block(PatchGeometry(patches), 5, 60, FormFactorSettings(rays=64))
    vectors = np.random.default_rng(1).random((len(patches), 3))
    assert np.allclose(block.product(vectors), block.matrix.astype(np.float64) @ vectors, rtol=1e-12)


def test_memory_grows_linearly_for_sparse_and_quadratically_for_dense():
    settings = FormFactorSettings(rays=256)
    fixed = estimate("sparse", 0, settings)                  # what any bake holds
    assert estimate("sparse", 200_000, settings) - fixed == pytest.approx(
        2 * (estimate("sparse", 100_000, settings) - fixed))
    assert estimate("dense", 20_000, settings) - fixed > 3.9 * (estimate("dense", 10_000, settings) - fixed)


def test_auto_chooses_a_method_that_fits_and_a_bake_over_budget_is_refused_first():
    settings = FormFactorSettings(rays=256)
    chosen = plan("auto", 50_000, settings, budget=2 << 30)
    assert chosen.method == "sparse" and chosen.bytes <= 2 << 30 and "sparse" in chosen.describe()
    with pytest.raises(SceneError, match="need about .* memory budget .*--method sparse"):
        plan("dense", 50_000, settings, budget=2 << 30)
    with pytest.raises(SceneError, match="memory budget"):
        bake(cornell_box(), BakeSettings(patch_size=0.1, method="sparse", memory_budget=1000))


def test_the_sparse_method_refuses_a_solver_it_cannot_use():
    with pytest.raises(SceneError, match="Jacobi"):
        bake(cornell_box(), BakeSettings(patch_size=0.2, method="sparse", solver="lu"))


def test_unknown_method_names_the_valid_ones():
    with pytest.raises(SceneError, match="auto, dense, sparse"):
        bake(cornell_box(), BakeSettings(patch_size=0.2, method="hierarchical"))


def test_a_re_solve_after_a_colour_change_reuses_f_and_the_gather_and_gives_a_fresh_bakes_bits():
    settings = BakeSettings(patch_size=0.1, method="sparse", gather_rays=16,
                            form_factors=FormFactorSettings(rays=64))
    first = bake(cornell_box(), settings)
    scene = cornell_box()
    recoloured = dataclasses.replace(scene, rho=scene.rho[:, ::-1].copy(),
                                     emission=2 * scene.emission)       # other paints, a brighter lamp
    again = bake(recoloured, settings, reuse=first)
    fresh = bake(recoloured, settings)
    assert again.cache_status == "reused" and again.matrix is first.matrix and again.gather is first.gather
    assert np.array_equal(again.solution.radiosity, fresh.solution.radiosity)
    assert np.array_equal(again.corner_radiance, fresh.corner_radiance)
    assert not np.allclose(again.corner_radiance, first.corner_radiance)


def test_moved_geometry_is_not_re_solved_from_an_earlier_bake():
    settings = BakeSettings(patch_size=0.1, method="sparse", form_factors=FormFactorSettings(rays=16))
    first = bake(cornell_box(), settings)
    scene = cornell_box()
    moved = dataclasses.replace(scene, vertices=scene.vertices * 1.01)
    assert bake(moved, settings, reuse=first).cache_status == "off"


def test_a_re_solve_after_a_lamp_change_casts_new_shadow_rays():
    settings = BakeSettings(patch_size=0.1, method="sparse", gather_rays=16,
                            form_factors=FormFactorSettings(rays=16))
    lamp = Lamps.make([{"kind": "point", "position": (-0.28, 0.28, 0.4), "power": (20.0,) * 3}])
    first = bake(dataclasses.replace(cornell_box(), lamps=lamp), settings)
    brighter = Lamps.make([{"kind": "point", "position": (-0.28, 0.28, 0.4), "power": (40.0,) * 3}])
    again = bake(dataclasses.replace(cornell_box(), lamps=brighter), settings, reuse=first)
    fresh = bake(dataclasses.replace(cornell_box(), lamps=brighter), settings)
    assert again.lights_key != first.lights_key and again.cache_status == "reused"
    assert np.array_equal(again.corner_radiance, fresh.corner_radiance)
