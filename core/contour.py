"""Lambert's contour integral from points to polygons, compiled (numba).

The exact form factor from a differential area to a polygon is the sum over its edges of
the angle each edge subtends times the cosine of its plane with the point's normal, over
2π. Goral evaluates it for every patch point against every area light (direct light), for
every node against the brightest patches (core/bright.py), and inside the analytic form
factors: a million evaluations a pass on a room. In numpy each of the eight edges of a
clipped polygon made a handful of temporary arrays, and the area light's direct light
alone took a quarter of a medium bake; here each evaluation is one loop in registers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def point_to_polygons(points, normals, polygons, polygon_normals):
    """F(point → polygon) for k pairs: (k, 3) points and unit normals, (k, m, 3) polygons
    (a repeated corner is harmless), (k, 3) their unit normals; (k,) float64.

    Each polygon is clipped to the hemisphere above its point first (Sutherland–Hodgman
    against the tangent plane), and counts only where the point faces its lit side."""
    k, m = polygons.shape[0], polygons.shape[1]
    out = np.zeros(k)
    rel = np.empty((m, 3))
    height = np.empty(m)
    clipped = np.empty((2 * m, 3))
    for i in range(k):
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        for j in range(m):
            for d in range(3):
                rel[j, d] = polygons[i, j, d] - points[i, d]
            height[j] = rel[j, 0] * nx + rel[j, 1] * ny + rel[j, 2] * nz
        facing = -(rel[0, 0] * polygon_normals[i, 0] + rel[0, 1] * polygon_normals[i, 1]
                   + rel[0, 2] * polygon_normals[i, 2])
        if facing <= 0.0:
            continue
        count = 0
        for j in range(m):
            nxt = (j + 1) % m
            here_in, next_in = height[j] >= 0.0, height[nxt] >= 0.0
            if here_in:
                for d in range(3):
                    clipped[count, d] = rel[j, d]
                count += 1
            if here_in != next_in:
                t = height[j] / (height[j] - height[nxt])
                for d in range(3):
                    clipped[count, d] = rel[j, d] + t * (rel[nxt, d] - rel[j, d])
                count += 1
        if count < 3:
            continue
        total = 0.0
        for a in range(count):
            b = (a + 1) % count
            ax, ay, az = clipped[a, 0], clipped[a, 1], clipped[a, 2]
            bx, by, bz = clipped[b, 0], clipped[b, 1], clipped[b, 2]
            cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            length = math.sqrt(cx * cx + cy * cy + cz * cz)
            if length > 1e-300:
                angle = math.atan2(length, ax * bx + ay * by + az * bz)
                total += angle * (cx * nx + cy * ny + cz * nz) / length
        out[i] = abs(total) / (2.0 * math.pi)
    return out
