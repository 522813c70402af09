"""Light-map charts: every face laid flat in its own rectangle of one texture atlas.

Colours that only Cycles can evaluate (procedural textures, mapped images, unknown
shaders: addon/cycles_colours.py) are baked into such an atlas. Each face is projected
onto its own plane, so the map is affine on the face and a look-up anywhere on it,
at a patch or at a rendered pixel, lands where Cycles evaluated that point. Faces
get texels in proportion to their size; a margin of ``PAD`` texels around each chart
keeps bilinear look-ups at chart edges inside the chart's colour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PAD = 2             # texels of margin around each chart (Cycles' bake extends colours into it)
MAX_SIDE = 4096     # texels; a bigger atlas is made at a coarser density instead


@dataclass(frozen=True)
class Atlas:
    """Where each corner of a set of faces lies in one atlas.

    uv : (c, 2) float64, light-map coordinates of each corner (v = 0 at the bottom row)
    size : (width, height) in texels
    density : texels per scene unit the charts were laid out at
    """

    uv: np.ndarray
    size: tuple[int, int]
    density: float


def pack(points: np.ndarray, face_starts: np.ndarray, density: float) -> Atlas:
    """Charts of faces at ``density`` texels per unit (coarser if the atlas would pass MAX_SIDE).

    Parameters
    ----------
    points : (c, 3) float64, world position of each corner, faces' corners in order
    face_starts : (f + 1,) int64, first corner of each face, then c
    density : texels per scene unit, > 0
    """
    points = np.asarray(points, np.float64)
    face_starts = np.asarray(face_starts, np.int64)
    if points.ndim != 2 or points.shape[1] != 3 or face_starts[-1] != len(points):
        raise ValueError(f"points must be (c, 3) with face_starts ending at c, got {points.shape}, "
                         f"{face_starts[-1] if len(face_starts) else None}")
    flat = _flattened(points, face_starts)
    starts = face_starts[:-1]
    low = np.stack([np.minimum.reduceat(flat[:, k], starts) for k in (0, 1)], axis=1)
    high = np.stack([np.maximum.reduceat(flat[:, k], starts) for k in (0, 1)], axis=1)
    while True:
        cells = np.ceil((high - low) * density).astype(np.int64) + 1 + 2 * PAD
        origins, size = _shelves(cells)
        if max(size) <= MAX_SIDE:
            break
        density *= 0.9 * MAX_SIDE / max(size)
    face = np.repeat(np.arange(len(starts)), np.diff(face_starts))
    texels = origins[face] + PAD + 0.5 + (flat - low[face]) * density
    return Atlas(texels / np.array(size, np.float64), size, density)


def _flattened(points: np.ndarray, face_starts: np.ndarray) -> np.ndarray:
    """(c, 2) coordinates of each corner in its face's plane, in scene units: the first
    edge is the u axis, the face's (Newell) normal × u the v axis."""
    count = np.diff(face_starts)
    face = np.repeat(np.arange(len(count)), count)
    within = np.arange(len(points)) - face_starts[face]
    following = face_starts[face] + (within + 1) % count[face]
    normal = np.add.reduceat(np.cross(points, points[following]), face_starts[:-1], axis=0)
    first = face_starts[:-1]
    u = points[np.minimum(first + 1, face_starts[1:] - 1)] - points[first]
    u = _unit(u, fallback=np.array([1.0, 0.0, 0.0]))
    normal = _unit(normal - np.einsum("fd,fd->f", normal, u)[:, None] * u, fallback=_any_normal(u))
    v = np.cross(normal, u)
    relative = points - points[first][face]
    return np.stack([np.einsum("cd,cd->c", relative, u[face]), np.einsum("cd,cd->c", relative, v[face])], axis=1)


def _unit(vectors: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Rows scaled to length 1; rows of (near) zero length become ``fallback`` (degenerate faces)."""
    length = np.linalg.norm(vectors, axis=1, keepdims=True)
    fallback = np.broadcast_to(fallback, vectors.shape)
    return np.where(length > 1e-300, vectors / np.maximum(length, 1e-300), fallback)


def _any_normal(u: np.ndarray) -> np.ndarray:
    """A unit vector at right angles to each row of ``u`` (for faces with no area)."""
    helper = np.where(np.abs(u[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    return _unit(np.cross(u, helper), fallback=np.array([0.0, 0.0, 1.0]))


def _shelves(cells: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    """Origins (f, 2) of rectangles of ``cells`` (f, 2) texels packed in rows, tallest
    first, in an atlas about as wide as it is high; and the atlas (width, height)."""
    width = int(max(cells[:, 0].max(), np.ceil(np.sqrt(float((cells[:, 0] * cells[:, 1]).sum()) * 1.1))))
    origins = np.zeros_like(cells)
    x = y = row_height = 0
    for index in np.argsort(-cells[:, 1], kind="stable"):
        w, h = int(cells[index, 0]), int(cells[index, 1])
        if x + w > width:
            x, y, row_height = 0, y + row_height, 0
        origins[index] = (x, y)
        x, row_height = x + w, max(row_height, h)
    return origins, (width, y + row_height)
