"""The ray stages' compiled kernels: cosine-weighted, stratified, pure functions of each
ray's identity, and a tally that counts every ray once."""

import numpy as np
import pytest

from goral.core import kernels
from goral.core.geometry import PatchGeometry
from goral.core.patches import subdivide
from goral.core.samples import cornell_box
from goral.core.scene import check


@pytest.fixture(scope="module")
def geometry():
    return PatchGeometry(subdivide(check(cornell_box()), 0.1))


def rays(geometry, rows, per_axis=16, key=kernels.stream_key(0, 7)):
    p = geometry.patches
    return kernels.patch_rays(p.corners, p.is_triangle, p.normals, np.zeros(len(rows)), rows, per_axis, key)


def test_directions_are_cosine_weighted_about_the_normal(geometry):
    rows = np.arange(len(geometry.patches))
    _, directions = rays(geometry, rows)
    normals = np.repeat(geometry.patches.normals[rows], 256, axis=0)
    cosine = np.einsum("kd,kd->k", directions.astype(float), normals)
    assert np.allclose(np.linalg.norm(directions, axis=1), 1, atol=1e-6) and cosine.min() >= -1e-6
    assert cosine.mean() == pytest.approx(2 / 3, abs=2e-3)          # E[cos θ] under cos θ / π
    assert (cosine ** 2).mean() == pytest.approx(1 / 2, abs=2e-3)   # E[cos² θ]


def test_origins_lie_on_their_patch_one_per_stratum(geometry):
    p = geometry.patches
    quad = np.flatnonzero(~p.is_triangle)[0]
    origins, _ = rays(geometry, np.array([quad]), per_axis=4)
    c = p.corners[quad]
    # a flat quad: solve each origin's bilinear (s, t) along two edges
    u, v = c[1] - c[0], c[3] - c[0]
    st = np.linalg.lstsq(np.stack([u, v], 1), (origins - c[0]).T, rcond=None)[0].T
    assert np.all((st >= 0) & (st < 1))
    cells = np.floor(st * 4).astype(int)
    assert len({tuple(cell) for cell in cells}) == 16                # every stratum once


def test_a_patchs_rays_do_not_depend_on_the_block_it_is_in(geometry):
    alone = rays(geometry, np.array([7]))
    among = rays(geometry, np.array([3, 7, 11]))
    assert np.array_equal(alone[0], among[0][256:512]) and np.array_equal(alone[1], among[1][256:512])
    other_seed = rays(geometry, np.array([7]), key=kernels.stream_key(1, 7))
    assert not np.array_equal(alone[1], other_seed[1])


def test_the_tally_counts_every_ray_once(geometry):
    p = geometry.patches
    rows = np.arange(0, len(p), 5)
    origins, directions = kernels.patch_rays(p.corners, p.is_triangle, p.normals, geometry.lift(rows), rows, 8,
                                             kernels.stream_key(0, 7))
    hits = geometry.tracer.first_hits(origins, directions)
    indptr, indices, values, escape, back = kernels.tally(hits, directions, geometry.triangle_patch, p.normals,
                                                          p.twin, len(rows), 64)
    landed = geometry.hit_patches(directions.astype(float), hits).reshape(len(rows), 64)
    for i in range(len(rows)):
        expected = np.bincount(landed[i][landed[i] >= 0], minlength=len(p)) / 64
        got = np.zeros(len(p))
        got[indices[indptr[i]:indptr[i + 1]]] = values[indptr[i]:indptr[i + 1]]
        assert np.allclose(got, expected)
        assert escape[i] == pytest.approx(np.mean(hits.reshape(len(rows), 64)[i] < 0))
        assert len(np.unique(indices[indptr[i]:indptr[i + 1]])) == indptr[i + 1] - indptr[i]   # once each


def test_the_quarter_turn_series_is_cosine_and_sine():
    angle = np.linspace(-np.pi / 4, np.pi / 4, 2001)
    cosine, sine = np.array([kernels._cos_sin(a) for a in angle]).T
    assert np.abs(cosine - np.cos(angle)).max() < 1e-9 and np.abs(sine - np.sin(angle)).max() < 1e-9


def test_the_disk_map_is_shirleys_concentric_map():
    rng = np.random.default_rng(3)
    for u, v in rng.random((500, 2)):
        a, b = 2 * u - 1, 2 * v - 1
        r, phi = (a, np.pi / 4 * b / a) if abs(a) > abs(b) else (b, np.pi / 2 - np.pi / 4 * a / b)
        x, y, z = kernels._disk_to_hemisphere(u, v)
        assert np.allclose([x, y], [r * np.cos(phi), r * np.sin(phi)], atol=1e-9)
        assert z == pytest.approx(np.sqrt(max(0.0, 1 - x * x - y * y)))
