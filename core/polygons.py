"""Polygon geometry: Newell normals, areas, and triangulation of n-gons (concave too)."""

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
    convex = convex_faces(vertices, starts, corners, normals)
    triangles, faces = [], []
    for size in np.unique(sizes[convex]):
        chosen = np.flatnonzero(convex & (sizes == size))
        first = starts[chosen]
        for k in range(1, size - 1):
            triangles.append(np.stack([first, first + k, first + k + 1], axis=1))
            faces.append(chosen)
    nonzero = np.linalg.norm(normals, axis=1) > 0
    for face in np.flatnonzero(~convex & nonzero & (sizes >= 3)):
        start = starts[face]
        points = vertices[corners[start:starts[face + 1]]]
        for tri in _ear_clip(points, normals[face]):
            triangles.append(start + tri[None, :])
            faces.append(np.array([face]))
    if not triangles:
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    return np.concatenate(triangles).astype(np.int64), np.concatenate(faces).astype(np.int64)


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
