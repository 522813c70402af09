"""Form factors against closed forms (Howell's catalogue) and conservation laws."""

import numpy as np
import pytest

from goral.core import formfactors
from goral.core.bake import BakeSettings, bake, compute_form_factors
from goral.core.formfactors import FormFactorSettings, point_to_polygons
from goral.core.geometry import PatchGeometry
from goral.core.patches import subdivide
from goral.core.samples import furnace_box
from goral.core.scene import Scene, check

# Howell, A Catalog of Radiation Heat Transfer Configuration Factors.
PARALLEL_UNIT_SQUARES_AT_1 = 0.199825     # C-11, a = b = c = 1
PERPENDICULAR_SHARING_EDGE = 0.200044     # C-14, unit squares with a common edge
POINT_BELOW_UNIT_SQUARE_AT_1 = 0.239456   # B-8 (4 × the corner factor of a 0.5 × 0.5 rectangle)

BOTTOM = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]      # faces +z
TOP = [[0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 0, 1]]         # faces -z, 1 above
SIDE = [[0, 0, 0], [0, 1, 0], [0, 1, 1], [0, 0, 1]]        # x = 0, faces +x, shares an edge


def face_to_face(patches, matrix, source, target):
    """Area-weighted F from one scene face to another, summed over their patches."""
    a = patches.areas
    rows, cols = patches.face == source, patches.face == target
    return float((a[rows, None] * matrix[np.ix_(rows, cols)]).sum() / a[rows].sum())


def squares_form_factors(settings, patch_size=0.25):
    scene = Scene.from_polygons([BOTTOM, TOP, SIDE], rho=0.5, emission=1.0, two_sided=False)
    patches = subdivide(check(scene), patch_size)
    matrix, _, _ = compute_form_factors(PatchGeometry(patches), settings)
    return patches, matrix.astype(np.float64)


def corner_of_rectangle(a, b, c):
    """Howell B-3: point under a corner of an a × b rectangle at height c, parallel."""
    x, y = a / c, b / c
    return (x / np.hypot(1, x) * np.arctan(y / np.hypot(1, x))
            + y / np.hypot(1, y) * np.arctan(x / np.hypot(1, y))) / (2 * np.pi)


def test_point_below_centre_of_unit_square():
    square = np.array([TOP], float)
    value = point_to_polygons(np.array([[0.5, 0.5, 0.0]]), np.array([[0.0, 0.0, 1.0]]), square,
                              np.array([[0.0, 0.0, -1.0]]))
    assert value[0] == pytest.approx(4 * corner_of_rectangle(0.5, 0.5, 1.0), rel=1e-12)
    assert value[0] == pytest.approx(POINT_BELOW_UNIT_SQUARE_AT_1, rel=1e-5)
    off_centre = point_to_polygons(np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]), square,
                                   np.array([[0.0, 0.0, -1.0]]))
    assert off_centre[0] == pytest.approx(corner_of_rectangle(1.0, 1.0, 1.0), rel=1e-12)


