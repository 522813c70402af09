"""Ray-cast image of a camera view: irradiance interpolated across patches (Gouraud) times
the albedo at each hit, so image textures stay sharp, plus emission."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .camera import Camera
from .geometry import PatchGeometry
from .lighting import DirectLights
from .patches import BACK_ORDER_QUAD, BACK_ORDER_TRIANGLE
from .sampling import job_rng

# Pixels per tile edge; tiles are the render's jobs. A 64-pixel tile took ~2 ms, less
# than a farm's per-job cost (bench/farm.py), so tiles are large: 72 for 1152×900.
TILE = 128


def tiles(camera: Camera, size: int = TILE) -> list[tuple[int, int, int, int]]:
    """Screen tiles (x0, y0, x1, y1), row by row; they depend only on the resolution."""
    return [(x, y, min(x + size, camera.resolution_x), min(y + size, camera.resolution_y))
            for y in range(0, camera.resolution_y, size)
            for x in range(0, camera.resolution_x, size)]


# What a render holds, by tracemalloc of tests/core/test_memory.py (the Cornell box with a
# lamp, 2 threads): the tiles' float32 RGB until they are assembled and the assembled
# image, 12 bytes a pixel each; and for each tile in flight, per camera sample, its raster
# points, rays, hits, corner weights and nodes and shading temporaries: 330-360 bytes
# interpolated, 1310-1510 lit per sample (PixelDirect: shadow rays, one light at a time).
IMAGE_PIXEL_BYTES = 12
RENDER_PIXEL_BYTES = 2 * IMAGE_PIXEL_BYTES
SAMPLE_BYTES = 400
DIRECT_SAMPLE_BYTES = 1800
# Writing a PNG holds, besides the image, the exposure-scaled copy, OpenImageIO's buffers
# of the view transform, the display values and the 8-bit codes' temporaries: the
# process grew by 48 bytes a pixel writing a 2048² image (36 of them numpy's); an EXR
# is written from the image itself.
PNG_PIXEL_BYTES = 48


@dataclass(frozen=True)
class RenderSize:
    """A camera render to plan for: pixels, samples per pixel side (aa), whether a PNG is written."""

    width: int
    height: int
    aa: int
    png: bool = False

    def bytes(self, threads: int | None = None, direct: bool = True) -> int:
        """Peak bytes of :func:`render` with ``threads`` tiles at once (this process's
        usable cores by default) and the image's output, samples lit per sample or not."""
        from .bake import usable_cores

        pixels = self.width * self.height
        tile_samples = min(TILE, self.width) * min(TILE, self.height) * self.aa ** 2
        count = math.ceil(self.width / TILE) * math.ceil(self.height / TILE)
        in_flight = min(threads or usable_cores(), count) * tile_samples * (
            DIRECT_SAMPLE_BYTES if direct else SAMPLE_BYTES)
        written = (IMAGE_PIXEL_BYTES + (PNG_PIXEL_BYTES if self.png else 0)) * pixels
        return max(RENDER_PIXEL_BYTES * pixels + in_flight, written)

    def largest_fitting(self, room: int, threads: int | None = None) -> tuple[int, int] | None:
        """The largest (width, height) of this shape whose render takes at most ``room``
        bytes, or None when not even one pixel does."""
        def size(width: int) -> tuple[int, int]:
            return width, max(1, round(width * self.height / self.width))

        def fits(width: int) -> bool:
            return replace(self, width=width, height=size(width)[1]).bytes(threads) <= room

        if not fits(1):
            return None
        low, high = 1, self.width
        while low < high:                    # the widest that fits
            middle = (low + high + 1) // 2
            low, high = (middle, high) if fits(middle) else (low, middle - 1)
        return size(low)


# A patch whose corners' lamp light differs by more than this share of its mean (a
# shadow edge crosses it) is lit per sample, by shadow rays, instead of interpolated.
SHARP = 0.2


@dataclass(frozen=True)
class PixelDirect:
    """Direct light computed at each camera sample where interpolation would blur it.

    Attributes
    ----------
    lights : the lights computed per sample (the lamps)
    node_direct : (q, 3) float64, their part of the nodes' H/π (what is interpolated
        elsewhere and replaced here)
    node_normals : (q, 3) float64, unit, interpolated into each sample's shading normal
    sharp : (p,) bool, the patches lit per sample
    """

    lights: DirectLights
    node_direct: np.ndarray
    node_normals: np.ndarray
    sharp: np.ndarray

    @classmethod
    def where_sharp(cls, patches, lights: DirectLights, node_direct: np.ndarray,
                    node_normals: np.ndarray, moved: np.ndarray | None = None) -> PixelDirect:
        """Per-sample direct light on the patches a shadow edge (or a light's falloff) crosses,
        and on those with a ``moved`` node.

        ``node_direct`` is irradiance H (W/m²) at the nodes. ``moved`` (q,) bool marks the
        nodes that took their light from inside a patch: on the outline of a lamp hanging
        20 mm under a ceiling such a node held the light from over the lamp, so its patches
        looked even and the falloff at the outline was smeared over them (+6 … +12 % on the
        ceiling's row seen behind the lamp)."""
        light = node_direct.sum(axis=1)[patches.nodes]                    # (p, 4)
        mean = np.maximum(light.mean(axis=1), 1e-3 * max(float(light.mean()), 1e-300))
        sharp = (light.max(axis=1) - light.min(axis=1)) > SHARP * mean
        if moved is not None:
            sharp |= moved[patches.nodes].any(axis=1)
        return cls(lights, node_direct / np.pi, node_normals, sharp)


