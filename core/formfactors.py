"""Form factors between patches, in row blocks, by two interchangeable methods."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from . import contour
from .errors import SceneError
from .geometry import PatchGeometry
from .sampling import cosine_directions, job_rng, shuffled_strata

# Point-to-polygon evaluations held in memory at once (each carries an 8-corner polygon),
# and hemisphere rays traced at once: small enough for the arrays to stay in cache, which
# made a job 23–26 % faster (bench/farm_probes.py).
CHUNK = 1 << 13
RAY_CHUNK = 1 << 14
# The work in one job when block_rows is left to Goral: ~0.2 s here, so Dask's few
# milliseconds per job stay under 2 %, and a stage of some seconds still has enough
# jobs for a fast worker to take more of them than a slow one.
JOB_EVALUATIONS = 1 << 17  # analytic: point-to-polygon evaluations (rows × patches × samples²)
JOB_RAYS = 1 << 18         # hemisphere: rays (rows × rays per patch)
# Rows of F turned to float64 at once for a product: a few at a time stay in cache
# (twice as fast at n = 10,000 as converting a whole block, bench/farm_probes.py).
PRODUCT_ROWS = 8
# Raised whenever the same settings start to give other numbers (chunk sizes order the
# random draws), so that cached form factors of an older engine are not taken for ours.
REVISION = 4


@dataclass(frozen=True)
class FormFactorSettings:
    """What the form factors depend on, besides geometry (and so part of the cache key).

    Attributes
    ----------
    method : "analytic" or "hemisphere"
    samples : points per patch edge: samples² points per patch ("analytic")
    rays : rays cast from each patch ("hemisphere")
    sky_rays : cosine-weighted rays per patch that measure how much sky it sees ("analytic")
    block_rows : rows of F in one job, or None to size jobs by their work (see
        ``rows_per_block``); boundaries never depend on the workers
    seed : base of every job's random stream
    """

    method: str = "analytic"
    samples: int = 2
    rays: int = 1024
    sky_rays: int = 64
    block_rows: int | None = None
    seed: int = 0


@dataclass(frozen=True)
class FormFactorBlock:
    """Rows ``start:stop`` of F and the fraction of each row's rays that reach the sky.

    Attributes
    ----------
    matrix : (stop - start, n) float32, F[i, j]: fraction of i's light that lands on j
    escape : (stop - start,) float32
    rays : int, rays cast to make the block
    """

    start: int
    stop: int
    matrix: np.ndarray
    escape: np.ndarray
    rays: int

    @property
    def nbytes(self) -> int:
        return self.matrix.nbytes + self.escape.nbytes

    def product(self, vectors: np.ndarray) -> np.ndarray:
        """Rows of F·X for X (n, k), (r, k) float64."""
        out = np.empty((len(self.matrix), vectors.shape[1]))
        for lo in range(0, len(self.matrix), PRODUCT_ROWS):
            out[lo:lo + PRODUCT_ROWS] = self.matrix[lo:lo + PRODUCT_ROWS].astype(np.float64) @ vectors
        return out


def rows_per_block(patch_count: int, settings: FormFactorSettings) -> int:
    """Rows in one job: as asked, or as many as make about one job's worth of work."""
    if settings.block_rows is not None:
        return max(1, settings.block_rows)
    if settings.method == "hemisphere":
        per_row, budget = max(1, settings.rays), JOB_RAYS
    else:
        per_row, budget = max(1, patch_count * settings.samples ** 2), JOB_EVALUATIONS
    return max(1, min(budget // per_row, patch_count))


def row_blocks(patch_count: int, settings: FormFactorSettings) -> list[tuple[int, int]]:
    """Job boundaries: row ranges from the scene's size and the settings alone, so the
    same on any number of workers."""
    step = rows_per_block(patch_count, settings)
    return [(lo, min(lo + step, patch_count)) for lo in range(0, patch_count, step)]


def compute_block(geometry: PatchGeometry, start: int, stop: int,
                  settings: FormFactorSettings) -> FormFactorBlock:
    """One job: rows ``start:stop`` of F, a pure function of its inputs."""
    try:
        method = METHODS[settings.method]
    except KeyError:
        raise SceneError(f"unknown form-factor method {settings.method!r}: "
                         f"use one of {', '.join(sorted(METHODS))}") from None
    rng = job_rng(settings.seed, start, stop)
    before = geometry.tracer.rays_cast
    matrix, escape = method(geometry, np.arange(start, stop), settings, rng)
    matrix = within_the_hemisphere(matrix, escape, settings)
    return FormFactorBlock(start, stop, matrix.astype(np.float32), escape.astype(np.float32),
                           geometry.tracer.rays_cast - before)


def assemble(blocks: Iterable[FormFactorBlock], patch_count: int) -> tuple[np.ndarray, np.ndarray, int]:
    """The dense (n, n) float32 matrix, (n,) escape fractions and ray count from blocks."""
    matrix = np.zeros((patch_count, patch_count), np.float32)
    escape = np.zeros(patch_count, np.float32)
    rays = 0
    for block in blocks:
        matrix[block.start:block.stop] = block.matrix
        escape[block.start:block.stop] = block.escape
        rays += block.rays
    return matrix, escape, rays


def enforce_reciprocity(matrix: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """Average A_i F_ij with A_j F_ji so reciprocity holds exactly."""
    exchange = 0.5 * (areas[:, None] * matrix + (areas[:, None] * matrix).T)
    return (exchange / areas[:, None]).astype(np.float32)


def point_to_polygons(points: np.ndarray, normals: np.ndarray, polygons: np.ndarray,
                      polygon_normals: np.ndarray) -> np.ndarray:
    """Exact form factor from a differential area to a polygon (Lambert's contour integral).

    The polygon is clipped to the hemisphere above each point first, and counts only
    where the point faces the polygon's lit (right-hand normal) side (compiled:
    core/contour.py).

    Parameters
    ----------
    points, normals : (k, 3) float64, receiving points and their unit normals
    polygons : (k, m, 3) float64, corners in order (a repeated corner is harmless)
    polygon_normals : (k, 3) float64, unit

    Returns
    -------
    (k,) float64
    """
    as_float = lambda array: np.asarray(array, np.float64)
    return contour.point_to_polygons(as_float(points), as_float(normals), as_float(polygons),
                                     as_float(polygon_normals))


def _analytic(geometry: PatchGeometry, rows: np.ndarray, settings: FormFactorSettings,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """F_ij = mean over stratified points x_k of i of F(x_k → A_j) · V(x_k, y_k).

    The inner integral is exact; visibility is one occlusion ray from each x_k to a
    stratified point y_k of j. Quadrature over both patches' parameter domains.
    """
    patches, tracer = geometry.patches, geometry.tracer
    n, r, s = len(patches), len(rows), settings.samples * settings.samples
    # Receiving points sit at the centres of their strata: the integrand is smooth but
    # for a log-type kink at shared edges, where jitter would only add noise.
    x = patches.stratum_points(rows, settings.samples)
    normals = patches.normals[rows]
    matrix = np.zeros((r, n))
    columns = max(1, CHUNK // max(1, r * s))
    for lo in range(0, n, columns):
        cols = np.arange(lo, min(lo + columns, n))
        c = len(cols)
        shape = (r, c, s)
        pts = np.broadcast_to(x[:, None], shape + (3,)).reshape(-1, 3)
        nrm = np.broadcast_to(normals[:, None, None], shape + (3,)).reshape(-1, 3)
        col = np.broadcast_to(cols[None, :, None], shape).reshape(-1)
        value = point_to_polygons(pts, nrm, patches.corners[col], patches.normals[col])
        seen = np.flatnonzero(value > 0)
        if len(seen):
            targets = patches.sample_points(col[seen], _stratified_pairs(shape, rng).reshape(-1, 2)[seen])
            # Lift both ends off their surfaces: a grazing segment between neighbours
            # would otherwise clip the float32 triangles it starts or ends on.
            row = np.broadcast_to(rows[:, None, None], shape).reshape(-1)[seen]
            blocked = tracer.occluded(pts[seen] + geometry.lift(row)[:, None] * nrm[seen],
                                      targets + geometry.lift(col[seen])[:, None] * patches.normals[col[seen]])
            # A target behind the receiver's plane lies on the part of the patch the clip
            # already left out, and its ray always crosses whatever the receiver stands on
            # (a box's side, the floor under it): it says nothing of the part in front.
            # Counted, it lost 1.5–5 % of the light of every box side on a floor.
            behind = np.einsum("kd,kd->k", targets - pts[seen], nrm[seen]) <= 0
            value[seen[blocked & ~behind]] = 0.0
        matrix[:, cols] = value.reshape(shape).mean(axis=2)
    matrix[np.arange(r), rows] = 0.0  # a flat patch does not see itself
    escape = _sky_fraction(geometry, rows, settings, rng)
    return matrix, escape


def within_the_hemisphere(matrix: np.ndarray, escape: np.ndarray, settings: FormFactorSettings) -> np.ndarray:
    """Rows of F scaled back to the hemisphere they share (a no-op for the hemisphere
    method, whose rows are 1 − escape by construction).

    Where surfaces overlap (a face duplicated in place, one piercing another), several
    cover the same directions, and each is seen from a point through one ray: their
    integrals add up to more than the 1 − escape of the hemisphere not open to the sky
    (nearly 2 for a face doubled in a closed room), and the patch would gather light
    twice. A row over 1 − escape by more than the sky rays' own noise is scaled to it, and
    any over 1 to 1, so that no patch gathers more than reaches it.
    """
    rays = max(1, int(round(np.sqrt(settings.sky_rays)))) ** 2
    visible = 1.0 - escape
    total = matrix.sum(axis=1)
    noise = 3.0 * np.sqrt(escape * visible / rays) + 1.0 / rays
    target = np.where(total > visible + noise, visible, 1.0)
    over = total > target
    matrix[over] *= (target[over] / total[over])[:, None]
    return matrix


def _stratified_pairs(shape, rng) -> np.ndarray:
    """For each (row, column) pair, samples² stratified points of the column patch."""
    r, c, s = shape
    per_axis = int(round(np.sqrt(s)))
    return shuffled_strata(r * c, per_axis, rng).reshape(r, c, s, 2)


def _sky_fraction(geometry, rows, settings, rng) -> np.ndarray:
    """Fraction of cosine-weighted rays from each row patch that hit nothing."""
    per_axis = max(1, int(round(np.sqrt(settings.sky_rays))))
    count = per_axis * per_axis
    origins, directions = hemisphere_rays(geometry, rows, per_axis, rng)
    blocked = geometry.tracer.occluded_towards(origins, directions)
    return 1.0 - blocked.reshape(len(rows), count).mean(axis=1)


def hemisphere_rays(geometry, rows, per_axis, rng):
    """per_axis² cosine-weighted rays from stratified points of each patch in rows, lifted
    off it: origins and unit directions, (r·per_axis², 3) each."""
    patches = geometry.patches
    where = shuffled_strata(len(rows), per_axis, rng)
    towards = shuffled_strata(len(rows), per_axis, rng)
    normals = patches.normals[rows][:, None]                  # (r, 1, 3)
    origins = patches.points_on(rows, where) + geometry.lift(rows)[:, None, None] * normals
    return origins.reshape(-1, 3), cosine_directions(normals, towards).reshape(-1, 3)


def _hemisphere(geometry: PatchGeometry, rows: np.ndarray, settings: FormFactorSettings,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """F_ij = share of cosine-weighted rays from stratified points of i that land on j."""
    n, r = len(geometry.patches), len(rows)
    per_axis = max(1, int(round(np.sqrt(settings.rays))))
    count = per_axis * per_axis
    matrix = np.zeros((r, n))
    escape = np.zeros(r)
    chunk_rows = max(1, RAY_CHUNK // count)
    for lo in range(0, r, chunk_rows):
        part = rows[lo:lo + chunk_rows]
        origins, directions = hemisphere_rays(geometry, part, per_axis, rng)
        hits = geometry.tracer.intersect(origins, directions)
        landed = geometry.hit_patches(directions, hits)
        local = np.repeat(np.arange(len(part)), count)
        on = landed >= 0
        tally = np.bincount(local[on] * n + landed[on], minlength=len(part) * n)
        matrix[lo:lo + len(part)] = tally.reshape(len(part), n) / count
        escape[lo:lo + len(part)] = np.bincount(local[hits.triangle < 0], minlength=len(part)) / count
    return matrix, escape


METHODS: dict[str, Callable] = {"analytic": _analytic, "hemisphere": _hemisphere}
