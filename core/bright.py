"""The final gather's brightest patches, lit into the shading nodes exactly, as area lights are.

A small, very bright surface — the ceiling right above a two-sided lamp, a sunlit patch,
a lamp's hot spot — passes its light on to the rest of the scene through the few of a
node's cosine-weighted rays that happen to land on it: neighbouring nodes catch it two
times or none, and the render shows blotches a few patches wide. The patches that put
the most variance into the gather are taken out of the sampled part (their exitance
counts zero where a ray lands on them) and integrated at every node instead: the
contour integral of the patch's polygon times the share of shadow rays to stratified
points of it that arrive (as ``lighting.area_irradiance`` does), so each is counted once.

What a node receives from them is linear in their exitance: rows D (nodes × chosen
patches) of form factors with their visibility, kept beside the gather's rows, so a
re-solve after a colour, emission or lamp change reuses them without a ray.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .formfactors import point_to_polygons
from .geometry import PatchGeometry
# The emitters' own sampling and weighting, so a patch is integrated as an area light is.
from .lighting import _points_on_polygon, _weighted_visibility
from .sampling import job_rng, shuffled_strata

# Patches integrated exactly at most; each costs every node a contour integral and
# SHADOW_RAYS shadow rays. bench/blotches.py's boxes choose 30-130 (docs/benchmarks.md).
MOST = 256
# A patch is chosen only if its share of the gather's variance is at least this: a scene
# whose light is spread evenly (a furnace, a sky-lit room) chooses none and pays nothing.
LEAST_SHARE = 0.0002
# ... and only if it is this many times brighter than the mean exitance the gather's rays
# find: a small, very bright surface (the ceiling round a lamp's edge: 15-80× in the
# blotch boxes). The hot spots of a lamp-lit room (4-6×) are found as well by the rays,
# and taking 16-256 of them out raised the 33k-corner room's error from 0.82 to 0.87-0.95 %.
BRIGHTER = 8.0
# Shadow rays from each node to each chosen patch: 4 and 16 left the same block error in
# bench/blotches.py (most nodes see a chosen patch whole or not at all).
SHADOW_RAYS = 4


@dataclass(frozen=True)
class BrightRows:
    """What nodes ``start:stop`` receive from the chosen patches per unit of their exitance.

    Attributes
    ----------
    start, stop : int, the nodes
    columns : (k,) int64, the chosen patches
    values : (r, k) float32, form factor node → patch times its visibility
    """

    start: int
    stop: int
    columns: np.ndarray
    values: np.ndarray

    @property
    def nbytes(self) -> int:
        return self.columns.nbytes + self.values.nbytes

    def product(self, vectors: np.ndarray) -> np.ndarray:
        """Rows of D·X for X (p, k) over all patches, (r, k) float64."""
        return self.values.astype(np.float64) @ np.asarray(vectors, np.float64)[self.columns]


@dataclass
class BrightLight:
    """The chosen patches of a bake and their rows, kept for re-solves.

    Attributes
    ----------
    columns : (k,) int64, the chosen patches
    matrix : BlockMatrix over nodes of BrightRows, held by the runner (None when k is 0)
    rays_cast : shadow rays cast to make the rows
    """

    columns: np.ndarray
    matrix: object = None
    rays_cast: int = 0

    def sampled(self, exitance: np.ndarray) -> np.ndarray:
        """The exitance the gather's rays read, (p, 3): the chosen patches' taken out."""
        exitance = np.array(exitance, np.float64)
        exitance[self.columns] = 0.0
        return exitance

    def product(self, exitance: np.ndarray, nodes: int) -> np.ndarray:
        """Irradiance at every node from the chosen patches' ``exitance`` (p, 3), (q, 3)."""
        if self.matrix is None:
            return np.zeros((nodes, exitance.shape[1]))
        return self.matrix.product(exitance)

    def release(self) -> None:
        if self.matrix is not None:
            self.matrix.release()


