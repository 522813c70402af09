"""Polygon geometry: Newell normals, areas, and triangulation of n-gons (concave, and
self-intersecting as Blender renders them)."""

from __future__ import annotations

import numpy as np


def newell_normals(vertices: np.ndarray, starts: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Area vectors of planar-ish polygons by Newell's method.

    Parameters
    ----------
    vertices : (v, 3) float64
    starts : (f + 1,) int64
        Face ``k`` owns ``corners[starts[k]:starts[k + 1]]``.
    corners : (c,) int64
        Vertex index of each corner.

    Returns
    -------
    (f, 3) float64
        Normal times area (right-hand rule over the corner order); its length is the
        polygon's area, zero for a degenerate polygon.
    """
    face_of_corner = np.repeat(np.arange(len(starts) - 1), np.diff(starts))
    next_corner = np.arange(len(corners)) + 1
    next_corner[starts[1:] - 1] = starts[:-1]  # each face's last corner wraps to its first
    a = vertices[corners]
    b = vertices[corners[next_corner]]
    area_vectors = np.zeros((len(starts) - 1, 3))
    np.add.at(area_vectors, face_of_corner, 0.5 * np.cross(a, b))
    return area_vectors


def triangulate(vertices: np.ndarray, starts: np.ndarray, corners: np.ndarray,
                normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every polygon into triangles that keep its orientation.

    Triangles and convex polygons are fanned in bulk; only concave n-gons go through
    ear clipping, one at a time, since they are rare in production meshes.

    Parameters
    ----------
    vertices : (v, 3) float64
    starts, corners : CSR polygons, as in :func:`newell_normals`.
    normals : (f, 3) float64
        Unit normals of the polygons; faces with a zero row are skipped.

    Returns
    -------
    triangles : (t, 3) int64
        Corner indices (into ``corners``) of each triangle.
    face : (t,) int64
        The polygon each triangle comes from.
    """
    sizes = np.diff(starts)
    nonzero = np.linalg.norm(normals, axis=1) > 0
    tangled = np.zeros(len(sizes), bool)
    tangled[nonzero] = tangled_faces(vertices, starts, corners)[nonzero]
    convex = convex_faces(vertices, starts, corners, normals) & ~tangled
    triangles, faces = [], []
    quads = np.flatnonzero(tangled & (sizes == 4))
    if len(quads):
        split = starts[quads][:, None, None] + quad_triangles(vertices[corners[starts[quads][:, None] + np.arange(4)]])
        triangles.append(_facing(vertices, corners, split, normals[quads]).reshape(-1, 3))
        faces.append(np.repeat(quads, 2))
    for size in np.unique(sizes[convex]):
        chosen = np.flatnonzero(convex & (sizes == size))
        first = starts[chosen]
        for k in range(1, size - 1):
            triangles.append(np.stack([first, first + k, first + k + 1], axis=1))
            faces.append(chosen)
    for face in np.flatnonzero(~convex & nonzero & (sizes >= 3) & ~(tangled & (sizes == 4))):
        start = starts[face]
        points = vertices[corners[start:starts[face + 1]]]
        clipped = start + np.array(_ear_clip(points, normals[face]))
        # A self-intersecting outline's leftover fan may turn against the normal: turned back.
        triangles.append(_facing(vertices, corners, clipped[None], normals[face][None])[0])
        faces.append(np.full(len(clipped), face))
    if not triangles:
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    return np.concatenate(triangles).astype(np.int64), np.concatenate(faces).astype(np.int64)


def quad_triangles(points: np.ndarray) -> np.ndarray:
    """The two triangles Blender renders each quad as, (f, 2, 3) local corner indices.

    Its mesh tessellation cuts along the diagonal 0-2, or along 1-3 where the two triangles
    of 0-2 face opposite ways (``is_quad_flip_v3_first_third_fast``): a bow-tie, a dart
    whose reflex corner is 1 or 3, a quad folded past a right angle. (Checked with bpy 5.x:
    ``mesh.loop_triangles`` after ``mesh.calc_loop_triangles()``.)

    Parameters
    ----------
    points : (f, 4, 3) float64, each quad's corners in order
    """
    d1, d2, d3 = (points[:, k] - points[:, 0] for k in (1, 2, 3))
    flip = np.einsum("fd,fd->f", np.cross(d1, d2), np.cross(d3, d2)) > 0
    return np.where(flip[:, None, None], np.array([[0, 1, 3], [1, 2, 3]]), np.array([[0, 1, 2], [0, 2, 3]]))


def triangle_vectors(vertices: np.ndarray, corners: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area vectors (normal × area) of triangles given by corner indices, (..., 3)."""
    a, b, c = (vertices[corners[triangles[..., k]]] for k in range(3))
    return 0.5 * np.cross(b - a, c - a)


def tangled_faces(vertices: np.ndarray, starts: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Faces whose own triangles face opposite ways, (f,) bool: so their Newell normal,
    the sum of those triangles' area vectors, misses the surface Blender renders.

    A quad is tangled when the two triangles Blender renders it as (``quad_triangles``)
    face opposite ways: a bow-tie (whose Newell area is 0 when its halves are equal), or
    a quad folded past a right angle. An n-gon is, when its Newell area is nil but its
    fan's triangles are not (a figure-eight); other n-gons are flat enough to ear-clip.
    """
    sizes = np.diff(starts)
    tangled = np.zeros(len(sizes), bool)
    quads = np.flatnonzero(sizes == 4)
    if len(quads):
        split = starts[quads][:, None, None] + quad_triangles(vertices[corners[starts[quads][:, None] + np.arange(4)]])
        halves = triangle_vectors(vertices, corners, split)
        tangled[quads] = np.einsum("fd,fd->f", halves[:, 0], halves[:, 1]) < 0
    many = np.flatnonzero(sizes > 4)
    if len(many):
        fan = _fan_vectors(vertices, starts, corners, many)
        newell = np.linalg.norm(np.add.reduceat(fan[1], fan[2]), axis=1)
        spread = np.add.reduceat(np.linalg.norm(fan[1], axis=1), fan[2])
        tangled[many] = newell < 1e-6 * spread
    return tangled


def tangled_normals(vertices: np.ndarray, starts: np.ndarray, corners: np.ndarray,
                    faces: np.ndarray) -> np.ndarray:
    """The way tangled faces are made to face, (k, 3) unit: their largest triangle's normal
    (of Blender's two for a quad, of the fan from the first corner for an n-gon), so the
    other triangles turn to it rather than cancel it."""
    out = np.zeros((len(faces), 3))
    sizes = np.diff(starts)[faces]
    quads = np.flatnonzero(sizes == 4)
    if len(quads):
        first = starts[faces[quads]]
        split = first[:, None, None] + quad_triangles(vertices[corners[first[:, None] + np.arange(4)]])
        halves = triangle_vectors(vertices, corners, split)
        out[quads] = halves[np.arange(len(quads)), np.linalg.norm(halves, axis=2).argmax(axis=1)]
    many = np.flatnonzero(sizes > 4)
    if len(many):
        owner, vectors, _ = _fan_vectors(vertices, starts, corners, faces[many])
        length = np.linalg.norm(vectors, axis=1)
        order = np.lexsort((-length, owner))                  # by face, largest triangle first
        first = np.unique(owner[order], return_index=True)[1]
        out[many] = vectors[order[first]]
    length = np.linalg.norm(out, axis=1, keepdims=True)
    return out / np.where(length > 0, length, 1)


def _fan_vectors(vertices, starts, corners, faces):
    """Area vectors of the fan triangles (0, k, k + 1) of faces: (owner (t,) index into
    faces, vectors (t, 3), where each face's triangles start (k,))."""
    sizes = np.diff(starts)[faces]
    owner = np.repeat(np.arange(len(faces)), sizes - 2)
    offsets = np.arange(len(owner)) - np.repeat(np.cumsum(sizes - 2) - (sizes - 2), sizes - 2)
    first = starts[faces][owner]
    triangles = np.stack([first, first + offsets + 1, first + offsets + 2], axis=1)
    return owner, triangle_vectors(vertices, corners, triangles), np.cumsum(sizes - 2) - (sizes - 2)


def _facing(vertices, corners, triangles, normals) -> np.ndarray:
    """Triangles (f, m, 3) of corner indices with those facing against their face's normal
    (f, 3) wound the other way round, so all face the same way."""
    against = np.einsum("fmd,fd->fm", triangle_vectors(vertices, corners, triangles), normals) < 0
    return np.where(against[..., None], triangles[..., ::-1], triangles)


def convex_faces(vertices, starts, corners, normals) -> np.ndarray:
    """True where every corner of a polygon turns the same way as its normal."""
    face_of_corner = np.repeat(np.arange(len(starts) - 1), np.diff(starts))
    index = np.arange(len(corners))
    nxt = index + 1
    nxt[starts[1:] - 1] = starts[:-1]
    prv = index - 1
    prv[starts[:-1]] = starts[1:] - 1
    p = vertices[corners]
    turn = np.cross(p - vertices[corners[prv]], vertices[corners[nxt]] - p)
    reflex = np.einsum("ij,ij->i", turn, normals[face_of_corner]) < -1e-12
    bad = np.zeros(len(starts) - 1, bool)
    np.logical_or.at(bad, face_of_corner, reflex)
    nonzero = np.linalg.norm(normals, axis=1) > 0
    return ~bad & nonzero & (np.diff(starts) >= 3)


def _ear_clip(points: np.ndarray, normal: np.ndarray) -> list[np.ndarray]:
    """Triangles of one simple polygon (local corner indices), by ear clipping."""
    axis_u = points[1] - points[0]
    axis_u = np.cross(normal, np.cross(axis_u, normal))
    axis_u /= np.linalg.norm(axis_u) or 1.0
    axis_v = np.cross(normal, axis_u)
    flat = np.stack([points @ axis_u, points @ axis_v], axis=1)
    remaining = list(range(len(points)))
    triangles = []
    guard = 0
    while len(remaining) > 3 and guard < 4 * len(points) ** 2:
        guard += 1
        m = len(remaining)
        for k in range(m):
            a, b, c = remaining[k - 1], remaining[k], remaining[(k + 1) % m]
            if _cross2(flat[a], flat[b], flat[c]) <= 0:
                continue  # reflex or straight corner: not an ear
            others = [r for r in remaining if r not in (a, b, c)]
            if others and _inside_triangle(flat[others], flat[a], flat[b], flat[c]).any():
                continue
            triangles.append(np.array([a, b, c]))
            remaining.pop(k)
            break
        else:
            break  # self-intersecting outline: fan what is left rather than loop forever
    for k in range(1, len(remaining) - 1):
        triangles.append(np.array([remaining[0], remaining[k], remaining[k + 1]]))
    return triangles


def _cross2(a, b, c) -> float:
    return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def _inside_triangle(p, a, b, c) -> np.ndarray:
    def side(u, v):
        return (v[0] - u[0]) * (p[:, 1] - u[1]) - (v[1] - u[1]) * (p[:, 0] - u[0])
    return (side(a, b) >= 0) & (side(b, c) >= 0) & (side(c, a) >= 0)
