"""Subdivision keeps area and orientation; nodes average only within a surface and side."""

from dataclasses import replace

import numpy as np
import pytest

from goral.core import shading
from goral.core.patches import count, subdivide
from goral.core.polygons import newell_normals, triangulate
from goral.core.scene import Scene, check

SQUARE = [[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0]]
# An L-shaped hexagon (concave), area 3, and a concave arrow-head quad, area 0.25.
L_SHAPE = [[0, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0], [1, 2, 0], [0, 2, 0]]
DART = [[0, 0, 0], [1, 0.5, 0], [0, 1, 0], [0.5, 0.5, 0]]


def patches_of(polygons, size, two_sided=False, surface=None):
    scene = Scene.from_polygons(polygons, rho=0.5, emission=1.0, two_sided=two_sided, surface=surface)
    return scene, subdivide(check(scene), size)


@pytest.mark.parametrize("polygon, area", [(SQUARE, 2.0), (L_SHAPE, 3.0), (DART, 0.25)])
@pytest.mark.parametrize("size", [1.0, 0.3, 0.07])
def test_patches_tile_their_face(polygon, area, size):
    _, patches = patches_of([polygon], size)
    assert patches.areas.sum() == pytest.approx(area, rel=1e-12)
    assert np.allclose(patches.normals, [0, 0, 1])
    edges = np.linalg.norm(patches.corners - np.roll(patches.corners, 1, axis=1), axis=2)
    assert edges.max() <= size * (1 + 1e-9)


def test_patch_edges_stay_below_the_target_size():
    _, patches = patches_of([SQUARE], 0.3)
    edges = np.linalg.norm(patches.corners - np.roll(patches.corners, 1, axis=1), axis=2)
    assert edges.max() <= 0.3
    assert len(patches) == 7 * 4 and not patches.is_triangle.any()  # 2 m / 0.3 → 7, 1 m → 4


def test_concave_polygons_triangulate_inside_their_outline():
    scene = Scene.from_polygons([L_SHAPE, DART], rho=0.5, emission=1.0)
    normals = newell_normals(scene.vertices, scene.face_starts, scene.corner_vertices)
    unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    triangles, face = triangulate(scene.vertices, scene.face_starts, scene.corner_vertices, unit)
    corners = scene.vertices[scene.corner_vertices[triangles]]
    area = 0.5 * np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])[:, 2]
    assert np.all(area > 0)                                   # same orientation as the face
    assert np.bincount(face, area).tolist() == pytest.approx([3.0, 0.25])
    assert np.bincount(face).tolist() == [4, 2]               # n - 2 triangles each


def test_two_sided_faces_get_back_twins():
    _, patches = patches_of([SQUARE], 0.5, two_sided=True)
    front = np.flatnonzero(patches.side > 0)
    back = patches.twin[front]
    assert np.all(patches.side[back] < 0) and np.all(patches.twin[back] == front)
    assert np.allclose(patches.normals[back], -patches.normals[front])
    assert np.allclose(patches.centres[back], patches.centres[front])


def test_nodes_are_shared_within_a_surface_only():
    left = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    right = [[1, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0]]
    _, same = patches_of([left, right], 1.0, surface=[0, 0])
    _, split = patches_of([left, right], 1.0, surface=[0, 1])
    assert len(same.node_positions) == 6 and len(split.node_positions) == 8


def test_node_values_are_area_weighted_means():
    big = [[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]]
    small = [[2, 0, 0], [3, 0, 0], [3, 2, 0], [2, 2, 0]]
    scene, patches = patches_of([big, small], 10.0, surface=[0, 0])
    values = np.where(patches.face[:, None] == 0, 1.0, 4.0) * np.ones((1, 3))
    nodes = shading.node_values(patches, values)
    corners = shading.corner_values(patches, nodes)
    shared = np.isclose(scene.vertices[scene.corner_vertices][:, 0], 2.0)
    # area 4 at value 1 and area 2 at value 4: (4·1 + 2·4) / 6 = 2
    assert np.allclose(corners[shared], 2.0)
    assert np.allclose(corners[scene.vertices[scene.corner_vertices][:, 0] == 0], 1.0)
    assert np.allclose(shading.radiance(np.full((1, 3), np.pi)), 1.0)


def test_painted_faces_interpolate_their_corner_colours():
    quad = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    colours = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 1.0]])
    scene = Scene.from_polygons([quad], rho=(0.5,) * 3, sky=np.ones(3))
    scene = replace(scene, corner_colour=colours, face_painted=np.array([True]))
    patches = subdivide(check(scene), 0.5)                       # 2 × 2 patches
    front = np.flatnonzero(patches.side > 0)
    # bilinear: a patch's mean is the colour at its centre, and the whole face's mean is the corners'
    centres = patches.centres[front, :2]
    expected = ((1 - centres[:, 0:1]) * (1 - centres[:, 1:2]) * colours[0] + centres[:, 0:1] * (1 - centres[:, 1:2])
                * colours[1] + centres[:, 0:1] * centres[:, 1:2] * colours[2]
                + (1 - centres[:, 0:1]) * centres[:, 1:2] * colours[3])
    assert np.allclose(patches.base[front], expected)
    assert np.allclose(patches.base[front].mean(axis=0), colours.mean(axis=0))
    corner = patches.albedo(front[:1], np.array([[0, 1, 2]]), np.array([[1.0, 0.0, 0.0]]))
    assert np.allclose(corner, patches.colours[front[0], 0])


@pytest.mark.parametrize("split_over, expected", [(0.0, 1), (0.5, 2 * 2), (0.7, 2 * 1)])
def test_a_side_over_split_over_patch_sizes_is_cut_in_two_and_counted_so(split_over, expected):
    """A 0.6 × 0.8 box face at patch size 1: one patch, all its nodes on its rim, unless its
    sides over split_over × 1 are cut in two; the pre-flight's count agrees with the cut."""
    face = [[0, 0, 0], [0.6, 0, 0], [0.6, 0.8, 0], [0, 0.8, 0]]
    scene = Scene.from_polygons([face], rho=0.5, emission=1.0, two_sided=False)
    patches = subdivide(check(scene), 1.0, split_over=split_over)
    assert len(patches.areas) == expected
    assert np.isclose(patches.areas.sum(), 0.48)
    assert count(np.array([0.6]), np.array([0.8]), np.zeros(0), 1.0, split_over=split_over) == expected