def column_sums(block, columns: int) -> np.ndarray:
    """Job: the shares of a gather block's rays that land on each patch, summed over its nodes, (p,)."""
    rows = block.rows
    return np.bincount(rows.indices, rows.values.astype(np.float64), minlength=columns)


def chosen(landing: np.ndarray, exitance: np.ndarray, most: int = MOST, least_share: float = LEAST_SHARE,
           brighter: float = BRIGHTER) -> np.ndarray:
    """The patches whose exact integration takes the most variance out of the gather, (k,)
    int64, in order.

    A node's gathered bounce is the mean exitance X its rays land on. Taking patch j out
    of the sampled part (a share F_j of the rays, exitance B_j) lowers E[X²] by F_j·B_j²
    and E[X]² by about 2·F_j·B_j·E[X]: the variance falls by F_j·B_j·(B_j − 2·E[X]), which
    is a gain only for a patch over twice as bright as what the node gathers (taking out
    an ordinary patch adds the noise of how many rays hit it: a furnace, exact by rays,
    went ±6 %). Summed over nodes, Σ_i F_ij is ``landing`` (p,), what the gather's own
    rays found (a patch no node sees, like the ceiling right above a lamp, gains nothing),
    E[X] the landing-weighted mean exitance, each patch's brightest band of ``exitance``
    (p, 3). A patch is chosen if its gain is at least ``least_share`` of Σ F·B², and if it
    is ``brighter`` times E[X] at least.
    """
    brightest = np.max(np.maximum(exitance, 0.0), axis=1)
    seen = landing.sum()
    if not seen > 0:
        return np.zeros(0, np.int64)
    mean = float(landing @ brightest) / seen
    gain = np.where(brightest >= brighter * mean, landing * brightest * (brightest - 2 * mean), 0.0)
    order = np.argsort(-gain, kind="stable")[:most]
    order = order[(gain[order] > 0) & (gain[order] >= least_share * float(landing @ brightest ** 2))]
    return np.sort(order).astype(np.int64)


def bright_block(geometry: PatchGeometry, points: np.ndarray, normals: np.ndarray, lift: np.ndarray,
                 columns: np.ndarray, start: int, stop: int, shadow_rays: int, seed: int,
                 earlier: BrightRows | None = None) -> BrightRows:
    """Job: rows ``start:stop`` of D for nodes gathering at ``points`` (r, 3) with ``normals``
    and ``lift`` (r,); the columns ``earlier`` rows of the same nodes hold are taken from them.

    D is what ``lighting.area_irradiance`` gives a patch of radiance 1/π: its contour
    integral, times the share of shadow rays to stratified points of it that arrive,
    weighted by their share of it. Here it is taken for GROUP patches at once (one call
    per patch cost more in numpy's per-call overhead than in arithmetic).

    A pure function of its inputs: each patch's shadow rays are keyed by the seed, the
    nodes and the patch, so its column has the same bits whichever others are chosen with it.
    """
    values = np.zeros((stop - start, len(columns)), np.float32)
    known = {} if earlier is None else {int(c): k for k, c in enumerate(earlier.columns)}
    new = []
    for k, column in enumerate(columns.tolist()):
        if column in known:
            values[:, k] = earlier.values[:, known[column]]
        else:
            new.append(k)
    origins = points + lift[:, None] * normals            # shadow rays start off the surface
    for lo in range(0, len(new), GROUP):
        group = columns[new[lo:lo + GROUP]]
        values[:, new[lo:lo + GROUP]] = _form_factors(geometry, points, normals, origins, lift, group,
                                                      start, stop, shadow_rays, seed).T
    return BrightRows(start, stop, columns, values)


# Patches whose contour integrals one call takes: ~1000 nodes × 8 pairs, a few MiB.
GROUP = 8


