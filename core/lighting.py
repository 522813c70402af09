"""Direct light on patches from lamps, area emitters and the sky, in Cycles' units."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from .formfactors import point_to_polygons
from .geometry import PatchGeometry
from .polygons import triangulate
from .sampling import job_rng, shuffled_strata, tangent_frames
from .scene import AreaEmitters, CheckedScene, Lamps


def lamp_irradiance(lamps: Lamps, points: np.ndarray, normals: np.ndarray,
                    geometry: PatchGeometry | None = None, lift: np.ndarray | None = None,
                    rng: np.random.Generator | None = None, shadow_rays: int = 4) -> np.ndarray:
    """Irradiance from point, spot and sun lamps at points, with their shadows.

    A lamp with a size (a point or spot's radius, a sun's angle) casts soft shadows, as in
    Cycles: its visibility is the share of ``shadow_rays`` rays to stratified points of its
    disk (or directions of its cone) that arrive, each weighted by the receiver's cosine
    to it. Without ``rng``, or for a lamp of no size, one ray to its centre: hard shadows.

    Parameters
    ----------
    points, normals : (k, 3) float64 (unit normals)
    geometry : if given, its tracer casts shadow rays
    lift : (k,) how far off the surface shadow rays start (the tracer's epsilon if None)

    Returns
    -------
    (k, 3) float64, W/m² per band
    """
    total = np.zeros((len(points), 3))
    origins = _lifted(points, normals, geometry, lift)
    for index in range(len(lamps)):
        kind = lamps.kind[index]
        if kind == "sun":
            towards = np.broadcast_to(-lamps.direction[index], points.shape)
            value = np.maximum(normals @ -lamps.direction[index], 0.0)
            size = np.tan(0.5 * lamps.angle[index])     # the sun's disk at unit distance
        else:
            offset = lamps.position[index] - points
            distance = np.linalg.norm(offset, axis=1)
            towards = offset / np.maximum(distance, 1e-300)[:, None]
            cosine = np.einsum("kd,kd->k", normals, towards)
            value = np.maximum(cosine, 0.0) / (4 * np.pi * np.maximum(distance, 1e-300) ** 2)
            if lamps.soft_falloff[index] and lamps.radius[index] > 0:
                value *= distance ** 2 / (distance ** 2 + lamps.radius[index] ** 2)
            if kind == "spot":
                value *= spot_falloff(-towards @ lamps.direction[index],
                                      lamps.spot_size[index], lamps.spot_blend[index])
            size = lamps.radius[index]
        lit = np.flatnonzero(value > 0)
        if geometry is not None and len(lit):
            if size > 0 and rng is not None:
                value[lit] *= _soft_visibility(geometry, origins[lit], normals[lit], towards[lit],
                                               None if kind == "sun" else lamps.position[index], size,
                                               rng, shadow_rays)
            elif kind == "sun":
                value[lit] *= ~geometry.tracer.occluded_towards(origins[lit], towards[lit])
            else:
                target = np.broadcast_to(lamps.position[index], (len(lit), 3))
                value[lit] *= ~geometry.tracer.occluded(origins[lit], target)
        total += value[:, None] * lamps.power[index]
    return total


def _soft_visibility(geometry, origins, normals, towards, position, size, rng, shadow_rays) -> np.ndarray:
    """Share of a sized lamp seen from each origin, (k,): rays to stratified points of a
    disk across the line of sight, of radius ``size`` round ``position`` (a point or spot),
    or in directions through a disk of radius ``size`` at unit distance (a sun, position
    None), each weighted by the receiver's cosine to it."""
    k = len(origins)
    per_axis = max(1, int(round(np.sqrt(shadow_rays))))
    uv = shuffled_strata(k, per_axis, rng)                                  # (k, s, 2)
    radius = size * np.sqrt(uv[..., 0])
    turn = 2 * np.pi * uv[..., 1]
    across, up = tangent_frames(towards)
    shift = radius[..., None] * (np.cos(turn)[..., None] * across[:, None] + np.sin(turn)[..., None] * up[:, None])
    sources = np.repeat(origins, uv.shape[1], axis=0)
    if position is None:
        directions = towards[:, None] + shift
        directions /= np.linalg.norm(directions, axis=2, keepdims=True)
        blocked = geometry.tracer.occluded_towards(sources, directions.reshape(-1, 3)).reshape(k, -1)
    else:
        targets = position + shift
        directions = targets - origins[:, None]
        directions /= np.maximum(np.linalg.norm(directions, axis=2, keepdims=True), 1e-300)
        blocked = geometry.tracer.occluded(sources, targets.reshape(-1, 3)).reshape(k, -1)
    weight = np.maximum(np.einsum("ksd,kd->ks", directions, normals), 0.0)
    total = weight.sum(axis=1)
    return np.where(total > 0, (weight * ~blocked).sum(axis=1) / np.maximum(total, 1e-300), 1.0)


def _lifted(points, normals, geometry, lift=None):
    """Shadow-ray origins just off the surface; the light itself is measured on it."""
    if geometry is None:
        return points
    lift = geometry.tracer.epsilon if lift is None else np.asarray(lift)[:, None]
    return points + lift * normals


def spot_falloff(cos_axis: np.ndarray, size: float, blend: float) -> np.ndarray:
    """Cycles' spot cone: smoothstep over the outer blend × (1 − cos(size/2)) of cosine.

    Inside the cone the intensity equals that of a point light of the same power.
    """
    cos_half = np.cos(size / 2)
    width = blend * (1 - cos_half)
    if width <= 0:
        return (cos_axis > cos_half).astype(float)
    t = np.clip((cos_axis - cos_half) / width, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def area_irradiance(emitters: AreaEmitters, points: np.ndarray, normals: np.ndarray,
                    rng: np.random.Generator, geometry: PatchGeometry | None = None,
                    shadow_rays: int = 4, lift: np.ndarray | None = None,
                    target_lift: float = 0.0) -> np.ndarray:
    """Irradiance π·L·F(point → emitter) from one-sided area emitters, times visibility.

    Visibility is the share of ``shadow_rays`` rays to stratified points of the
    emitter that arrive unblocked, each weighted by its point's share of F. Emitters
    that are geometry themselves (emissive faces) pass ``target_lift``: shadow rays end
    that far in front of them, so they do not stop on the emitter's own triangles.
    """
    total = np.zeros((len(points), 3))
    k = len(points)
    per_axis = max(1, int(round(np.sqrt(shadow_rays))))
    for polygon, radiance, spread in zip(emitters.polygons, emitters.radiance, emitters.spreads()):
        area_vector = 0.5 * np.cross(polygon - polygon[0], np.roll(polygon, -1, axis=0) - polygon[0]).sum(0)
        normal = area_vector / np.linalg.norm(area_vector)
        if spread < np.pi - 1e-6:
            total += _narrow_area_irradiance(polygon, normal, np.linalg.norm(area_vector), radiance, spread,
                                             points, normals, rng, geometry, lift)
            continue
        value = point_to_polygons(points, normals, np.broadcast_to(polygon, (k,) + polygon.shape),
                                  np.broadcast_to(normal, (k, 3)))
        # Only points clearly in front of the emitter's plane: one in it (the other side of
        # a two-sided emissive face, a coplanar neighbour) sees it edge-on, where the contour
        # integral would count the whole polygon. "In it" is within half the lift that
        # rays take off surfaces, the engine's precision.
        value[(points - polygon[0]) @ normal <= 0.5 * (0.0 if lift is None else lift)] = 0.0
        seen = np.flatnonzero(value > 0)
        if geometry is not None and len(seen):
            uv = shuffled_strata(len(seen), per_axis, rng).reshape(-1, 2)
            targets = _points_on_polygon(polygon, uv) + target_lift * normal
            origins = _lifted(points, normals, geometry, lift)[seen]
            sources = np.repeat(origins, per_axis * per_axis, axis=0)
            blocked = geometry.tracer.occluded(sources, targets).reshape(len(seen), -1)
            value[seen] *= _weighted_visibility(points[seen], normals[seen], targets.reshape(len(seen), -1, 3),
                                                normal, blocked)
        total += np.pi * value[:, None] * radiance
    return total


def _weighted_visibility(points, normals, targets, emitter_normal, blocked) -> np.ndarray:
    """Share of F(point → emitter) that arrives unblocked, from shadow rays to ``targets``, (k,).

    Each ray counts by what its end point adds to F (cos·cos/d²). An end point behind the
    receiver's plane adds nothing, yet its ray always crosses the receiver: counted evenly,
    such rays darkened every face lit by a light reaching over its plane (a block's front
    under a light tilted over it lost 10 %, the share of the light behind that plane).
    Where no ray's end point adds anything, nothing seen blocks the light.
    """
    offset = targets - points[:, None]
    squared = np.maximum(np.einsum("ksd,ksd->ks", offset, offset), 1e-300)
    weight = (np.maximum(np.einsum("ksd,kd->ks", offset, normals), 0.0)
              * np.maximum(-offset @ emitter_normal, 0.0) / squared ** 2)
    total = weight.sum(axis=1)
    return np.where(total > 0, (weight * ~blocked).sum(axis=1) / np.maximum(total, 1e-300), 1.0)


def spread_factor(cos_emission: np.ndarray, spread: float) -> np.ndarray:
    """Cycles' soft-box weighting of an area light's radiance by emission angle a:
    max(tan h − tan a, 0) / (tan h − h) with h = spread / 2 (3/h³ for tiny h), which
    keeps the light's power while narrowing its beam."""
    half = spread / 2
    angle = np.arccos(np.clip(cos_emission, -1.0, 1.0))
    norm = 3.0 / half ** 3 if half <= 0.05 else 1.0 / (np.tan(half) - half)
    return np.where(angle < half, np.maximum(np.tan(half) - np.tan(np.minimum(angle, half)), 0.0), 0.0) * norm


# Points per emitter that integrate a narrowed area light, per receiving point.
NARROW_SAMPLES = 8


def _narrow_area_irradiance(polygon, normal, area, radiance, spread, points, normals, rng, geometry, lift):
    """Irradiance from an area light with spread < 180°, integrated over stratified emitter points."""
    k = len(points)
    uv = shuffled_strata(k, NARROW_SAMPLES, rng).reshape(-1, 2)
    sources = _points_on_polygon(polygon, uv).reshape(k, -1, 3)
    offset = sources - points[:, None]
    distance = np.linalg.norm(offset, axis=2)
    towards = offset / np.maximum(distance, 1e-300)[..., None]
    cos_receiver = np.maximum(np.einsum("ksd,kd->ks", towards, normals), 0.0)
    cos_emitter = np.maximum(-towards @ normal, 0.0)
    weight = cos_receiver * cos_emitter * spread_factor(cos_emitter, spread) / np.maximum(distance, 1e-300) ** 2
    if geometry is not None:
        lit = weight > 0
        origins = np.broadcast_to(_lifted(points, normals, geometry, lift)[:, None], sources.shape)
        blocked = np.zeros(weight.shape, bool)
        blocked[lit] = geometry.tracer.occluded(origins[lit], sources[lit])
        weight = np.where(blocked, 0.0, weight)
    return area * weight.mean(axis=1)[:, None] * radiance


def _points_on_polygon(polygon: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Area-uniform points on a convex polygon: a fan triangle by area, then a point in it."""
    a, b, c = polygon[0], polygon[1:-1], polygon[2:]
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    cumulative = np.cumsum(areas) / areas.sum()
    u = uv[:, 0]
    fan = np.minimum(np.searchsorted(cumulative, u, side="right"), len(areas) - 1)
    low = np.where(fan > 0, cumulative[np.maximum(fan - 1, 0)], 0.0)
    s = np.clip((u - low) / (cumulative[fan] - low), 0.0, 1.0)[:, None]  # reuse u within the fan
    root, t = np.sqrt(s), uv[:, 1:2]
    return (1 - root) * a + root * (1 - t) * b[fan] + root * t * c[fan]


# Emissive faces lit by the contour integral and shadow rays, up to this many triangles;
# a scene with more (an emissive mesh) carries their light through the form factors.
EXACT_EMITTER_TRIANGLES = 64


def face_emitters(checked: CheckedScene) -> AreaEmitters | None:
    """The scene's emissive faces as one-sided triangle emitters (both sides of a two-sided
    face, as Cycles' emission is two-sided), or None when there are too many to integrate."""
    scene = checked.scene
    emissive = checked.usable & (scene.emission.max(axis=1) > 0)
    if not emissive.any():
        return AreaEmitters.none()
    normals = np.where(emissive[:, None], checked.normals, 0.0)
    corners, face = triangulate(scene.vertices, scene.face_starts, scene.corner_vertices, normals)
    triangles = scene.vertices[scene.corner_vertices[corners]]
    back = scene.two_sided[face]
    triangles = np.concatenate([triangles, triangles[back][:, ::-1]])
    face = np.concatenate([face, face[back]])
    if len(triangles) > EXACT_EMITTER_TRIANGLES:
        return None
    return AreaEmitters(triangles, scene.emission[face], np.full(len(face), np.pi))


@dataclass(frozen=True)
class DirectLights:
    """Everything that lights a point directly: lamps, area lights, emissive faces, sky.

    Attributes
    ----------
    lamps, area : the scene's lamps and area lights
    faces : emissive faces integrated exactly (empty when they are left to the form factors)
    sky : (3,) float64, sky radiance
    shadow_rays : rays from each point to each area light and emissive face (a square);
        more where a penumbra is shown than on patches
    """

    lamps: Lamps
    area: AreaEmitters
    faces: AreaEmitters
    sky: np.ndarray
    shadow_rays: int = 4

    def fingerprint(self) -> str:
        """A digest of everything these lights are: equal digests give equal light."""
        digest = hashlib.sha256(str(self.shadow_rays).encode())
        for value in (*vars(self.lamps).values(), *vars(self.area).values(), *vars(self.faces).values(), self.sky):
            array = np.asarray(value if value is not None else [])
            digest.update(repr((array.dtype.str, array.shape)).encode())
            digest.update(array.astype(str).tobytes() if array.dtype == object else np.ascontiguousarray(array).tobytes())
        return digest.hexdigest()

    def irradiance(self, geometry: PatchGeometry, points: np.ndarray, normals: np.ndarray,
                   lift: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Irradiance from lamps, area lights and emissive faces at points, (k, 3); no sky."""
        total = np.zeros((len(points), 3))
        if len(self.lamps):
            total += lamp_irradiance(self.lamps, points, normals, geometry, lift, rng, self.shadow_rays)
        if len(self.area):
            total += area_irradiance(self.area, points, normals, rng, geometry, self.shadow_rays, lift)
        if len(self.faces):
            total += area_irradiance(self.faces, points, normals, rng, geometry, self.shadow_rays, lift,
                                     target_lift=geometry.tracer.epsilon)
        return total


def arrivals(lights: DirectLights, points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the direct light at points comes from, roughly: each lamp's, area light's and
    emitter's unshadowed irradiance there (its brightest band), (k, l), and the unit
    direction towards it, (k, l, 3) (an emitter's centre). No ray is cast."""
    weights, towards = [], []
    lamps = lights.lamps
    for index in range(len(lamps)):
        if lamps.kind[index] == "sun":
            direction = np.broadcast_to(-lamps.direction[index], points.shape)
            value = np.maximum(normals @ -lamps.direction[index], 0.0)
        else:
            offset = lamps.position[index] - points
            distance = np.maximum(np.linalg.norm(offset, axis=1), 1e-300)
            direction = offset / distance[:, None]
            value = np.maximum(np.einsum("kd,kd->k", normals, direction), 0.0) / distance ** 2
        weights.append(value * lamps.power[index].max())
        towards.append(direction)
    for emitters in (lights.area, lights.faces):
        for polygon, radiance in zip(emitters.polygons, emitters.radiance):
            area_vector = 0.5 * np.cross(polygon - polygon[0], np.roll(polygon, -1, axis=0) - polygon[0]).sum(0)
            offset = polygon.mean(axis=0) - points
            distance = np.maximum(np.linalg.norm(offset, axis=1), 1e-300)
            direction = offset / distance[:, None]
            facing = np.maximum(-(offset @ area_vector) / distance, 0.0)       # its area seen from the point
            cosine = np.einsum("kd,kd->k", normals, direction)
            weights.append(np.maximum(cosine, 0.0) * facing / distance ** 2 * radiance.max())
            towards.append(direction)
    if not weights:
        return np.zeros((len(points), 0)), np.zeros((len(points), 0, 3))
    return np.stack(weights, axis=1), np.stack(towards, axis=1)


def incidence(lights: DirectLights, points: np.ndarray, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the direct light at points comes from, roughly: each light's unshadowed
    irradiance there (its brightest band) and the cosine it arrives at, (k, l) each; the
    sky is the last column with cosine NaN (light from everywhere). For layers, whose
    reflection grows towards grazing light (core/layers.py); no ray is cast."""
    weights, towards = arrivals(lights, points, normals)
    cosines = np.einsum("kld,kd->kl", towards, normals)
    sky = np.full((len(points), 1), np.pi * float(np.max(lights.sky)))
    return (np.concatenate([weights, sky], axis=1),
            np.clip(np.concatenate([cosines, np.full((len(points), 1), np.nan)], axis=1), 0.0, 1.0))


def direct_irradiance(geometry: PatchGeometry, lights: DirectLights, escape: np.ndarray,
                      start: int, stop: int, per_axis: int = 2, seed: int = 0) -> np.ndarray:
    """Job: irradiance H of patches ``start:stop`` from everything but other patches' light, (r, 3).

    Lights are averaged over midpoints of per_axis² strata of each patch; the sky adds
    π·L_sky times the share of the patch's hemisphere that escapes (``escape`` (r,)).
    """
    rows = np.arange(start, stop)
    points = geometry.patches.stratum_points(rows, per_axis)
    r, s, _ = points.shape
    normals = np.repeat(geometry.patches.normals[rows], s, axis=0)
    total = lights.irradiance(geometry, points.reshape(-1, 3), normals, geometry.lift(np.repeat(rows, s)),
                              job_rng(seed, start, stop, 1))
    return total.reshape(r, s, 3).mean(axis=1) + np.pi * np.asarray(lights.sky)[None, :] * escape[:, None]
