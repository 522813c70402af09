"""Faces as Blender renders them: bow-ties and other tangled polygons are their triangles,
lit as such; only faces of no area are skipped, and the bake says so once."""

from dataclasses import replace

import numpy as np
import pytest

from goral.core.bake import BakeSettings, bake
from goral.core.polygons import quad_triangles, triangulate
from goral.core.scene import Lamps, Scene, check

# The symmetric bow-tie: edges 1-2 and 3-0 cross at (0.5, 0.5); Newell's area is 0.
BOW_TIE = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]


# ``mesh.loop_triangles`` after ``mesh.calc_loop_triangles()``, bpy 5.3, for one quad each.
@pytest.mark.parametrize("quad, triangles", [
    (BOW_TIE, [(0, 1, 3), (1, 2, 3)]),
    ([[0, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0]], [(0, 1, 3), (1, 2, 3)]),              # lopsided bow-tie
    ([[0, 0, 0], [0.4, 0.4, 0], [1, 0, 0], [1, 1, 0]], [(0, 1, 3), (1, 2, 3)]),          # dart, reflex at 1
    ([[0, 0, 0], [1, 0, 0], [0.4, 0.4, 0], [0, 1, 0]], [(0, 1, 2), (0, 2, 3)]),          # dart, reflex at 2
    ([[0, 0, 0], [1, 0, 1], [1, 1, 0], [0, 1, 1]], [(0, 1, 3), (1, 2, 3)]),              # folded past 90°
    ([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [(0, 1, 2), (0, 2, 3)]),              # a square
])
def test_quads_split_as_blender_renders_them(quad, triangles):
    assert quad_triangles(np.array([quad], float))[0].tolist() == [list(t) for t in triangles]


@pytest.mark.parametrize("gather_rays", [0, 64])
def test_a_bow_tie_under_the_sky_is_its_two_triangles_lit(gather_rays):
    # Flat under a uniform sky with nothing else about, each side of each triangle sees
    # only sky: radiance ρ·L_sky everywhere, as Cycles renders its two triangles.
    scene = Scene.from_polygons([BOW_TIE], rho=0.6, sky=np.full(3, 0.7))
    checked = check(scene)
    assert checked.usable.all() and checked.skipped_faces == 0
    assert checked.areas[0] == pytest.approx(1.0)               # two triangles of 1/2 each
    result = bake(scene, BakeSettings(patch_size=0.25, gather_rays=gather_rays))
    front = result.patches.side > 0
    assert result.patches.areas[front].sum() == pytest.approx(1.0)
    assert np.allclose(result.patches.normals[front], [0, 0, 1])   # both turned to face one way
    np.testing.assert_allclose(result.patch_radiance, 0.42, rtol=1e-9)
    np.testing.assert_allclose(result.corner_radiance, 0.42, rtol=1e-6)
    assert result.warnings == []


def test_a_one_sided_bow_tie_is_lit_on_both_triangles():
    # A sun straight down on a one-sided bow-tie: Blender's second triangle faces down, yet
    # the light lands on both halves' upper sides, E = 2 W/m² (L = ρ·E/π).
    sun = Lamps.make([{"kind": "sun", "direction": (0, 0, -1), "power": (2.0,) * 3}])
    scene = Scene.from_polygons([BOW_TIE], rho=0.5, two_sided=False, lamps=sun)
    result = bake(scene, BakeSettings(patch_size=0.25))
    assert result.patches.areas.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(result.direct, 2.0, rtol=1e-12)
    np.testing.assert_allclose(result.patch_radiance, 0.5 * 2.0 / np.pi, rtol=1e-9)


@pytest.mark.parametrize("polygon, area", [
    ([[0, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0]], 1.5),                         # lopsided: Newell's 0.5
    ([[0, 0, 0], [1, 0, 0], [2, 1, 0], [2, 0, 0], [1, 1, 0], [0, 1, 0]], 3.0),   # a figure-eight: 1.0
])
def test_a_self_intersecting_face_has_the_area_of_its_triangles(polygon, area):
    # Blender renders these as triangles of 1 + 1/2 m² and 4 × 3/4 m² (bpy 5.3).
    scene = Scene.from_polygons([polygon], rho=0.5, sky=np.ones(3))
    checked = check(scene)
    assert checked.areas[0] == pytest.approx(area)
    triangles, _ = triangulate(scene.vertices, scene.face_starts, scene.corner_vertices, checked.normals)
    a, b, c = (scene.vertices[scene.corner_vertices[triangles[:, k]]] for k in range(3))
    vectors = 0.5 * np.cross(b - a, c - a)
    assert np.all(vectors @ checked.normals[0] > 0)             # all facing one way
    assert np.linalg.norm(vectors, axis=1).sum() == pytest.approx(area)


def test_faces_of_no_area_are_skipped_with_one_warning_naming_their_objects():
    line = [[0, 0, 1], [1, 0, 1], [2, 0, 1], [3, 0, 1]]         # four corners on a line
    point = [[0, 0, 2]] * 4
    scene = Scene.from_polygons([BOW_TIE, line, point, line], rho=0.5, sky=np.ones(3))
    scene = replace(scene, object_id=np.array([0, 1, 2, 1]), object_names=("Bow tie", "Rail", "Dot"))
    assert check(scene).skipped_faces == 3
    result = bake(scene, BakeSettings(patch_size=0.5, refine_passes=1, refine_threshold=0.0))
    assert result.warnings == ["3 faces of zero area were skipped (Dot, Rail): their corners lie on a line "
                               "or a point; Mesh > Clean Up > Degenerate Dissolve removes them"]
    seven = Scene.from_polygons([BOW_TIE] + [line] * 7, rho=0.5, sky=np.ones(3))
    five = replace(seven, object_id=np.arange(8), object_names=("Bow tie", "E", "B", "G", "D", "A", "F", "C"))
    assert check(five).skipped_warning().startswith("7 faces of zero area were skipped (A, B, C, D, E and 2 more): ")
    unnamed = replace(five, object_names=())
    assert check(unnamed).skipped_warning().startswith("7 faces of zero area were skipped (in 7 objects): ")
    one = check(Scene.from_polygons([BOW_TIE, line], rho=0.5, sky=np.ones(3)))    # no object ids
    assert one.skipped_warning().startswith("1 face of zero area was skipped: their corners")