def render_tile(geometry: PatchGeometry, node_irradiance: np.ndarray, sky: np.ndarray,
                camera: Camera, tile: tuple[int, int, int, int], aa: int = 2,
                seed: int = 0, direct: PixelDirect | None = None) -> np.ndarray:
    """One job: the linear radiance of a tile, aa × aa stratified samples per pixel.

    Parameters
    ----------
    node_irradiance : (q, 3) float64, H/π at shading nodes: the radiance a white
        surface would have there
    sky : (3,) float64, radiance seen where rays escape (Cycles shows the world)
    direct : where and how to light samples directly (None: interpolate everywhere)

    Returns
    -------
    (y1 - y0, x1 - x0, 3) float32, row 0 at the top
    """
    x0, y0, x1, y1 = tile
    rng = job_rng(seed, x0, y0, 2)
    samples = camera.stratified_samples(x0, y0, x1, y1, aa, rng)
    origins, directions = camera.rays(samples)
    near, far = camera.clip_distances(directions)
    hits = geometry.tracer.intersect(origins, directions, skip=near)
    hits.triangle[hits.distance > far] = -1
    colour = shade_hits(geometry, node_irradiance, directions, hits, sky, origins, direct, rng)
    per_pixel = colour.reshape(y1 - y0, x1 - x0, aa * aa, 3).mean(axis=2)
    return per_pixel.astype(np.float32)


def shade_hits(geometry: PatchGeometry, node_irradiance: np.ndarray, directions: np.ndarray,
               hits, sky: np.ndarray, origins: np.ndarray | None = None, direct: PixelDirect | None = None,
               rng: np.random.Generator | None = None) -> np.ndarray:
    """Radiance seen along each ray, (k, 3): albedo × Gouraud-interpolated H/π + emission,
    on the side of the patch the ray arrives at; on ``direct.sharp`` patches the direct
    part of H is computed at the hit itself (shadow rays), the rest interpolated.

    The back of a one-sided face has no patch and shows black, as it has no light.
    """
    patches = geometry.patches
    front, slots, weights = geometry.surface_points(hits)
    hit = front >= 0
    seen = geometry.hit_patches(directions, hits)
    back = hit & (seen != front)
    order = np.where(patches.is_triangle[np.maximum(front, 0), None], BACK_ORDER_TRIANGLE,
                     BACK_ORDER_QUAD)
    own_slots = np.where(back[:, None], np.take_along_axis(order, slots, axis=1), slots)
    surface = np.maximum(seen, 0)
    nodes = patches.nodes[surface[:, None], own_slots]                    # (k, 3)
    lighting = np.einsum("kc,kcd->kd", weights, node_irradiance[nodes])
    if direct is not None:
        exact = np.flatnonzero(hit & (seen >= 0) & direct.sharp[surface])
        if len(exact):
            lighting[exact] += _direct_here(geometry, direct, origins[exact], directions[exact],
                                            hits.distance[exact], surface[exact], nodes[exact], weights[exact], rng)
    mu = (np.abs(np.einsum("kd,kd->k", directions, patches.normals[surface]))   # layers reflect more at grazing
          if patches.layers else None)
    shaded = patches.albedo(surface, own_slots, weights, mu) * lighting + patches.emission[surface]
    colour = np.where(hit[:, None], np.where((seen >= 0)[:, None], shaded, 0.0), sky[None, :])
    return colour


def _direct_here(geometry, direct: PixelDirect, origins, directions, distance, patch, nodes, weights, rng):
    """Exact direct H/π at hit points less its interpolation from the nodes, (k, 3)."""
    points = origins + distance[:, None] * directions
    normal = np.einsum("kc,kcd->kd", weights, direct.node_normals[nodes])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    exact = direct.lights.irradiance(geometry, points, normal, geometry.lift(patch), rng) / np.pi
    return exact - np.einsum("kc,kcd->kd", weights, direct.node_direct[nodes])


def render(geometry: PatchGeometry, node_irradiance: np.ndarray, sky: np.ndarray, camera: Camera,
           aa: int = 2, seed: int = 0, run=None, progress=None, direct: PixelDirect | None = None) -> np.ndarray:
    """The whole view as tile jobs, (h, w, 3) float32 linear radiance.

    ``run`` and ``progress`` are as in :mod:`goral.core.bake` (in-process by default);
    ``direct`` lights the samples on patches a shadow edge crosses by shadow rays.
    """
    from .bake import run_here

    run = run or run_here
    tile_list = tiles(camera)
    jobs = [(geometry, node_irradiance, np.asarray(sky, float), camera, tile, aa, seed, direct)
            for tile in tile_list]
    tick = None if progress is None else (lambda done: progress("render", done, len(jobs)))
    return assemble(camera, tile_list, run(render_tile, jobs, tick))


def assemble(camera: Camera, tile_list: list, images: list[np.ndarray]) -> np.ndarray:
    """Tiles back into one (h, w, 3) float32 image, in order."""
    image = np.zeros((camera.resolution_y, camera.resolution_x, 3), np.float32)
    for (x0, y0, x1, y1), pixels in zip(tile_list, images):
        image[y0:y1, x0:x1] = pixels
    return image