def test_point_sees_only_the_part_above_its_tangent_plane():
    # A point on the edge of a square, tilted to face along the square: only half counts.
    square = np.array([[[-1, 0, 1], [1, 0, 1], [1, 0, -1], [-1, 0, -1]]], float)
    facing = np.array([[0.0, 1.0, 0.0]])
    whole = point_to_polygons(np.array([[0.0, -1.0, 0.0]]), facing, square, -facing)
    tilted = point_to_polygons(np.array([[0.0, -1.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]), square, -facing)
    assert 0 < tilted[0] < whole[0]
    behind = point_to_polygons(np.array([[0.0, 1.0, 0.0]]), -facing, square, -facing)
    assert behind[0] == 0.0  # the square's unlit side


def test_analytic_matches_closed_forms():
    patches, matrix = squares_form_factors(FormFactorSettings(method="analytic", samples=4))
    assert face_to_face(patches, matrix, 0, 1) == pytest.approx(PARALLEL_UNIT_SQUARES_AT_1, rel=3e-3)
    assert face_to_face(patches, matrix, 0, 2) == pytest.approx(PERPENDICULAR_SHARING_EDGE, rel=3e-3)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_hemisphere_matches_closed_forms_for_every_seed(seed):
    settings = FormFactorSettings(method="hemisphere", rays=128 * 128, seed=seed)
    patches, matrix = squares_form_factors(settings)
    assert face_to_face(patches, matrix, 0, 1) == pytest.approx(PARALLEL_UNIT_SQUARES_AT_1, rel=1e-2)
    assert face_to_face(patches, matrix, 0, 2) == pytest.approx(PERPENDICULAR_SHARING_EDGE, rel=1e-2)


@pytest.mark.parametrize("method, settings", [
    ("analytic", dict(samples=4)),
    ("hemisphere", dict(rays=256 * 256)),
])
def test_reciprocity_between_faces(method, settings):
    patches, matrix = squares_form_factors(FormFactorSettings(method=method, **settings))
    for a, b in ((0, 1), (0, 2), (1, 2)):
        # faces all have area 1, so A_a F_ab = A_b F_ba reads F_ab = F_ba
        assert face_to_face(patches, matrix, a, b) == pytest.approx(face_to_face(patches, matrix, b, a),
                                                                    rel=5e-3)


def closed_box(method, **settings):
    patches = subdivide(check(furnace_box()), 0.25)
    matrix, escape, _ = compute_form_factors(PatchGeometry(patches),
                                             FormFactorSettings(method=method, **settings))
    return patches, matrix.astype(np.float64), escape


def test_reciprocity_of_every_patch_pair_in_a_box():
    patches, matrix, _ = closed_box("analytic", samples=4)
    exchange = patches.areas[:, None] * matrix
    worst = np.abs(exchange - exchange.T).max() / exchange.max()
    # Quadrature error of 4×4 points is largest for neighbours meeting at a right angle.
    assert worst < 0.01


def test_closure_of_a_closed_box():
    """The analytic quadrature's rows add up to 1 only if it is right. (The hemisphere's
    do by construction, every ray landing somewhere; it is checked against the closed
    forms above instead.)"""
    _, matrix, escape = closed_box("analytic")
    assert np.allclose(matrix.sum(axis=1), 1.0, atol=5e-3)
    assert np.all(escape == 0)
    assert np.all(np.diag(matrix) == 0)
    # and so do the quadrature's own, before any row is held to the hemisphere
    patches = subdivide(check(furnace_box()), 0.25)
    rows = np.arange(len(patches))
    raw, _ = formfactors.METHODS["analytic"](PatchGeometry(patches), rows, FormFactorSettings(),
                                             formfactors.job_rng(0, 0, len(rows)))
    assert np.allclose(raw.sum(axis=1), 1.0, atol=5e-3)


def test_a_face_doubled_in_place_is_seen_once():
    """A face duplicated where it is (a mesh joined twice, a copy left in place) covers
    the same directions twice; the other patches gather its light once, so a furnace with
    a doubled wall keeps the closed form B = π·L_e / (1 − ρ)."""
    box = furnace_box(rho=0.8)
    polygons = [box.vertices[box.corner_vertices[a:b]] for a, b in zip(box.face_starts[:-1], box.face_starts[1:])]
    doubled = Scene.from_polygons(polygons + polygons[:1], rho=0.8, emission=1.0, two_sided=False)
    result = bake(doubled, BakeSettings(patch_size=0.25, method="dense", gather_rays=0))
    assert result.form_factors.sum(axis=1).max() <= 1.0 + 1e-6       # 1.4 before, for the walls facing it
    np.testing.assert_allclose(result.solution.radiosity, np.pi / (1 - 0.8), rtol=0.01)


def test_open_patches_see_the_sky():
    scene = Scene.from_polygons([BOTTOM], rho=0.5, emission=1.0, two_sided=False)
    patches = subdivide(check(scene), 0.5)
    for method in ("analytic", "hemisphere"):
        matrix, escape, _ = compute_form_factors(PatchGeometry(patches), FormFactorSettings(method=method))
        assert np.all(matrix == 0) and np.all(escape == 1)


def test_blocks_are_pure_functions_of_their_rows():
    patches = subdivide(check(furnace_box()), 0.25)
    settings = FormFactorSettings(method="hemisphere", rays=64, block_rows=10, seed=7)
    first = formfactors.compute_block(PatchGeometry(patches), 20, 30, settings)
    again = formfactors.compute_block(PatchGeometry(patches), 20, 30, settings)
    assert np.array_equal(first.matrix, again.matrix) and first.rays == again.rays > 0
    whole, _, _ = compute_form_factors(PatchGeometry(patches), settings)
    assert np.array_equal(whole[20:30], first.matrix)


def test_blocks_on_threads_sharing_one_geometry_count_their_own_rays():
    # Threads of one multi-threaded worker share the geometry and its one Embree scene.
    from concurrent.futures import ThreadPoolExecutor

    patches = subdivide(check(furnace_box()), 0.25)
    settings = FormFactorSettings(method="analytic", block_rows=8)
    bounds = formfactors.row_blocks(len(patches), settings)
    alone = [formfactors.compute_block(PatchGeometry(patches), lo, hi, settings) for lo, hi in bounds]
    shared = PatchGeometry(patches)
    with ThreadPoolExecutor(2) as pool:
        together = list(pool.map(lambda b: formfactors.compute_block(shared, *b, settings), bounds * 3))
    for a, t in zip(alone * 3, together):
        assert t.rays == a.rays and np.array_equal(t.matrix, a.matrix)


def test_block_boundaries_depend_only_on_size_and_settings():
    blocks = formfactors.row_blocks(130, FormFactorSettings(block_rows=64))
    assert blocks == [(0, 64), (64, 128), (128, 130)]


@pytest.mark.parametrize("method, per_row, budget", [
    ("analytic", 1000 * 2 ** 2, formfactors.JOB_EVALUATIONS),
    ("hemisphere", 1024, formfactors.JOB_RAYS),
])
def test_unsized_blocks_hold_about_one_jobs_work(method, per_row, budget):
    settings = FormFactorSettings(method=method, samples=2, rays=1024)
    rows = formfactors.rows_per_block(1000, settings)
    assert rows * per_row <= budget < (rows + 1) * per_row
    assert formfactors.rows_per_block(3, settings) == 3  # never more rows than patches
    huge = FormFactorSettings(method=method, samples=400, rays=1 << 30)
    assert formfactors.rows_per_block(1000, huge) == 1


def test_reciprocity_enforcement_is_exact():
    patches, matrix, _ = closed_box("hemisphere", rays=64)
    fixed = formfactors.enforce_reciprocity(matrix.astype(np.float32), patches.areas).astype(np.float64)
    exchange = patches.areas[:, None] * fixed
    assert np.allclose(exchange, exchange.T, rtol=1e-5, atol=1e-9)


def test_unknown_method_names_the_valid_ones():
    patches = subdivide(check(furnace_box()), 1.0)
    with pytest.raises(Exception, match="analytic, hemisphere"):
        formfactors.compute_block(PatchGeometry(patches), 0, 1, FormFactorSettings(method="raytrace"))