def _form_factors(geometry, points, normals, origins, lift, group, start, stop, shadow_rays, seed) -> np.ndarray:
    """Form factor node → patch times its visibility for the patches ``group`` (g,), (g, r)."""
    patches = geometry.patches
    r, g = len(points), len(group)
    corners, facing = patches.corners[group], patches.normals[group]
    value = point_to_polygons(np.tile(points, (g, 1)), np.tile(normals, (g, 1)), np.repeat(corners, r, axis=0),
                              np.repeat(facing, r, axis=0)).reshape(g, r)
    # A node in the patch's plane (a coplanar neighbour, or on the patch itself) sees it
    # edge-on, where the contour integral counts all of it: only nodes clearly in front
    # count, by half the lift rays take plus twice the patch's own warp (a subdivided
    # pebble's nodes sat up to its bulge off its warped quads' mean planes, and saw them
    # fill their hemispheres).
    height = np.einsum("grd,gd->gr", points[None] - patches.centres[group][:, None], facing)
    value[height <= 0.5 * lift + 2 * geometry.warp[group][:, None]] = 0.0
    per_axis = max(1, int(round(np.sqrt(shadow_rays))))
    count = per_axis * per_axis
    seen, targets = [], []
    for k, column in enumerate(group.tolist()):
        found = np.flatnonzero(value[k] > 0)
        uv = shuffled_strata(len(found), per_axis, job_rng(seed, start, stop, 6, column)).reshape(-1, 2)
        targets.append(_points_on_polygon(corners[k], uv) + geometry.tracer.epsilon * facing[k])
        seen.append(found)
    if not sum(len(found) for found in seen):
        return value
    sources = np.concatenate([np.repeat(origins[found], count, axis=0) for found in seen])
    blocked = geometry.tracer.occluded(sources, np.concatenate(targets))
    at = 0
    for k, found in enumerate(seen):
        ends = targets[k].reshape(len(found), count, 3)
        value[k, found] *= _weighted_visibility(points[found], normals[found], ends, facing[k],
                                                blocked[at:at + len(found) * count].reshape(len(found), count))
        at += len(found) * count
    return value


def bright_light(geometry: PatchGeometry, found, exitance: np.ndarray, seed: int = 0, run=None,
                 most: int = MOST, earlier: BrightLight | None = None) -> BrightLight:
    """Choose the brightest patches for the final gather ``found`` (a GatherMap) under
    ``exitance`` (p, 3), and compute their rows as jobs over the gather's node blocks.

    ``earlier`` is a re-solve's previous choice over the same gather: returned as it is if
    the choice is the same (no ray is cast), else its rows are kept for the patches chosen
    again and only the others cast rays. Either way the bits are a fresh bake's.
    """
    from .bake import run_here
    from .gather import node_blocks
    from .matrix import BlockMatrix

    run = run or run_here
    if most <= 0:
        return BrightLight(np.zeros(0, np.int64))
    p = len(geometry.patches)
    landing = np.zeros(p)
    for part in found.matrix.run(column_sums, [(h, p) for h in found.matrix.handles]):   # where the rows are
        landing += part
    columns = chosen(landing, exitance, most)
    if earlier is not None and np.array_equal(columns, earlier.columns):
        return earlier
    if len(columns) == 0:
        return BrightLight(columns)
    frames = found.frames
    blocks = node_blocks(len(frames), found.rays)
    kept = earlier.matrix.handles if earlier is not None and earlier.matrix is not None else [None] * len(blocks)
    before = geometry.tracer.all_rays
    jobs = [(geometry, found.points[lo:hi], frames.normals[lo:hi], geometry.lift(frames.patch[lo:hi]), columns,
             lo, hi, SHADOW_RAYS, seed, old) for (lo, hi), old in zip(blocks, kept)]
    matrix = BlockMatrix(run, run.keep(bright_block, jobs), len(frames))
    return BrightLight(columns, matrix, geometry.tracer.all_rays - before)
