"""Adaptive elements: splits keep the geometry, follow the light, and respect the budget."""

import dataclasses

import numpy as np
import pytest

from goral.core import adaptive
from goral.core.bake import BakeSettings, bake
from goral.core.formfactors import FormFactorSettings
from goral.core.patches import subdivide
from goral.core.samples import cornell_box, furnace_box
from goral.core.scene import Lamps, Scene, check

SETTINGS = BakeSettings(patch_size=0.1, method="sparse", gather_rays=64, form_factors=FormFactorSettings(rays=64))


def test_a_split_keeps_every_face_whole_and_quarters_its_patches():
    checked = check(cornell_box())
    patches = subdivide(checked, 0.1)
    chosen = np.flatnonzero(patches.side > 0)[::3]
    finer = adaptive.split(checked, patches, chosen)
    assert len(finer) == len(patches) + 3 * len(chosen)
    for face in np.unique(patches.face):                     # same area on every face
        assert finer.areas[finer.face == face].sum() == pytest.approx(patches.areas[patches.face == face].sum())
    assert np.all(finer.areas > 0)


def test_an_evenly_lit_furnace_refines_nothing():
    result = bake(furnace_box(), dataclasses.replace(SETTINGS, patch_size=0.25, refine_passes=2))
    assert result.elements == {"initial": len(result.patches), "final": len(result.patches)}


def shadowed_floor() -> Scene:
    """A floor under a point lamp with a small plate between them: one sharp shadow."""
    floor = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], float)
    plate = np.array([[-0.3, -0.3, 1.0], [-0.3, 0.3, 1.0], [0.3, 0.3, 1.0], [0.3, -0.3, 1.0]], float)
    lamp = Lamps.make([{"kind": "point", "position": (0, 0, 2.0), "power": (300.0,) * 3, "soft_falloff": False}])
    return Scene.from_polygons([floor, plate], rho=(0.5,) * 3, two_sided=False, lamps=lamp)


def test_elements_refine_along_the_shadow_edge_and_stay_within_the_budget():
    settings = dataclasses.replace(SETTINGS, patch_size=0.5, refine_passes=2, element_budget=200)
    coarse = bake(shadowed_floor(), dataclasses.replace(settings, refine_passes=0))
    fine = bake(shadowed_floor(), settings)
    assert fine.elements["initial"] == len(coarse.patches) < fine.elements["final"] <= 200
    # the shadow of the plate on the floor is a square of half-side 0.6 m: the smallest
    # elements sit on its edge, the patches far from it stay whole
    floor = fine.patches.face == 0
    edge = np.abs(np.abs(fine.patches.centres[:, :2]).max(axis=1) - 0.6)
    smallest = floor & (fine.patches.areas < 0.125 ** 2 + 1e-9)              # split twice
    whole = floor & (fine.patches.areas > 0.25 - 1e-9)
    assert smallest.any() and whole.any()
    assert edge[smallest].max() < 0.3 and edge[smallest].mean() < 0.5 * edge[whole].mean()


def test_refinement_lowers_the_error_against_a_fine_uniform_bake():
    """Against a bake at an eighth of the patch size, 2 rounds from 0.5 m beat 0.5 m patches."""
    settings = dataclasses.replace(SETTINGS, patch_size=0.5, gather_rays=256)
    reference = bake(shadowed_floor(), dataclasses.replace(settings, patch_size=0.0625))
    def floor_error(result):
        # radiance on a grid of the floor, interpolated through each bake's own render nodes
        from scipy.interpolate import griddata

        nodes = result.patches.node_positions
        on_floor = np.abs(nodes[:, 2]) < 1e-9
        grid = np.stack(np.meshgrid(np.linspace(-1.9, 1.9, 39), np.linspace(-1.9, 1.9, 39)), -1).reshape(-1, 2)
        value = griddata(nodes[on_floor, :2], result.node_radiance[on_floor, 0], grid, method="linear")
        return value

    exact = floor_error(reference)
    coarse = floor_error(bake(shadowed_floor(), settings))
    refined = floor_error(bake(shadowed_floor(), dataclasses.replace(settings, refine_passes=2)))
    assert np.nanmean(np.abs(refined - exact)) < 0.6 * np.nanmean(np.abs(coarse - exact))


def test_a_re_solve_of_a_refined_bake_keeps_its_elements():
    settings = dataclasses.replace(SETTINGS, patch_size=0.5, refine_passes=1)
    first = bake(shadowed_floor(), settings)
    assert first.elements["final"] > first.elements["initial"]
    scene = shadowed_floor()
    again = bake(dataclasses.replace(scene, rho=0.8 * scene.rho), settings, reuse=first)
    assert again.cache_status == "reused" and again.elements == first.elements
    assert np.array_equal(again.patches.corners, first.patches.corners)


def test_a_moved_scene_is_refined_anew_not_given_an_earlier_bakes_elements():
    settings = dataclasses.replace(SETTINGS, patch_size=0.5, refine_passes=1)
    first = bake(shadowed_floor(), settings)
    scene = shadowed_floor()
    moved = dataclasses.replace(scene, vertices=scene.vertices + [0.0, 0.0, 0.01])
    again = bake(moved, settings, reuse=first)
    assert again.cache_status != "reused"
    assert np.allclose(again.patches.corners[..., 2].min(), 0.01)      # its own, moved elements
