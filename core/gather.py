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

import numpy as np

from .geometry import PatchGeometry
from .lighting import DirectLights
from .patches import Patches
from .sampling import cosine_directions, job_rng, shuffled_strata

# Nodes are moved this share of the way towards the centre of their patches before
# gathering: a node on a contact edge (a wall's foot, a box on the floor) would otherwise
# cast half its rays from inside the other surface.
INSET = 0.02
# Rays of one gather job: ~0.2 s here, as a form-factor job.
JOB_RAYS = 1 << 18


def node_frames(patches: Patches) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where and which way each shading node gathers, and the patch it belongs to most.

    Returns
    -------
    points : (q, 3) float64, nodes moved INSET towards their patches' area-weighted centre
    normals : (q, 3) float64, unit, the area-weighted mean of the patches' normals
    patch : (q,) int64, the largest patch at the node (how far rays must start off it)
    """
    q = len(patches.node_positions)
    slots = np.ones(patches.nodes.shape, bool)
    slots[patches.is_triangle, 3] = False
    node = patches.nodes[slots]
    owner = np.broadcast_to(np.arange(len(patches))[:, None], patches.nodes.shape)[slots]
    weight = patches.areas[owner]
    total = np.maximum(np.bincount(node, weight, minlength=q), 1e-300)
    centre = np.stack([np.bincount(node, weight * patches.centres[owner, k], minlength=q) for k in range(3)], 1)
    normal = np.stack([np.bincount(node, weight * patches.normals[owner, k], minlength=q) for k in range(3)], 1)
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normals = normal / np.where(length > 0, length, 1)
    points = patches.node_positions + INSET * (centre / total[:, None] - patches.node_positions)
    largest = np.lexsort((-weight, node))                      # by node, largest patch first
    first = np.unique(node[largest], return_index=True)[1]
    patch = np.zeros(q, np.int64)
    patch[node[largest][first]] = owner[largest][first]
    return points, normals, patch


def node_blocks(node_count: int, rays: int) -> list[tuple[int, int]]:
    """Job boundaries over nodes, from the scene's size and the settings alone."""
    step = max(1, JOB_RAYS // max(1, rays))
    return [(lo, min(lo + step, node_count)) for lo in range(0, node_count, step)]


def gather_block(geometry: PatchGeometry, lights: DirectLights, exitance: np.ndarray,
                 points: np.ndarray, normals: np.ndarray, patch: np.ndarray,
                 start: int, stop: int, rays: int, seed: int) -> np.ndarray:
    """Job: irradiance H at nodes ``start:stop``, (r, 3) float64.

    Parameters
    ----------
    exitance : (p, 3) float64, light leaving each patch that lights others *except*
        what ``lights`` already gives exactly (so an exactly integrated emitter adds
        only what it reflects)
    points, normals, patch : from :func:`node_frames` (all nodes)
    rays : cosine-weighted rays per node (rounded down to a square)
    """
    rng = job_rng(seed, start, stop, 3)
    where = slice(start, stop)
    lift = geometry.lift(patch[where])
    per_axis = max(1, int(round(np.sqrt(rays))))
    count = per_axis * per_axis
    r = stop - start
    direct = lights.irradiance(geometry, points[where], normals[where], lift, rng)
    origins = np.repeat(points[where] + lift[:, None] * normals[where], count, axis=0)
    directions = cosine_directions(normals[where][:, None], shuffled_strata(r, per_axis, rng)).reshape(-1, 3)
    hits = geometry.tracer.first_hits(origins, directions)
    landed = geometry.hit_patches(directions, hits)
    arriving = np.where((landed >= 0)[:, None], exitance[np.maximum(landed, 0)], 0.0)
    arriving[hits < 0] = np.pi * np.asarray(lights.sky)
    return direct + arriving.reshape(r, count, 3).mean(axis=1)


def gather(geometry: PatchGeometry, lights: DirectLights, exitance: np.ndarray, rays: int,
           seed: int = 0, run=None, progress=None) -> np.ndarray:
    """Irradiance H at every shading node, (q, 3) float64, as node-block jobs."""
    from .bake import run_here

    run = run or run_here
    points, normals, patch = node_frames(geometry.patches)
    blocks = node_blocks(len(points), rays)
    jobs = [(geometry, lights, exitance, points, normals, patch, lo, hi, rays, seed) for lo, hi in blocks]
    tick = None if progress is None else (lambda done: progress("gather", done, len(jobs)))
    parts = run(gather_block, jobs, tick)
    return np.concatenate(parts) if parts else np.zeros((0, 3))
