"""Subdivision of scene faces into radiosity patches, and the maps back to faces and corners."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Callable

import numpy as np

from .contacts import split_at_contacts
from .errors import SceneError
from .polygons import triangulate
from .rows import unique_rows
from . import textures
from .sampling import stratum_centres
from .scene import CheckedScene, Scene

# A back patch lists its corners in reverse, so its normal flips; slot k of the front
# patch is slot BACK_SLOT[k] of its back twin (triangles repeat their last corner).
BACK_ORDER_QUAD = np.array([0, 3, 2, 1])
BACK_ORDER_TRIANGLE = np.array([0, 2, 1, 1])


@dataclass(frozen=True)
class Patches:
    """Structure of arrays over patches; a triangle patch repeats its last corner.

    Attributes
    ----------
    corners : (p, 4, 3) float64, corner positions in order (right-hand normal)
    is_triangle : (p,) bool
    centres, normals : (p, 3) float64 (unit normals)
    areas : (p,) float64
    face : (p,) int64, the scene face a patch subdivides
    side : (p,) int8, +1 for the front of the face, -1 for its back
    twin : (p,) int64, the patch on the other side of the same piece of face, or -1
    rho : (p, 3) float64, reflectance in the radiosity system: all the light the surface
        sends on, its diffuse part and what its layers reflect (core/layers.py)
    base : (p, 3) float64, the face's base colour (a texture's mean over the patch)
    emission : (p, 3) float64, copied from the face
    nodes : (p, 4) int64, shading node of each corner (shared within a surface and side)
    node_positions : (q, 3) float64
    corner_nodes : (c,) int64, the front-side node at each scene corner
    back_corner_nodes : (c,) int64, the back-side node at each scene corner, -1 where its
        face has no back (one-sided, or skipped)
    uv : (p, 4, 2) float64, texture coordinates of the corners (zero without UVs)
    texture : (p,) int64, the face's albedo texture, -1 for none (rho is then its mean)
    textures : the scene's textures, (h, w, 3) float32 linear or uint8 sRGB each (see Scene)
    covered : (p,) bool, pieces under something resting on or hanging just off their face
        (core/contacts.py); they share no shading node with the open pieces beside them
    layer : (p,) int64, the face's layer, -1 for plain diffuse; layers : the scene's
    painted : (p,) bool, the base colour is a Color Attribute, interpolated from
    colours : (p, 4, 3) float64, its value at the corners (zero where not painted)
    """

    corners: np.ndarray
    is_triangle: np.ndarray
    centres: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    face: np.ndarray
    side: np.ndarray
    twin: np.ndarray
    rho: np.ndarray
    emission: np.ndarray
    nodes: np.ndarray
    node_positions: np.ndarray
    corner_nodes: np.ndarray
    uv: np.ndarray
    texture: np.ndarray
    textures: tuple
    covered: np.ndarray
    base: np.ndarray
    layer: np.ndarray
    layers: tuple
    painted: np.ndarray
    colours: np.ndarray
    texture_sampling: tuple = ()
    back_corner_nodes: np.ndarray | None = None

    def sampling(self, index: int) -> tuple:
        """(interpolation, extension) of texture ``index``."""
        return textures.sampling_of(self.texture_sampling, index)

    def __len__(self) -> int:
        return len(self.areas)

    def front_triangles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Triangles of the front patches, for the ray tracer.

        Returns
        -------
        triangles : (t, 3, 3) float64
        patch : (t,) int64, the front patch a triangle belongs to
        slots : (t, 3) int64, which of the patch's corner slots the triangle's vertices are
        """
        front = np.flatnonzero(self.side > 0)
        quads = front[~self.is_triangle[front]]
        slots = np.concatenate([np.tile([0, 1, 2], (len(front), 1)),
                                np.tile([0, 2, 3], (len(quads), 1))])
        patch = np.concatenate([front, quads])
        triangles = self.corners[patch[:, None], slots]
        return triangles, patch, slots

    def sample_points(self, patch: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Area-uniform points on patches from points of the unit square.

        Parameters
        ----------
        patch : (k,) int64
        uv : (k, 2) float64 in [0, 1)

        Returns
        -------
        (k, 3) float64
        """
        return _map_square(self.corners[patch], self.is_triangle[patch], uv)

    def points_on(self, rows: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Area-uniform points on each patch of rows from its own points of the unit square.

        The same map as :meth:`sample_points`, broadcast over each patch's points rather
        than gathering its corners once per point (the hot path of ray generation).

        Parameters
        ----------
        rows : (r,) int64
        uv : (r, m, 2) float64 in [0, 1)

        Returns
        -------
        (r, m, 3) float64
        """
        c = self.corners[rows][:, None]                           # (r, 1, 4, 3)
        s, t = uv[..., 0:1], uv[..., 1:2]
        out = np.empty(uv.shape[:-1] + (3,))
        triangle = self.is_triangle[rows]
        quad = ~triangle
        if quad.any():
            q, sq, tq = c[quad], s[quad], t[quad]
            out[quad] = (q[:, :, 0] + sq * (q[:, :, 1] - q[:, :, 0]) + tq * (q[:, :, 3] - q[:, :, 0])
                         + sq * tq * (q[:, :, 0] - q[:, :, 1] + q[:, :, 2] - q[:, :, 3]))
        if triangle.any():
            q, root, tq = c[triangle], np.sqrt(s[triangle]), t[triangle]
            out[triangle] = q[:, :, 0] + root * (q[:, :, 1] - q[:, :, 0]) + root * tq * (q[:, :, 2] - q[:, :, 1])
        return out

    def albedo(self, patch: np.ndarray, slots: np.ndarray, weights: np.ndarray,
               mu: np.ndarray | None = None) -> np.ndarray:
        """The diffuse albedo shown at points given by barycentric weights of three corner
        slots, seen at cosine ``mu`` to the normal (None: along it), (k, 3).

        Textured patches read their texture there, the others have one colour; layers
        take what they reflect off it (Cycles' diffuse colour).
        """
        result = self.base[patch].copy()
        for index, texture in enumerate(self.textures):
            chosen = np.flatnonzero(self.texture[patch] == index)
            if len(chosen):
                uv = np.einsum("kc,kcd->kd", weights[chosen],
                               self.uv[patch[chosen, None], slots[chosen]])
                result[chosen] = textures.lookup(texture, uv, self.sampling(index))
        chosen = np.flatnonzero(self.painted[patch])
        if len(chosen):
            result[chosen] = np.einsum("kc,kcd->kd", weights[chosen], self.colours[patch[chosen, None], slots[chosen]])
        return result * self._shown_share(patch, np.ones(len(patch)) if mu is None else mu)[:, None]

    def shown(self) -> np.ndarray:
        """Each patch's diffuse albedo seen along its normal, (p, 3): what a baked corner shows."""
        return self.base * self._shown_share(np.arange(len(self)), np.ones(len(self)))[:, None]

    def _shown_share(self, patch: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """The share of the base colour the patches' layers let show at cosines mu, (k,)."""
        share = np.ones(len(patch))
        for index, layer in enumerate(self.layers):
            chosen = np.flatnonzero(self.layer[patch] == index)
            share[chosen] = layer.shown(mu[chosen])
        return share


    def stratum_points(self, rows: np.ndarray, per_axis: int) -> np.ndarray:
        """Centres of per_axis × per_axis strata of each patch in rows, (r, per_axis², 3)."""
        centres = stratum_centres(per_axis)
        points = self.sample_points(np.repeat(rows, len(centres)), np.tile(centres, (len(rows), 1)))
        return points.reshape(len(rows), len(centres), 3)


def _map_square(c: np.ndarray, is_triangle: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Points of (k, 4, d) corner sets from unit-square points: bilinear on quads,
    area-uniform on triangles."""
    s, t = uv[:, 0:1], uv[:, 1:2]
    quad = (1 - s) * (1 - t) * c[:, 0] + s * (1 - t) * c[:, 1] + s * t * c[:, 2] + (1 - s) * t * c[:, 3]
    root = np.sqrt(s)  # square → triangle with uniform density
    tri = (1 - root) * c[:, 0] + root * (1 - t) * c[:, 1] + root * t * c[:, 2]
    return np.where(is_triangle[:, None], tri, quad)


def subdivide(checked: CheckedScene, patch_size: float, budget: int | None = None,
              progress: Callable[[str, int, int], None] | None = None, split_over: float = 0.0) -> Patches:
    """Cut every usable face into patches whose edges are at most about ``patch_size``
    (and a side longer than ``split_over`` × patch_size into two at least, see ``pieces``).

    Convex quads become grids of quads, everything else triangles split k×k; patches are
    then cut along the outlines of faces resting on or hanging just off them
    (core/contacts.py); two-sided faces get a back twin for every patch.

    Patches that could not fit in ``budget`` bytes (None: the memory free now) are counted
    first and refused (:func:`check_count`), before any array of them is made.

    ``progress`` hears progress("patches", done, total) between the steps and during the
    contact cutting; what it raises (a cancelled bake) stops the subdivision there.
    """
    def step() -> None:
        if progress is not None:
            progress("patches", 0, 1)

    if not np.isfinite(patch_size) or patch_size <= 0:
        raise SceneError(f"patch size must be a positive length in metres, got {patch_size}")
    scene = checked.scene
    v, starts, corners = scene.vertices, scene.face_starts, scene.corner_vertices
    sizes = np.diff(starts)
    usable = checked.usable
    quad_faces = np.flatnonzero(usable & (sizes == 4) & _convex_quads(checked))
    other = usable.copy()
    other[quad_faces] = False
    pieces, piece_face, piece_tri = [], [], []
    # Texture coordinates ride along as two more coordinates of every corner.
    uv = np.zeros((len(corners), 2)) if scene.uv is None else np.asarray(scene.uv, float)
    colour = np.zeros((len(corners), 3)) if scene.corner_colour is None else np.asarray(scene.corner_colour, float)
    points = np.concatenate([v[corners], uv, colour], axis=1)   # (c, 8) per corner
    pieces_width = points.shape[1]

    quads = points[starts[quad_faces][:, None] + np.arange(4)]
    xyz = quads[..., :3]
    along = np.maximum(_length(xyz[:, 1] - xyz[:, 0]), _length(xyz[:, 2] - xyz[:, 3]))
    across = np.maximum(_length(xyz[:, 3] - xyz[:, 0]), _length(xyz[:, 2] - xyz[:, 1]))
    tri_corner, tri_face = triangulate(v, starts, corners, np.where(other[:, None], checked.normals, 0))
    tris = points[tri_corner]
    longest = _length(tris[..., :3] - tris[:, [1, 2, 0], :3]).max(axis=1)
    sides = np.where(scene.two_sided, 2.0, 1.0)
    check_count(lambda size: count(along, across, longest, size, sides[quad_faces], sides[tri_face], split_over),
                patch_size, len(quad_faces) + len(np.unique(tri_face)), budget)
    m = cuts(along, patch_size, split_over)
    n = cuts(across, patch_size, split_over)
    for mm, nn in set(zip(m.tolist(), n.tolist())):
        step()
        chosen = (m == mm) & (n == nn)
        weights = _grid_weights(mm, nn)                        # (mm*nn, 4, 4)
        pts = np.einsum("gck,fkd->fgcd", weights, quads[chosen])  # (faces, mm*nn, 4, 5)
        pieces.append(pts.reshape(-1, 4, pieces_width))
        piece_face.append(np.repeat(quad_faces[chosen], mm * nn))
        piece_tri.append(np.zeros(chosen.sum() * mm * nn, bool))

    if len(tri_corner):
        k = cuts(longest, patch_size, split_over)
        for kk in np.unique(k):
            step()
            chosen = k == kk
            weights = _triangle_weights(int(kk))                 # (kk*kk, 3, 3)
            pts = np.einsum("gck,fkd->fgcd", weights, tris[chosen])
            pts = np.concatenate([pts, pts[:, :, 2:3]], axis=2)  # repeat the last corner
            pieces.append(pts.reshape(-1, 4, pieces_width))
            piece_face.append(np.repeat(tri_face[chosen], kk * kk))
            piece_tri.append(np.ones(chosen.sum() * kk * kk, bool))
    front = np.concatenate(pieces)
    face = np.concatenate(piece_face).astype(np.int64)
    is_triangle = np.concatenate(piece_tri)
    step()
    front, face, is_triangle, covered = split_at_contacts(front, face, is_triangle, checked, patch_size, progress)
    step()
    return _with_back_sides(checked, front, face, is_triangle, covered)


def _with_back_sides(checked, front, face, is_triangle, covered) -> Patches:
    scene = checked.scene
    back = np.flatnonzero(scene.two_sided[face])
    order = np.where(is_triangle[back, None], BACK_ORDER_TRIANGLE, BACK_ORDER_QUAD)
    both = np.concatenate([front, front[back[:, None], order]])
    corners, uv, colours = both[..., :3], both[..., 3:5], both[..., 5:8]
    count = len(front)
    twin = np.full(len(corners), -1, np.int64)
    twin[back] = count + np.arange(len(back))
    twin[count:] = back
    side = np.concatenate([np.ones(count, np.int8), -np.ones(len(back), np.int8)])
    face = np.concatenate([face, face[back]])
    is_triangle = np.concatenate([is_triangle, is_triangle[back]])
    covered = np.concatenate([covered, covered[back]])
    area_vectors = _patch_area_vectors(corners)
    areas = _length(area_vectors)
    normals = area_vectors / np.where(areas > 0, areas, 1)[:, None]
    centres = np.where(is_triangle[:, None], corners[:, :3].mean(axis=1), corners.mean(axis=1))
    nodes, node_positions, corner_nodes, back_corner_nodes = _weld_nodes(scene, corners, face, side, covered)
    painted = np.zeros(len(face), bool) if scene.face_painted is None else scene.face_painted[face]
    colours = np.where(painted[:, None, None], colours, 0.0)
    painted_base = np.where(is_triangle[:, None], colours[:, :3].mean(axis=1),   # a bilinear map's mean
                            colours.mean(axis=1))                             # is its corners' mean
    return Patches(corners=corners, is_triangle=is_triangle, centres=centres, normals=normals, areas=areas,
                   face=face, side=side, twin=twin, nodes=nodes, node_positions=node_positions,
                   corner_nodes=corner_nodes, back_corner_nodes=back_corner_nodes, uv=uv, covered=covered,
                   painted=painted, colours=colours,
                   **_materials(scene, face, uv, is_triangle, painted, painted_base))


def _transported(base: np.ndarray, layer: np.ndarray, layers: tuple) -> np.ndarray:
    """Reflectance in the radiosity system from base colours and layers, (p, 3)."""
    rho = base.copy()
    for index, found in enumerate(layers):
        chosen = layer == index
        rho[chosen] = found.transport(base[chosen])
    return rho


def same_geometry(one: Scene, other: Scene) -> bool:
    """Whether two scenes have the same faces in the same places (materials may differ)."""
    return all(np.array_equal(getattr(one, name), getattr(other, name))
               for name in ("vertices", "face_starts", "corner_vertices", "two_sided", "surface", "uv",
                            "corner_colour", "face_painted"))


def recoloured(patches: Patches, checked: CheckedScene) -> Patches:
    """The same patches with the materials of ``checked``, a scene of the same geometry
    (painted colours count as geometry: they stay)."""
    return replace(patches, **_materials(checked.scene, patches.face, patches.uv, patches.is_triangle,
                                         patches.painted, patches.base))


def _materials(scene: Scene, face, uv, is_triangle, painted, painted_base) -> dict:
    """The material fields of patches of ``face``: base colours (textures' means, and
    ``painted_base`` where painted), the reflectance they send on, emission, layers."""
    texture = np.full(len(face), -1, np.int64) if scene.face_texture is None else scene.face_texture[face]
    base = scene.rho[face]
    for index, image in enumerate(scene.textures):
        base = _texture_means(base, texture == index, image, uv, is_triangle,
                              textures.sampling_of(scene.texture_sampling, index))
    base = np.where(painted[:, None], painted_base, base)
    layer = np.full(len(face), -1, np.int64) if scene.face_layer is None else scene.face_layer[face]
    return dict(rho=_transported(base, layer, scene.layers), base=base, emission=scene.emission[face],
                texture=texture, textures=tuple(scene.textures), layer=layer, layers=tuple(scene.layers),
                texture_sampling=tuple(scene.texture_sampling))


def _texture_means(rho, chosen, image, uv, is_triangle, sampling, per_axis: int = 4) -> np.ndarray:
    """Reflectance of textured patches: the texture's mean over per_axis² points of each."""
    patch = np.flatnonzero(chosen)
    if len(patch) == 0:
        return rho
    centres = stratum_centres(per_axis)
    repeated = np.repeat(patch, len(centres))
    coordinates = _map_square(uv[repeated], is_triangle[repeated], np.tile(centres, (len(patch), 1)))
    rho = rho.copy()
    rho[patch] = textures.lookup(image, coordinates, sampling).reshape(len(patch), len(centres), 3).mean(axis=1)
    return rho


def _weld_nodes(scene, corners, face, side, covered):
    """Shared shading nodes: one per (surface, side, covered or not, position), found by
    quantised position. A scene corner takes the node of its face's open front pieces
    there, or of covered ones where only they reach it; and likewise on the back."""
    extent = max(float(np.ptp(scene.vertices, axis=0).max()), 1e-9)
    step = 1e-7 * extent
    keys = np.concatenate([
        np.repeat(np.stack([scene.surface[face], 2 * side + covered], axis=1), 4, axis=0),   # side, covered
        np.round(corners.reshape(-1, 3) / step).astype(np.int64)], axis=1)
    corner_face = np.repeat(np.arange(scene.face_count), np.diff(scene.face_starts))
    corner_keys = [np.concatenate([
        np.stack([scene.surface[corner_face], np.full(len(corner_face), kind, np.int64)], axis=1),
        np.round(scene.vertices[scene.corner_vertices] / step).astype(np.int64)], axis=1)
        for kind in (2, 3, -2, -1)]                       # 2·side + covered: front, then back
    unique, inverse = unique_rows(np.concatenate([keys, *corner_keys]))
    patch_ids = inverse[:len(keys)]
    used, nodes = np.unique(patch_ids, return_inverse=True)  # drop keys only scene corners have
    node_positions = np.zeros((len(used), 3))
    node_positions[nodes] = corners.reshape(-1, 3)
    lookup = np.full(len(unique), -1, np.int64)
    lookup[used] = np.arange(len(used))
    open_node, covered_node, open_back, covered_back = lookup[inverse[len(keys):]].reshape(4, -1)
    corner_nodes = np.where(open_node >= 0, open_node, covered_node)  # -1 at corners of skipped faces
    back_corner_nodes = np.where(open_back >= 0, open_back, covered_back)
    return nodes.reshape(-1, 4), node_positions, corner_nodes, back_corner_nodes


def _convex_quads(checked: CheckedScene) -> np.ndarray:
    """Quads (by face) whose four corners turn the same way as the face normal."""
    scene = checked.scene
    starts, sizes = scene.face_starts, np.diff(scene.face_starts)
    result = np.zeros(scene.face_count, bool)
    four = np.flatnonzero(sizes == 4)
    p = scene.vertices[scene.corner_vertices[starts[four][:, None] + np.arange(4)]]
    turns = np.cross(p - np.roll(p, 1, axis=1), np.roll(p, -1, axis=1) - p)
    result[four] = (np.einsum("fkd,fd->fk", turns, checked.normals[four]) > 0).all(axis=1)
    return result


def _patch_area_vectors(corners: np.ndarray) -> np.ndarray:
    """Half the cross product of the diagonals: exact for planar quads, and for
    triangles too, since their repeated corner makes (c−a)×(c−b) = (b−a)×(c−a)."""
    return 0.5 * np.cross(corners[:, 2] - corners[:, 0], corners[:, 3] - corners[:, 1])


def _length(x: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x, axis=-1)


def count(along: np.ndarray, across: np.ndarray, longest: np.ndarray, patch_size: float,
          quad_sides: np.ndarray | float = 1.0, triangle_sides: np.ndarray | float = 1.0,
          split_over: float = 0.0) -> float:
    """Patches that quads of sides ``along`` × ``across`` and triangles of longest edge
    ``longest`` are cut into at ``patch_size``, each times its sides (2 for two-sided): the
    count of :func:`subdivide` before contacts cut more, in floating point, so a count no
    int64 holds is still a number to refuse. The add-on's pre-flight counts with it too."""
    with np.errstate(over="ignore"):                      # too many is inf: refused all the same
        return float((pieces(along, patch_size, split_over) * pieces(across, patch_size, split_over)
                      * quad_sides).sum() + (pieces(longest, patch_size, split_over) ** 2 * triangle_sides).sum())


def check_count(count_at, patch_size: float, faces: int, budget: int | None = None) -> None:
    """Refuse patches that could not fit: ``count_at(size)`` patches at a patch size
    against ``budget`` bytes (None: all the memory free now; the bake's plan holds it to
    its memory budget once they are made), from arithmetic alone, so a face cut into 10¹²
    patches is a message, not an allocation. Raises SceneError naming the fix."""
    from . import methods               # here: methods imports this module (through geometry)

    if budget is None:
        import psutil

        budget, whose, more = psutil.virtual_memory().available, "the memory free now", "free memory"
    else:
        whose, more = "the memory budget", "raise the memory budget"
    patches = count_at(patch_size)
    needed = methods.least_bytes(patches)
    if needed <= budget:
        return
    least = methods.least_patch_size(count_at, lambda n: methods.least_bytes(n) <= budget, patch_size)
    fix = (f"even one patch a face is more: {more}, or bake fewer faces" if least is None
           else f"raise the patch size to at least {least:g}, or {more}")
    raise SceneError(f"patch size {patch_size:g} cuts the {faces:,} face{'s' if faces != 1 else ''} into "
                     f"{methods.count_text(patches)} "
                     f"patches, which need at least {methods.size_text(needed)}, more than {whose} "
                     f"({methods.size_text(budget)}): {fix}")


def cuts(length: np.ndarray, patch_size: float, split_over: float = 0.0) -> np.ndarray:
    """Pieces a side of ``length`` is cut into: at most about ``patch_size`` each, one at least
    (the add-on's pre-flight counts patches with it too); see ``pieces``."""
    return pieces(length, patch_size, split_over).astype(np.int64)


def pieces(length, patch_size: float, split_over: float = 0.0) -> np.ndarray:
    """``cuts`` in floating point: ceil(length / patch_size), one at least, and two for a
    side longer than ``split_over`` × patch_size (0: never). The presets split a side over
    half a patch: a box on a shelf whose front was one patch had its four nodes on its
    rim, and the shade of the board it stands on never reached them (+4 % on its face)."""
    length = np.asarray(length, float)
    counted = np.maximum(1.0, np.ceil(length / patch_size - 1e-9))
    if split_over > 0:
        counted = np.where((counted == 1) & (length > split_over * patch_size), 2.0, counted)
    return counted


@lru_cache(maxsize=64)
def _grid_weights(m: int, n: int) -> np.ndarray:
    """Bilinear weights of the corners of an m×n grid of sub-quads, (m*n, 4, 4)."""
    s0, t0 = np.meshgrid(np.arange(m) / m, np.arange(n) / n, indexing="ij")
    s0, t0 = s0.ravel(), t0.ravel()
    s = np.stack([s0, s0 + 1 / m, s0 + 1 / m, s0], axis=1)
    t = np.stack([t0, t0, t0 + 1 / n, t0 + 1 / n], axis=1)
    return np.stack([(1 - s) * (1 - t), s * (1 - t), s * t, (1 - s) * t], axis=2)


@lru_cache(maxsize=64)
def _triangle_weights(k: int) -> np.ndarray:
    """Barycentric weights of the corners of a triangle split k×k, (k*k, 3, 3)."""
    tris = []
    for i in range(k):
        for j in range(k - i):
            tris.append([(i, j), (i + 1, j), (i, j + 1)])
            if i + j < k - 1:
                tris.append([(i + 1, j), (i + 1, j + 1), (i, j + 1)])
    ij = np.array(tris, float) / k                       # (k*k, 3, 2)
    return np.stack([1 - ij[..., 0] - ij[..., 1], ij[..., 0], ij[..., 1]], axis=2)
