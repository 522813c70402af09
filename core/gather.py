"""Final gather at the display's shading nodes: exact direct light plus one gathered bounce.

The solution's patches are constant, so showing them directly (nodal averages) blurs
shadows to patch size and lets a patch's average leak across a contact. Instead, at every
shading node — the points the corners and the render interpolate — the light is gathered
anew (Lischinski et al. 1993; Lightscape's "regather"): lamps, area lights and emissive
faces by shadow rays and the contour integral, and everything else by cosine-weighted rays
that read the light leaving whatever patch they hit. The solution mesh no longer is the
display mesh: noise and blotches of the patches average out over the rays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels, sparse
from .geometry import PatchGeometry
from .lighting import DirectLights
from .patches import Patches
from .rows import unique_rows
from .sampling import job_rng
from .sparse import SparseBlock

# Nodes are moved this share of the way towards the centre of their patches before
# gathering: a node on a contact edge (a wall's foot, a box on the floor) would otherwise
# cast half its rays from inside the other surface.
INSET = 0.02
# A node that sees the back of surfaces with more than this share of its rays is buried
# inside other geometry (a rail's corner inside a chair post); it gathers again from
# INNER of the way towards its patches' centre, as Lightmass drops texels inside geometry.
BURIED = 0.5
INNER = 0.5
# Rays of one gather job: ~0.2 s here, as a form-factor job.
JOB_RAYS = 1 << 18


@dataclass(frozen=True)
class NodeFrames:
    """Where and which way each shading node gathers.

    Attributes
    ----------
    points : (q, 3) float64, nodes moved INSET towards the centre of their largest patch
    inner : (q, 3) float64, the same moved INNER of the way (for buried nodes)
    normals : (q, 3) float64, unit, the area-weighted mean of the patches' normals
    patch : (q,) int64, the largest patch at the node (how far rays must start off it)
    """

    points: np.ndarray
    inner: np.ndarray
    normals: np.ndarray
    patch: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


@dataclass(frozen=True)
class GatherRows:
    """What the gather of nodes ``start:stop`` found, independent of the light it carries.

    Attributes
    ----------
    rows : SparseBlock (r, p): share of each node's rays landing on each patch, and escaping
    points : (r, 3) float64, where each node gathered (moved off buried spots)
    """

    rows: SparseBlock
    points: np.ndarray

    start = property(lambda self: self.rows.start)
    stop = property(lambda self: self.rows.stop)
    escape = property(lambda self: self.rows.escape)
    rays = property(lambda self: self.rows.rays)
    nbytes = property(lambda self: self.rows.nbytes + self.points.nbytes)

    def product(self, vectors: np.ndarray) -> np.ndarray:
        return self.rows.product(vectors)


@dataclass
class GatherMap:
    """The final gather of a bake, kept for re-solves: what it needs besides the light.

    Attributes
    ----------
    frames : the nodes' frames
    matrix : BlockMatrix over nodes of GatherRows, held by the runner
    points : (q, 3) float64, where each node gathered
    escape : (q,) float32, share of each node's rays reaching the sky
    rays : rays per node
    rays_cast : rays cast to make the rows (0 when they came from the cache)
    """

    frames: NodeFrames
    matrix: object
    points: np.ndarray
    escape: np.ndarray
    rays: int
    rays_cast: int = 0


def node_frames(patches: Patches) -> NodeFrames:
    """The gathering frame of every shading node of the patches."""
    q = len(patches.node_positions)
    slots = np.ones(patches.nodes.shape, bool)
    slots[patches.is_triangle, 3] = False
    node = patches.nodes[slots]
    owner = np.broadcast_to(np.arange(len(patches))[:, None], patches.nodes.shape)[slots]
    weight = patches.areas[owner]
    normal = np.stack([np.bincount(node, weight * patches.normals[owner, k], minlength=q) for k in range(3)], 1)
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    largest = np.lexsort((-weight, node))                      # by node, largest patch first
    first = np.unique(node[largest], return_index=True)[1]
    patch = np.zeros(q, np.int64)
    patch[node[largest][first]] = owner[largest][first]
    # Towards the centre of the node's largest patch: the point stays on that patch. (The
    # mean centre of all its patches lies inside a curved surface, under the patches: a
    # sphere's nodes gathered from inside it and went black.)
    towards = patches.centres[patch] - patches.node_positions
    inset = np.where(_on_outlines(patches, patch)[:, None], INNER, INSET)
    return NodeFrames(patches.node_positions + inset * towards, patches.node_positions + INNER * towards,
                      normal / np.where(length > 0, length, 1), patch)


def _on_outlines(patches: Patches, patch: np.ndarray) -> np.ndarray:
    """Open nodes on the outline of something resting on their face (where a covered node
    sits too), (q,) bool. They gather from INNER of the way in: at the outline itself a
    node looks half into the lit gap under a hanging panel, or half under the box."""
    covered = patches.covered[patch]
    if not covered.any():
        return covered
    extent = max(float(np.ptp(patches.node_positions, axis=0).max()), 1e-9)
    keys = np.round(patches.node_positions / (1e-7 * extent)).astype(np.int64)
    place = unique_rows(keys)[1]
    under = np.zeros(place.max() + 1, bool)
    under[place[covered]] = True
    return ~covered & under[place]


def node_blocks(node_count: int, rays: int) -> list[tuple[int, int]]:
    """Job boundaries over nodes, from the scene's size and the settings alone."""
    step = max(1, JOB_RAYS // max(1, rays))
    return [(lo, min(lo + step, node_count)) for lo in range(0, node_count, step)]


def gather_block(geometry: PatchGeometry, frames: NodeFrames, start: int, stop: int, rays: int,
                 seed: int) -> GatherRows:
    """Job: which patches the cosine-weighted rays of nodes ``start:stop`` land on, sparse.

    A pure function of its inputs (random numbers keyed by the seed and each node). A
    buried node casts its rays once more from its inner point, with a stream of its own.
    """
    before = geometry.tracer.rays_cast
    per_axis = max(1, int(round(np.sqrt(rays))))
    nodes = np.arange(start, stop)
    points = frames.points[nodes].copy()
    first = _cast(geometry, points, frames.normals[nodes], frames.patch[nodes], nodes, per_axis,
                  kernels.stream_key(seed, 3))
    buried = np.flatnonzero(first[4] > BURIED)
    if len(buried) == 0:
        return GatherRows(sparse.joined([first], start, len(geometry.patches), geometry.tracer.rays_cast - before),
                          points)
    points[buried] = frames.inner[nodes[buried]]
    again = _cast(geometry, points[buried], frames.normals[nodes[buried]], frames.patch[nodes[buried]],
                  nodes[buried], per_axis, kernels.stream_key(seed, 3, 1))
    rows = sparse.joined([_replace_rows(first, again, buried)], start, len(geometry.patches),
                         geometry.tracer.rays_cast - before)
    return GatherRows(rows, points)


def _cast(geometry, points, normals, patch, nodes, per_axis, key):
    """The rows of points' rays: (indptr, indices, values, escape, share hitting backs)."""
    patches, count = geometry.patches, per_axis * per_axis
    step = max(1, sparse.RAY_BATCH // count)
    parts = []
    for lo in range(0, len(points), step):
        part = slice(lo, lo + step)
        origins, directions = kernels.point_rays(points[part], normals[part], geometry.lift(patch[part]),
                                                 nodes[part], per_axis, key)
        hits = geometry.tracer.first_hits(origins, directions)
        parts.append(kernels.tally(hits, directions, geometry.triangle_patch, patches.normals, patches.twin,
                                   len(origins) // count, count))
    return sparse.stacked(parts)


def _replace_rows(rows, others, chosen):
    """Rows with rows ``chosen`` taken from ``others`` (one per chosen row, in order)."""
    indptr, indices, values, escape = rows[:4]
    lengths = np.diff(indptr)
    starts = indptr[:-1].copy()
    lengths[chosen] = np.diff(others[0])
    starts[chosen] = others[0][:-1] + len(indices)             # into the concatenation below
    pool_indices, pool_values = np.concatenate([indices, others[1]]), np.concatenate([values, others[2]])
    take = np.repeat(starts - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths) + np.arange(lengths.sum())
    escape = escape.copy()
    escape[chosen] = others[3]
    return (np.concatenate([[0], np.cumsum(lengths)]), pool_indices[take], pool_values[take], escape)


def node_direct(geometry: PatchGeometry, lights: DirectLights, points: np.ndarray, frames: NodeFrames,
                start: int, stop: int, seed: int) -> np.ndarray:
    """Job: irradiance from lamps, area lights and exactly integrated emitters at nodes
    ``start:stop``, gathered at ``points`` (r, 3); (r, 3) float64."""
    where = slice(start, stop)
    return lights.irradiance(geometry, points, frames.normals[where], geometry.lift(frames.patch[where]),
                             job_rng(seed, start, stop, 4))


def gather_matrix(geometry: PatchGeometry, frames: NodeFrames, rays: int, seed: int = 0, run=None,
                  progress=None):
    """The gather's rows for every node as jobs, kept where they ran (a BlockMatrix over nodes)."""
    from .bake import run_here
    from .matrix import BlockMatrix

    run = run or run_here
    jobs = [(geometry, frames, lo, hi, rays, seed) for lo, hi in node_blocks(len(frames), rays)]
    tick = None if progress is None else (lambda done: progress("gather", done, len(jobs)))
    return BlockMatrix(run, run.keep(gather_block, jobs, tick), len(frames))


def gathered_points(matrix) -> np.ndarray:
    """Where each node of a gather matrix gathered, (q, 3), fetched without the rows."""
    from .matrix import block_points

    points = np.zeros((matrix.size, 3))
    for start, stop, part in matrix.run(block_points, [(h,) for h in matrix.handles]):
        points[start:stop] = part
    return points


def direct(geometry: PatchGeometry, lights: DirectLights, found: GatherMap, seed: int = 0,
           run=None) -> np.ndarray:
    """Irradiance from ``lights`` at the points every node gathered from, (q, 3), as jobs."""
    from .bake import run_here

    run = run or run_here
    jobs = [(geometry, lights, found.points[lo:hi], found.frames, lo, hi, seed)
            for lo, hi in node_blocks(len(found.frames), found.rays)]
    parts = run(node_direct, jobs)
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def irradiance(found: GatherMap, direct_light: np.ndarray, exitance: np.ndarray, sky: np.ndarray) -> np.ndarray:
    """Irradiance H at every node, (q, 3): its exact direct light, plus the gathered
    bounce G·exitance and the sky through the rays that escaped.

    ``exitance`` (p, 3) is the light leaving each patch *except* what the direct light
    gives exactly (an exactly integrated emitter adds only what it reflects).
    """
    sky_light = np.pi * found.escape[:, None].astype(np.float64) * np.asarray(sky)[None, :]
    return direct_light + found.matrix.product(exitance) + sky_light
