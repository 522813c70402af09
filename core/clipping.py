"""Convex polygons cut by convex outlines in their plane, compiled (numba).

The contact cutting (core/contacts.py) cuts every piece of a face under an outline by
each outline whose bounds meet it: on a room whose boxes have subdivided bottoms, a floor
piece meets dozens of small outlines, and clipping one corner at a time in Python took
40 of a 64 s subdivision. Here the same Sutherland–Hodgman clipping runs compiled, and
the test of which parts lie under an outline beside it.

A polygon is (m, d): its corners' positions (the first three columns), then attributes
interpolated along with them (texture coordinates). ``frame`` (2, 3) holds the plane's
two axes; outlines are counter-clockwise in that frame.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def plane_area(polygon: np.ndarray, frame: np.ndarray) -> float:
    """Area of a polygon's corners as seen along the plane's normal (the shoelace)."""
    m = polygon.shape[0]
    total = 0.0
    for k in range(m):
        j = (k + 1) % m
        xk = polygon[k, 0] * frame[0, 0] + polygon[k, 1] * frame[0, 1] + polygon[k, 2] * frame[0, 2]
        yk = polygon[k, 0] * frame[1, 0] + polygon[k, 1] * frame[1, 1] + polygon[k, 2] * frame[1, 2]
        xj = polygon[j, 0] * frame[0, 0] + polygon[j, 1] * frame[0, 1] + polygon[j, 2] * frame[0, 2]
        yj = polygon[j, 0] * frame[1, 0] + polygon[j, 1] * frame[1, 1] + polygon[j, 2] * frame[1, 2]
        total += xk * yj - xj * yk
    return abs(0.5 * total)


@njit(cache=True)
def clip(polygon: np.ndarray, frame: np.ndarray, dx: float, dy: float, limit: float) -> np.ndarray:
    """The part of a convex polygon where (dx, dy)·(position in the plane) ≥ limit, corners
    on the line kept once, attributes interpolated along the edges crossed."""
    m, d = polygon.shape
    value = np.empty(m)
    for k in range(m):
        x = polygon[k, 0] * frame[0, 0] + polygon[k, 1] * frame[0, 1] + polygon[k, 2] * frame[0, 2]
        y = polygon[k, 0] * frame[1, 0] + polygon[k, 1] * frame[1, 1] + polygon[k, 2] * frame[1, 2]
        value[k] = x * dx + y * dy - limit
    out = np.empty((2 * m, d))
    count = 0
    for k in range(m):
        j = (k + 1) % m
        a, b = value[k], value[j]
        if a >= 0:
            out[count] = polygon[k]
            count += 1
        if (a > 0 > b) or (a < 0 < b):                   # strictly across
            t = a / (a - b)
            for c in range(d):
                out[count, c] = polygon[k, c] + t * (polygon[j, c] - polygon[k, c])
            count += 1
    return out[:count].copy()


@njit(cache=True)
def _cut_one(polygon, outline, frame, area, sliver):
    """A convex polygon cut by one convex outline (k, 2): the part inside and, for each
    outline edge, the part outside it and inside the edges before it; [polygon] when the
    outline misses it or holds it whole."""
    inside = polygon
    parts = [polygon[:0]]                                # typed as a list of (m, d) arrays
    parts.pop()
    k = outline.shape[0]
    for e in range(k):
        ax, ay = outline[e, 0], outline[e, 1]
        bx, by = outline[(e + 1) % k, 0], outline[(e + 1) % k, 1]
        ox, oy = by - ay, ax - bx                        # right of a→b: outside
        limit = ox * ax + oy * ay
        beyond = clip(inside, frame, ox, oy, limit)
        if beyond.shape[0] >= 3 and plane_area(beyond, frame) > sliver * area:
            parts.append(beyond)
        inside = clip(inside, frame, -ox, -oy, -limit)
        if inside.shape[0] < 3 or plane_area(inside, frame) <= sliver * area:
            whole = [polygon]
            return whole
    if len(parts) == 0:
        whole = [polygon]
        return whole
    cut = [inside]
    for part in parts:
        cut.append(part)
    return cut


@njit(cache=True)
def cut(polygon: np.ndarray, points: np.ndarray, starts: np.ndarray, frame: np.ndarray, sliver: float):
    """A convex polygon (m, d) cut by outlines ``points[starts[i]:starts[i + 1]]`` into
    convex parts, pieces under ``sliver`` of its area left uncut; [polygon] when no
    outline crosses it."""
    area = plane_area(polygon, frame)
    parts = [polygon]
    for i in range(starts.shape[0] - 1):
        outline = points[starts[i]:starts[i + 1]]
        pieces = [polygon[:0]]
        pieces.pop()
        for part in parts:
            for piece in _cut_one(part, outline, frame, area, sliver):
                pieces.append(piece)
        parts = pieces
    return parts


@njit(cache=True)
def under(polygon: np.ndarray, points: np.ndarray, starts: np.ndarray, frame: np.ndarray) -> bool:
    """Whether a polygon's corner mean lies inside (or on) any of the outlines."""
    m = polygon.shape[0]
    cx = cy = 0.0
    for k in range(m):
        cx += polygon[k, 0] * frame[0, 0] + polygon[k, 1] * frame[0, 1] + polygon[k, 2] * frame[0, 2]
        cy += polygon[k, 0] * frame[1, 0] + polygon[k, 1] * frame[1, 1] + polygon[k, 2] * frame[1, 2]
    cx, cy = cx / m, cy / m
    for i in range(starts.shape[0] - 1):
        first, stop = starts[i], starts[i + 1]
        inside = True
        for e in range(first, stop):
            f = e + 1 if e + 1 < stop else first
            ex, ey = points[f, 0] - points[e, 0], points[f, 1] - points[e, 1]
            if ex * (cy - points[e, 1]) - ey * (cx - points[e, 0]) < 0:
                inside = False
                break
        if inside:
            return True
    return False


@njit(cache=True)
def distinct(polygon: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """Which corners are not where the corner before them is, (m,) bool: within 1e-12 of
    the largest coordinate (at least 1) as seen in the plane."""
    m = polygon.shape[0]
    flat = np.empty((m, 2))
    largest = 1.0
    for k in range(m):
        for a in range(2):
            flat[k, a] = polygon[k, 0] * frame[a, 0] + polygon[k, 1] * frame[a, 1] + polygon[k, 2] * frame[a, 2]
            largest = max(largest, abs(flat[k, a]))
    keep = np.empty(m, np.bool_)
    for k in range(m):
        dx, dy = flat[k, 0] - flat[k - 1, 0], flat[k, 1] - flat[k - 1, 1]
        keep[k] = np.sqrt(dx * dx + dy * dy) > 1e-12 * largest
    return keep

