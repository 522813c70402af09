"""The scene as the engine sees it: polygons, materials, lamps, area emitters and sky."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import SceneError, name_list
from .polygons import convex_faces, newell_normals, tangled_faces, tangled_normals, triangle_vectors, triangulate

LAMP_KINDS = ("point", "spot", "sun")


@dataclass(frozen=True)
class Lamps:
    """Punctual lights in Cycles' units.

    Attributes
    ----------
    kind : (l,) str, one of ``LAMP_KINDS``
    position : (l, 3) float64, metres (ignored for suns)
    direction : (l, 3) float64, unit, the way the light points (spot axis, sun rays)
    power : (l, 3) float64
        Colour × power: watts for point and spot (intensity P / 4π W/sr, the same
        for a spot as for a point of equal power), irradiance W/m² for a sun.
    spot_size : (l,) float64, full cone angle in radians (spots only)
    spot_blend : (l,) float64, 0..1 softness of the cone edge (spots only)
    radius : (l,) float64, metres; with soft falloff (Cycles' default) irradiance is
        scaled by d² / (d² + r²), without it a sphere light equals a point light
    soft_falloff : (l,) bool
    angle : (l,) float64, radians, the angular diameter of a sun (soft shadows; 0: hard)
    """

    kind: np.ndarray
    position: np.ndarray
    direction: np.ndarray
    power: np.ndarray
    spot_size: np.ndarray
    spot_blend: np.ndarray
    radius: np.ndarray
    soft_falloff: np.ndarray
    angle: np.ndarray

    @classmethod
    def none(cls) -> Lamps:
        return cls.make([])

    @classmethod
    def make(cls, lamps: list[dict]) -> Lamps:
        """Lamps from dicts: kind, position, direction, power, spot_size, spot_blend, radius,
        soft_falloff, angle (missing keys take Cycles' defaults, but radius and angle 0)."""
        kind = np.array([lamp["kind"] for lamp in lamps], dtype=object)
        for name in kind:
            if name not in LAMP_KINDS:
                raise SceneError(f"unknown lamp kind {name!r}: use one of {', '.join(LAMP_KINDS)}")

        def column(key, default, width):
            values = [np.broadcast_to(np.asarray(lamp.get(key, default), float), width)
                      for lamp in lamps]
            return np.array(values, float).reshape((len(lamps),) + width)

        direction = column("direction", (0.0, 0.0, -1.0), (3,))
        length = np.linalg.norm(direction, axis=1, keepdims=True)
        if (length == 0).any():
            raise SceneError("a lamp has a zero direction vector: give it an orientation")
        return cls(kind, column("position", 0.0, (3,)), direction / np.where(length > 0, length, 1),
                   column("power", 0.0, (3,)), column("spot_size", np.pi / 4, ()),
                   column("spot_blend", 0.15, ()), column("radius", 0.0, ()),
                   np.array([bool(lamp.get("soft_falloff", True)) for lamp in lamps], bool),
                   column("angle", 0.0, ()))

    def __len__(self) -> int:
        return len(self.kind)


@dataclass(frozen=True)
class AreaEmitters:
    """One-sided planar emitters (Cycles' area lights): they light, but neither reflect nor block.

    Attributes
    ----------
    polygons : (a, k, 3) float64, corners in order; the right-hand normal is the lit side
    radiance : (a, 3) float64, W/(sr·m²) leaving the lit side (Cycles: P / (π·A) × colour)
    spread : (a,) float64, radians; below π Cycles narrows the beam like a soft box
        (see ``lighting.spread_factor``), keeping the power
    """

    polygons: np.ndarray
    radiance: np.ndarray
    spread: np.ndarray | None = None

    @classmethod
    def none(cls) -> AreaEmitters:
        return cls(np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0))

    def spreads(self) -> np.ndarray:
        return np.full(len(self.polygons), np.pi) if self.spread is None else np.asarray(self.spread, float)

    def __len__(self) -> int:
        return len(self.polygons)


@dataclass(frozen=True)
class Scene:
    """Polygons with per-face materials, plus the lights that are not geometry.

    Attributes
    ----------
    vertices : (v, 3) float64, world metres
    face_starts : (f + 1,) int64, face ``k`` owns corners ``face_starts[k]:face_starts[k+1]``
    corner_vertices : (c,) int64, vertex index of each corner
    rho : (f, 3) float64, diffuse reflectance per band, 0..1
    emission : (f, 3) float64, emitted radiance W/(sr·m²) of each face's sides
    surface : (f,) int64, faces of one smooth surface share corners when shading
    two_sided : (f,) bool, whether the back of a face is a surface too
    lamps, area_emitters : lights that are not part of the radiosity geometry
    sky : (3,) float64, uniform radiance reached by rays that escape
    object_id : (f,) int64, which object each face belongs to (for reports)
    uv : (c, 2) float64, texture coordinates of each corner (needed with textures)
    face_texture : (f,) int64, index into ``textures`` of a face's albedo, -1 for none
    textures : tuple of (h, w, 3) images, row 0 at the top, repeating: float32 linear, or
        uint8 sRGB-encoded (decoded after interpolation, as Cycles does);
        a textured face's reflectance is the texture's mean over each patch
    texture_sampling : (interpolation, extension) of each texture as its Image Texture
        node has them (core/textures.py); empty: Linear, Repeat for all
    face_layer : (f,) int64, index into ``layers`` of what a face's material lays over its
        base colour (Principled's specular layer, metal, coat; core/layers.py), -1 for a
        plain diffuse face; ``rho`` is then the base colour under the layers
    layers : tuple of core.layers.Layer
    corner_colour : (c, 3) float64 linear, a base colour per corner (a Color Attribute),
        used on the faces where ``face_painted`` is set instead of ``rho``
    face_painted : (f,) bool
    object_names : the name of each object ``object_id`` counts, for messages (empty:
        messages count objects instead of naming them)
    """

    vertices: np.ndarray
    face_starts: np.ndarray
    corner_vertices: np.ndarray
    rho: np.ndarray
    emission: np.ndarray
    surface: np.ndarray
    two_sided: np.ndarray
    lamps: Lamps = field(default_factory=Lamps.none)
    area_emitters: AreaEmitters = field(default_factory=AreaEmitters.none)
    sky: np.ndarray = field(default_factory=lambda: np.zeros(3))
    object_id: np.ndarray | None = None
    uv: np.ndarray | None = None
    face_texture: np.ndarray | None = None
    textures: tuple = ()
    texture_sampling: tuple = ()
    face_layer: np.ndarray | None = None
    layers: tuple = ()
    corner_colour: np.ndarray | None = None
    face_painted: np.ndarray | None = None
    object_names: tuple = ()

    @property
    def face_count(self) -> int:
        return len(self.face_starts) - 1

    @classmethod
    def from_polygons(cls, polygons: list, rho, emission=None, surface=None, two_sided=True,
                      **lights) -> Scene:
        """A scene from a list of polygons given as (k, 3) corner arrays (no shared vertices)."""
        sizes = [len(p) for p in polygons]
        vertices = np.concatenate([np.asarray(p, float).reshape(-1, 3) for p in polygons])
        starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        f = len(polygons)
        rho = np.broadcast_to(np.asarray(rho, float), (f, 3)).copy()
        emission = np.zeros((f, 3)) if emission is None else \
            np.broadcast_to(np.asarray(emission, float), (f, 3)).copy()
        surface = np.arange(f) if surface is None else np.asarray(surface, np.int64)
        two_sided = np.broadcast_to(np.asarray(two_sided, bool), (f,)).copy()
        return cls(vertices, starts, np.arange(len(vertices), dtype=np.int64), rho, emission,
                   surface, two_sided, **lights)


@dataclass(frozen=True)
class CheckedScene:
    """A validated scene and what validation found.

    Attributes
    ----------
    scene : Scene
    usable : (f,) bool, faces with a non-zero area (the others are skipped)
    normals : (f, 3) float64, unit normals (zero rows where not usable)
    areas : (f,) float64
    skipped_faces : int
    """

    scene: Scene
    usable: np.ndarray
    normals: np.ndarray
    areas: np.ndarray

    @property
    def skipped_faces(self) -> int:
        return int((~self.usable).sum())

    def skipped_warning(self) -> str | None:
        """One line for the user about the faces skipped, naming their objects, or None."""
        count = self.skipped_faces
        if count == 0:
            return None
        faces = f"{count} face of zero area was" if count == 1 else f"{count} faces of zero area were"
        fix = "their corners lie on a line or a point; Mesh > Clean Up > Degenerate Dissolve removes them"
        owner = self.scene.object_id
        if owner is None:
            return f"{faces} skipped: {fix}"
        ids = np.unique(owner[~self.usable])
        names = self.scene.object_names
        if len(names) <= ids.max():                # no names to give: how many objects
            return f"{faces} skipped (in {len(ids)} object{'s' if len(ids) > 1 else ''}): {fix}"
        return f"{faces} skipped ({name_list(names[i] for i in ids)}): {fix}"


def check(scene: Scene) -> CheckedScene:
    """Validate a scene at the engine's entry point; raise SceneError saying how to fix it."""
    v = np.asarray(scene.vertices)
    if v.ndim != 2 or v.shape[1] != 3:
        raise SceneError(f"vertices must be (n, 3), got {v.shape}")
    f = scene.face_count
    starts, corners = scene.face_starts, scene.corner_vertices
    if starts[0] != 0 or starts[-1] != len(corners) or (np.diff(starts) < 0).any():
        raise SceneError("face_starts must rise from 0 to the number of corners")
    if len(corners) and (corners.min() < 0 or corners.max() >= len(v)):
        raise SceneError(f"corner vertex indices must lie in 0..{len(v) - 1}")
    for name, array, shape in (("rho", scene.rho, (f, 3)), ("emission", scene.emission, (f, 3)),
                               ("surface", scene.surface, (f,)), ("two_sided", scene.two_sided, (f,))):
        if np.shape(array) != shape:
            raise SceneError(f"{name} must be {shape}, got {np.shape(array)}")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        first, last = np.flatnonzero(bad)[[0, -1]]
        raise SceneError(f"vertices {first}..{last} have NaN or infinite coordinates "
                         f"({bad.sum()} in all): fix or delete them before baking")
    _check_range("reflectance (rho)", scene.rho, 0.0, 1.0,
                 "keep base colours between 0 and 1")
    _check_range("emission", scene.emission, 0.0, np.finfo(float).max,
                 "emission must be finite and not negative")
    _check_range("sky radiance", np.asarray(scene.sky).reshape(1, 3), 0.0, np.finfo(float).max,
                 "set a finite, non-negative world colour", items="sky")
    if scene.face_texture is not None:
        _check_textures(scene, f, len(corners))
    if scene.face_layer is not None and (np.shape(scene.face_layer) != (f,)
                                         or scene.face_layer.max(initial=-1) >= len(scene.layers)
                                         or scene.face_layer.min(initial=0) < -1):
        raise SceneError(f"face_layer must be ({f},) and index the {len(scene.layers)} layers or be -1")
    if scene.face_painted is not None:
        if np.shape(scene.face_painted) != (f,) or np.shape(scene.corner_colour) != (len(corners), 3):
            raise SceneError(f"painted faces need face_painted ({f},) and corner_colour ({len(corners)}, 3)")
        _check_range("painted colour", scene.corner_colour, 0.0, 1.0, "keep colour attributes between 0 and 1",
                     items="corners")
    lamps = scene.lamps
    if len(lamps) and not (np.isfinite(lamps.position).all() and np.isfinite(lamps.power).all()
                           and (lamps.power >= 0).all()):
        raise SceneError("a lamp has a non-finite position or a negative power: fix the light")
    normals, areas = _face_normals(v, starts, corners)
    extent = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    usable = (areas > 1e-12 * max(extent, 1e-9) ** 2) & (np.diff(starts) >= 3)
    normals[~usable] = 0.0
    lit = (scene.emission[usable].max(initial=0.0) > 0 or len(lamps) and lamps.power.max() > 0
           or len(scene.area_emitters) and scene.area_emitters.radiance.max() > 0
           or np.max(scene.sky) > 0)
    if not usable.any():
        raise SceneError(f"all {f} faces have zero area: there is nothing to bake")
    if not lit:
        raise SceneError("nothing lights the scene: give a material emission, "
                         "add a light, or set a world colour")
    return CheckedScene(scene, usable, normals, np.where(usable, areas, 0.0))


def _face_normals(v: np.ndarray, starts: np.ndarray, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (f, 3) and areas (f,) of faces as Blender renders them.

    Newell's normal and area, but a tangled face (a bow-tie quad, whose Newell area is 0
    when its halves are equal; see ``polygons.tangled_faces``) faces its largest triangle,
    and a face cut into triangles one by one (tangled or concave) has their summed area,
    which a self-intersecting outline's exceeds its Newell area by its crossed part.
    """
    area_vectors = newell_normals(v, starts, corners)
    areas = np.linalg.norm(area_vectors, axis=1)
    normals = area_vectors / np.where(areas > 0, areas, 1)[:, None]
    tangled = np.flatnonzero(tangled_faces(v, starts, corners))
    normals[tangled] = tangled_normals(v, starts, corners, tangled)
    clipped = (np.diff(starts) >= 4) & ~convex_faces(v, starts, corners, normals) & (areas > 0)
    clipped[tangled] = True
    if clipped.any():
        triangles, face = triangulate(v, starts, corners, np.where(clipped[:, None], normals, 0.0))
        pieces = np.linalg.norm(triangle_vectors(v, corners, triangles), axis=1)
        areas[clipped] = np.bincount(face, pieces, minlength=len(areas))[clipped]
    return normals, areas


def _check_range(name: str, values: np.ndarray, low: float, high: float, fix: str,
                 items: str = "faces") -> None:
    values = np.asarray(values, float)
    bad = ~(np.isfinite(values) & (values >= low) & (values <= high)).all(axis=1)
    if bad.any():
        index = np.flatnonzero(bad)
        where = items if items == "sky" else f"{items} {index[0]}..{index[-1]} ({len(index)} {items})"
        bounds = f"[{low:g}, {high:g}]" if high < np.finfo(float).max else f">= {low:g}"
        raise SceneError(f"{name} not finite and {bounds} on {where}, "
                         f"e.g. {values[index[0]].tolist()}: {fix}")


def _check_textures(scene: Scene, face_count: int, corner_count: int) -> None:
    if np.shape(scene.face_texture) != (face_count,):
        raise SceneError(f"face_texture must be ({face_count},), got {np.shape(scene.face_texture)}")
    if scene.uv is None or np.shape(scene.uv) != (corner_count, 2):
        raise SceneError(f"textured faces need uv of shape ({corner_count}, 2), "
                         f"got {None if scene.uv is None else np.shape(scene.uv)}")
    if scene.face_texture.max(initial=-1) >= len(scene.textures) or scene.face_texture.min(initial=0) < -1:
        raise SceneError(f"face_texture must index the {len(scene.textures)} textures or be -1")
    for index, texture in enumerate(scene.textures):
        if np.ndim(texture) != 3 or np.shape(texture)[2] != 3 or not np.isfinite(texture).all():
            raise SceneError(f"texture {index} must be a finite (h, w, 3) image, got {np.shape(texture)}")
