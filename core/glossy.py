"""The direct light that specular layers reflect, sent where their lobes send it.

Radiosity spreads what a surface reflects evenly over its hemisphere. For the specular
layer of a Principled BSDF under a lamp that goes wrong where it shows: a wall lit from
above by a ceiling panel sends its glancing reflection down to the floor, not half of it
up to the ceiling (the everyday room's ceiling came out +3.5 % against Cycles, its floor
−1.2 %). So the specular share of each patch's direct light is traced instead: rays leave
the patch around the mirror direction of each light (GGX's visible normals, Heitz 2018),
and what they carry lands as irradiance on the patches they hit, or leaves the scene.
What arrives from everywhere (the sky, the bounces) is still spread: for light from all
directions the lobes' sum is close to even.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import layers
from .geometry import PatchGeometry
from .lighting import DirectLights, arrivals
from .sampling import job_rng, stratified_square, tangent_frames

# Rays per patch that reflects direct light specularly (each carries 1/RAYS of it).
RAYS = 16


@dataclass(frozen=True)
class Redirected:
    """The specular share of the direct light, taken from its patches and landed elsewhere.

    taken : (p, 3) W/m², exitance each patch no longer sends out evenly
    landed : (p, 3) W/m², irradiance each patch receives from the traced reflections
    """

    taken: np.ndarray
    landed: np.ndarray


def redirect(geometry: PatchGeometry, lights: DirectLights, lamp_light: np.ndarray, seed: int = 0) -> Redirected:
    """Traces the specular reflection of ``lamp_light`` (p, 3), each patch's shadowed
    irradiance from lamps, area lights and emitters (not the sky)."""
    patches = geometry.patches
    p = len(patches)
    taken, landed = np.zeros((p, 3)), np.zeros((p, 3))
    glossy = np.flatnonzero((patches.layer >= 0) & (lamp_light.max(axis=1) > 0))
    if len(glossy) == 0 or not patches.layers:
        return Redirected(taken, landed)
    plain = np.array([layer.plain for layer in patches.layers])
    glossy = glossy[~plain[patches.layer[glossy]]]
    if len(glossy) == 0:
        return Redirected(taken, landed)
    weights, towards = arrivals(lights, patches.centres[glossy], patches.normals[glossy])
    if weights.shape[1] == 0:
        return Redirected(taken, landed)
    share = weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-300)            # (g, l)
    cosines = np.clip(np.einsum("gld,gd->gl", towards, patches.normals[glossy]), 0.0, 1.0)
    specular = _specular_share(patches, glossy, cosines)                                # (g, l, 3)
    per_light = share[..., None] * specular * lamp_light[glossy][:, None, :]            # (g, l, 3) W/m²
    taken[glossy] = per_light.sum(axis=1)
    rng = job_rng(seed, 0, p, 7)
    chosen, energy, origins, directions, source = _rays(geometry, glossy, per_light, towards, rng)
    if len(origins):
        hit = geometry.hit_patches(directions, geometry.tracer.first_hits(origins, directions))
        kept = hit >= 0
        np.add.at(landed, hit[kept], energy[kept] * patches.areas[source[kept], None])
        landed /= patches.areas[:, None]
    return Redirected(taken, landed)


def _specular_share(patches, glossy: np.ndarray, cosines: np.ndarray) -> np.ndarray:
    """(g, l, 3): the share of light arriving at each cosine that the layers reflect
    specularly: all they send back into the room, less the diffuse part."""
    share = np.zeros(cosines.shape + (3,))
    for index, layer in enumerate(patches.layers):
        rows = np.flatnonzero(patches.layer[glossy] == index)
        if len(rows) == 0 or layer.plain:
            continue
        base = patches.base[glossy[rows]]
        diffuse_only = layer.transport(base, np.zeros(len(rows)))
        for light in range(cosines.shape[1]):
            reflected = layers.albedo(layer.roughness, layer.eta, cosines[rows, light])
            share[rows, light] = np.maximum(layer.transport(base, reflected) - diffuse_only, 0.0)
    return share


def _rays(geometry, glossy, per_light, towards, rng):
    """RAYS rays per glossy patch from stratified points of it, each reflecting one light
    (chosen by its share of the reflection) off a GGX visible normal; rays that would
    leave below the surface are dropped and the patch's others carry its light.
    Returns (light, energy (k, 3) W/m² of the source patch, origins, directions, source patch)."""
    patches = geometry.patches
    g, lights = per_light.shape[:2]
    strength = per_light.max(axis=2)                                                    # (g, l)
    probability = strength / np.maximum(strength.sum(axis=1, keepdims=True), 1e-300)
    per_axis = int(np.sqrt(RAYS))
    source = np.repeat(glossy, per_axis * per_axis)
    row = np.repeat(np.arange(g), per_axis * per_axis)
    cumulative = np.cumsum(probability, axis=1)[row]
    light = np.minimum((rng.random(len(row))[:, None] > cumulative).sum(axis=1), lights - 1)
    energy = per_light[row, light] / np.maximum(probability[row, light], 1e-300)[:, None]
    layer = patches.layer[source]
    alphas = np.array([max(each.roughness ** 2, 1e-4) for each in patches.layers])[layer]
    etas = np.array([max(each.eta, 1.0 + 1e-6) for each in patches.layers])[layer]
    normal = patches.normals[source]
    tangent, bitangent = tangent_frames(normal)
    to_light = towards[row, light]
    view = np.stack([np.einsum("kd,kd->k", to_light, axis) for axis in (tangent, bitangent, normal)], axis=1)
    u = rng.random((len(row), 2))
    half = layers.visible_normals(view, alphas, u[:, 0], u[:, 1])
    cosine = np.einsum("kd,kd->k", half, view)
    out = 2.0 * cosine[:, None] * half - view
    up = out[:, 2] > 1e-6
    # Each ray's share of its patch's reflection: F · G2 / G1, the weight of a visible-normal
    # sample, normalised over the patch's rays, so they carry exactly what was taken.
    lam_v = layers.smith_lambda(np.maximum(view[:, 2], 1e-6), alphas)
    lam_l = layers.smith_lambda(np.maximum(out[:, 2], 1e-6), alphas)
    weight = np.where(up, layers.fresnel(cosine, etas) * (1.0 + lam_v) / (1.0 + lam_v + lam_l), 0.0)
    energy = energy * weight[:, None]
    total = np.zeros((g, 3))
    np.add.at(total, row, energy)
    energy = energy * (per_light.sum(axis=1) / np.maximum(total, 1e-300))[row]
    directions = out[:, :1] * tangent + out[:, 1:2] * bitangent + out[:, 2:] * normal
    points = patches.sample_points(source, stratified_square(g, per_axis, rng).reshape(-1, 2))
    origins = points + geometry.lift(source)[:, None] * normal
    return light[up], energy[up], origins[up], directions[up], source[up]
