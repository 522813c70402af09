"""Direct light on patches from lamps, area emitters and the sky, in Cycles' units."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from .formfactors import point_to_polygons
from .geometry import PatchGeometry
from .polygons import triangulate
from .sampling import job_rng, shuffled_strata, stratified_square, tangent_frames
from .scene import AreaEmitters, CheckedScene, Lamps


def lamp_irradiance(lamps: Lamps, points: np.ndarray, normals: np.ndarray,
                    geometry: PatchGeometry | None = None, lift: np.ndarray | None = None,
                    rng: np.random.Generator | None = None, shadow_rays: int = 4,
                    skip: np.ndarray | None = None) -> np.ndarray:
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
    skip : (k, l) bool, lamps left out at points (their light there is carried by ``lamp_flux``)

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
            size = lamps.radius[index]
            disk = bool(size > 0 and lamps.soft_falloff[index] and rng is not None and geometry is not None)
            if disk:
                # Soft falloff: Cycles' disk facing the point; _soft_visibility takes the
                # receiver's cosine at each of its samples, so a face the disk straddles
                # the horizon of is lit by the part above it (a lamp's stem under its bulb).
                cosine = np.where(cosine > -size / np.hypot(distance, size), 1.0, 0.0)
            elif size > 0:
                cosine = sphere_cosine(cosine, size / np.maximum(distance, 1e-300))
            value = np.maximum(cosine, 0.0) / (4 * np.pi * np.maximum(distance, 1e-300) ** 2)
            if lamps.soft_falloff[index] and size > 0:
                value *= distance ** 2 / (distance ** 2 + size ** 2)
            if kind == "spot":
                value *= spot_falloff(-towards @ lamps.direction[index],
                                      lamps.spot_size[index], lamps.spot_blend[index])
        if skip is not None:
            value = np.where(skip[:, index], 0.0, value)
        lit = np.flatnonzero(value > 0)
        if geometry is not None and len(lit):
            if size > 0 and rng is not None:
                value[lit] *= _soft_visibility(geometry, origins[lit], normals[lit], towards[lit],
                                               None if kind == "sun" else lamps.position[index], size,
                                               rng, shadow_rays, disk=kind != "sun" and disk)
            elif kind == "sun":
                value[lit] *= ~geometry.tracer.occluded_towards(origins[lit], towards[lit])
            else:
                target = np.broadcast_to(lamps.position[index], (len(lit), 3))
                value[lit] *= ~geometry.tracer.occluded(origins[lit], target)
        total += value[:, None] * lamps.power[index]
    return total


def sphere_cosine(cosine: np.ndarray, sine: np.ndarray) -> np.ndarray:
    """The cosine factor of a sphere lamp's irradiance, (k,): E = P/(4πd²) × this.

    A sphere of angular radius σ (sin σ = radius / distance) fully above a receiver's
    horizon lights it as a point at its centre does, by cos θ; one that straddles the
    horizon lights it by the part still above, the exact integral of the cosine over the
    visible part of its disc (which Cycles' sphere lights give and the centre's cosine,
    0 at a lamp's stem just under its bulb, misses); one below, not at all."""
    sine2 = np.minimum(np.asarray(sine, float) ** 2, 1.0)
    cosine = np.clip(cosine, -1.0, 1.0)
    straddles = cosine ** 2 <= sine2
    result = np.maximum(cosine, 0.0)
    if straddles.any():
        c, s2 = cosine[straddles], np.broadcast_to(sine2, cosine.shape)[straddles]
        sin_theta = np.sqrt(np.maximum(1.0 - c * c, 1e-300))
        x = np.sqrt(np.maximum(1.0 / s2 - 1.0, 0.0))             # cot σ
        y = np.clip(-x * c / sin_theta, -1.0, 1.0)
        root = sin_theta * np.sqrt(1.0 - y * y)
        clipped = ((c * np.arccos(y) - x * root) * s2 + np.arctan2(root, x)) / (np.pi * s2)
        result[straddles] = np.maximum(clipped, 0.0)
    return result


def _soft_visibility(geometry, origins, normals, towards, position, size, rng, shadow_rays,
                     disk: bool = False) -> np.ndarray:
    """Share of a sized lamp seen from each origin, (k,): rays to stratified points of a
    disk across the line of sight, of radius ``size`` round ``position`` (a point or spot),
    or in directions through a disk of radius ``size`` at unit distance (a sun, position
    None), each weighted by the receiver's cosine to it.

    With ``disk``, the light of that disk itself (a soft-falloff lamp, Cycles' disk facing
    the point) over the centre's cosine-free soft-falloff light: the mean over its samples
    of cos·d/ρ³ (the receiver's cosine at each, the disk's own d/ρ, the inverse square),
    times d² + r², which is 1 for an open face square to it."""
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
    if disk:
        centre = np.sum((position - origins) ** 2, axis=1)[:, None]
        squared = np.sum((targets - origins[:, None]) ** 2, axis=2)
        falloff = np.sqrt(centre) * (centre + size ** 2) / np.maximum(squared, 1e-300) ** 1.5
        return (weight * ~blocked * falloff).mean(axis=1)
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
                   lift: np.ndarray, rng: np.random.Generator, skip: np.ndarray | None = None) -> np.ndarray:
        """Irradiance from lamps, area lights and emissive faces at points, (k, 3); no sky.
        ``skip`` (k, l) leaves lamps out where True (see ``lamp_irradiance``)."""
        total = np.zeros((len(points), 3))
        if len(self.lamps):
            total += lamp_irradiance(self.lamps, points, normals, geometry, lift, rng, self.shadow_rays, skip)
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
            # Intensity P / 4π (W/sr): in the area lights' unit, so that the split between
            # the two is the split of the light (it was 4π heavier).
            value = np.maximum(np.einsum("kd,kd->k", normals, direction), 0.0) / (4 * np.pi * distance ** 2)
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
    A lamp whose light on a patch is smaller than its strata (``footprints``) is left out
    here: ``lamp_flux`` carries it there.
    """
    rows = np.arange(start, stop)
    points = geometry.patches.stratum_points(rows, per_axis)
    r, s, _ = points.shape
    normals = np.repeat(geometry.patches.normals[rows], s, axis=0)
    skip = None
    if len(lights.lamps):
        small = footprints(lights.lamps, geometry.patches, rows, per_axis)
        skip = np.repeat(small, s, axis=0) if small.any() else None
    total = lights.irradiance(geometry, points.reshape(-1, 3), normals, geometry.lift(np.repeat(rows, s)),
                              job_rng(seed, start, stop, 1), skip)
    return total.reshape(r, s, 3).mean(axis=1) + np.pi * np.asarray(lights.sky)[None, :] * escape[:, None]


# Where a point or spot lamp's light on a patch is smaller than this many of the patch's
# sample spacings, sample points would miss it (or catch it by luck): its light there is
# carried by rays from the lamp instead (``lamp_flux``). A spot's footprint is its cone's
# radius at the patch: 10°-35° spots 3 m over a floor with 0.33 m spacings were off by
# 5-44 % in total below 3 spacings, within 3 % above. A point's (or a spot's) light near a
# surface peaks under it with the width of its height: 4 midpoints under a lamp at 1
# spacing are 4 % off, at 1/2 spacing 17 %, at 1/4 spacing 52 %.
FOOTPRINT_SPACINGS = 3.0
HEIGHT_SPACINGS = 1.0
# Rays per lamp and axis of their strata: 256² stratified over the cone's solid angle.
LAMP_RAYS_PER_AXIS = 256


def footprints(lamps: Lamps, patches, rows: np.ndarray, per_axis: int) -> np.ndarray:
    """Where a lamp's light can fall between a patch's per_axis² sample points, (r, l) bool.

    A spot's cone lands on a patch as a disk of radius d·tan(size/2) at distance d; any
    lamp's light on a plane it is close to peaks under it within its height h. Either
    narrower than the patch's sample spacing √A / per_axis (times FOOTPRINT_SPACINGS or
    HEIGHT_SPACINGS) is a footprint the sample points do not resolve. Suns never are.
    """
    small = np.zeros((len(rows), len(lamps)), bool)
    for index in range(len(lamps)):
        small[:, index] = _footprint(lamps, index, patches, rows, per_axis)
    return small


def _footprint(lamps: Lamps, index: int, patches, rows: np.ndarray, per_axis: int) -> np.ndarray:
    """``footprints`` of lamp ``index`` alone, (r,) bool."""
    if lamps.kind[index] == "sun":
        return np.zeros(len(rows), bool)
    centres, normals = patches.centres[rows], patches.normals[rows]
    spacing = np.sqrt(patches.areas[rows]) / per_axis
    reach = np.linalg.norm(patches.corners[rows] - centres[:, None], axis=2).max(axis=1)
    offset = lamps.position[index] - centres
    height = np.einsum("kd,kd->k", offset, normals)
    lateral = np.linalg.norm(offset - height[:, None] * normals, axis=1)
    found = (height < HEIGHT_SPACINGS * spacing) & (lateral < reach + HEIGHT_SPACINGS * spacing)
    half = lamps.spot_size[index] / 2
    if lamps.kind[index] == "spot" and half < np.pi / 2:
        found |= np.linalg.norm(offset, axis=1) * np.tan(half) < FOOTPRINT_SPACINGS * spacing
    return found & (height > 0)


def footprint_lamps(lamps: Lamps, patches, per_axis: int) -> list[int]:
    """The lamps whose light falls between the sample points of some patch."""
    if not len(lamps) or not len(patches):
        return []
    small = footprints(lamps, patches, np.arange(len(patches)), per_axis)
    return np.flatnonzero(small.any(axis=0)).tolist()


def lamp_flux(geometry: PatchGeometry, lamps: Lamps, index: int, per_axis: int = 2,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Job: lamp ``index``'s irradiance on the patches where ``footprints`` finds its light
    smaller than their sample points, as the power its rays bring them over their area.

    LAMP_RAYS_PER_AXIS² rays leave the lamp stratified over the solid angle it lights (its
    cone, or all directions), each carrying I·falloff·dω (I = P/4π, Cycles' spot falloff,
    the soft falloff d²/(d²+r²) at the distance it travels), to the first surface it
    meets: the patch's average irradiance, whatever the patch's size, with its shadows
    (hard: from the lamp's centre). Random numbers depend on the seed and the lamp alone.

    Returns
    -------
    patch : (m,) int64, patches lit this way
    irradiance : (m, 3) float64, W/m²
    """
    patches = geometry.patches
    small = _footprint(lamps, index, patches, np.arange(len(patches)), per_axis)
    if not small.any():
        return np.zeros(0, np.int64), np.zeros((0, 3))
    spot = lamps.kind[index] == "spot"
    cos_edge = np.cos(lamps.spot_size[index] / 2) if spot else -1.0
    uv = stratified_square(1, LAMP_RAYS_PER_AXIS, job_rng(seed, index, 5))[0]
    cosine = 1 - uv[:, 0] * (1 - cos_edge)                   # uniform in solid angle
    sine = np.sqrt(np.maximum(1 - cosine ** 2, 0.0))
    turn = 2 * np.pi * uv[:, 1]
    axis = lamps.direction[index]
    across, up = (frame[0] for frame in tangent_frames(axis[None]))
    directions = (cosine[:, None] * axis + sine[:, None] * np.cos(turn)[:, None] * across
                  + sine[:, None] * np.sin(turn)[:, None] * up)
    # Each ray's share of the lamp's power: its solid angle over 4π, times the falloff.
    weight = np.full(len(cosine), 2 * np.pi * (1 - cos_edge) / len(cosine) / (4 * np.pi))
    if spot:
        weight *= spot_falloff(cosine, lamps.spot_size[index], lamps.spot_blend[index])
    live = np.flatnonzero(weight > 0)
    directions, weight = directions[live], weight[live]
    hits = geometry.tracer.intersect(np.broadcast_to(lamps.position[index], directions.shape), directions)
    if lamps.soft_falloff[index] and lamps.radius[index] > 0:
        squared = np.where(np.isfinite(hits.distance), hits.distance, 0.0) ** 2
        weight = weight * squared / np.maximum(squared + lamps.radius[index] ** 2, 1e-300)
    patch = geometry.hit_patches(directions, hits)
    kept = patch >= 0
    kept[kept] = small[patch[kept]]
    share = np.bincount(patch[kept], weight[kept], minlength=len(patches))
    lit = np.flatnonzero(share > 0)
    return lit, (share[lit] / patches.areas[lit])[:, None] * lamps.power[index]
