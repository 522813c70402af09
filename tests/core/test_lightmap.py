"""Light-map atlases: each face laid flat in its own chart, none overlapping."""

import numpy as np
import pytest

from goral.core import lightmap


def faces(count: int, seed: int = 0):
    """Random planar polygons (triangles to hexagons) of random size, pose and place."""
    rng = np.random.default_rng(seed)
    points, starts = [], [0]
    for _ in range(count):
        sides = int(rng.integers(3, 7))
        angle = np.sort(rng.uniform(0, 2 * np.pi, sides))
        flat = np.stack([np.cos(angle), np.sin(angle), np.zeros(sides)], axis=1) * rng.uniform(0.05, 2.0)
        rotation, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        points.append(flat @ rotation.T + rng.normal(size=3) * 5)
        starts.append(starts[-1] + sides)
    return np.concatenate(points), np.array(starts)


def test_charts_keep_each_face_s_shape_at_the_atlas_density():
    points, starts = faces(50)
    atlas = lightmap.pack(points, starts, density=40.0)
    texels = atlas.uv * np.array(atlas.size)
    for first, end in zip(starts[:-1], starts[1:]):
        world = np.linalg.norm(points[first:end, None] - points[None, first:end], axis=-1)
        chart = np.linalg.norm(texels[first:end, None] - texels[None, first:end], axis=-1)
        np.testing.assert_allclose(chart, world * atlas.density, atol=1e-9)   # an isometry, scaled


def test_charts_do_not_overlap_and_keep_their_margin():
    points, starts = faces(200, seed=1)
    atlas = lightmap.pack(points, starts, density=25.0)
    texels = atlas.uv * np.array(atlas.size)
    assert (atlas.uv >= 0).all() and (atlas.uv <= 1).all()
    boxes = np.array([np.concatenate([texels[a:b].min(axis=0), texels[a:b].max(axis=0)])
                      for a, b in zip(starts[:-1], starts[1:])])
    gap = 2 * lightmap.PAD - 1e-9        # two charts' margins lie between their texels
    for i in range(len(boxes)):
        apart = ((boxes[i, 2] + gap <= boxes[:, 0]) | (boxes[:, 2] + gap <= boxes[i, 0]) |
                 (boxes[i, 3] + gap <= boxes[:, 1]) | (boxes[:, 3] + gap <= boxes[i, 1]))
        apart[i] = True
        assert apart.all(), i


def test_an_atlas_too_big_is_made_coarser_not_bigger():
    points, starts = faces(20, seed=2)
    atlas = lightmap.pack(points, starts, density=1e5)
    assert max(atlas.size) <= lightmap.MAX_SIDE
    assert atlas.density < 1e5


def test_faces_without_area_still_get_a_chart():
    points = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0.0]])
    atlas = lightmap.pack(points, np.array([0, 3, 6]), density=10.0)
    assert np.isfinite(atlas.uv).all()


def test_bad_arrays_are_named():
    with pytest.raises(ValueError, match="points must be"):
        lightmap.pack(np.zeros((4, 2)), np.array([0, 4]), 1.0)
