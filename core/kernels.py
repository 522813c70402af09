"""Compiled kernels (numba) for the ray stages' own work: making rays and tallying hits.

Embree traces fast; what numpy spent around it — stratified samples, the disk map, the
front/back test and the per-row tally — took 60 % of the sparse form-factor stage. These
kernels do that work in one pass each, in float32 where Embree reads it. Random numbers
come from a counter-based hash of (seed, stream, row, sample), so every ray is a pure
function of its identity: any block, worker or retry that makes it makes the same bits.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# splitmix64's constants; the hash of a counter is a uniform 64-bit word.
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)


@njit(cache=True, inline="always")
def _hash(x):
    x = x + _GOLDEN
    x = (x ^ (x >> np.uint64(30))) * _MIX1
    x = (x ^ (x >> np.uint64(27))) * _MIX2
    return x ^ (x >> np.uint64(31))


@njit(cache=True, inline="always")
def _uniforms(key, row, sample, dim):
    """Two uniform numbers in [0, 1) for one ray's pair of dimensions ``dim``: the two
    32-bit halves of one hash of the ray's identity."""
    h = _hash(key ^ _hash(np.uint64(row) * np.uint64(0x100000001B3) + np.uint64(sample * 4 + dim)))
    scale = 1.0 / 4294967296.0
    return (h >> np.uint64(32)) * scale, (h & np.uint64(0xFFFFFFFF)) * scale


@njit(cache=True, inline="always")
def _disk_to_hemisphere(u, v):
    """Shirley's concentric map of the unit square to the disk, lifted to a cosine-weighted
    direction (x, y, z) about +z."""
    a, b = 2.0 * u - 1.0, 2.0 * v - 1.0
    if a == 0.0 and b == 0.0:
        return 0.0, 0.0, 1.0
    if abs(a) > abs(b):
        r, phi = a, np.pi / 4 * (b / a)
    else:
        r, phi = b, np.pi / 2 - np.pi / 4 * (a / b)
    x, y = r * np.cos(phi), r * np.sin(phi)
    return x, y, np.sqrt(max(0.0, 1.0 - x * x - y * y))


@njit(cache=True, inline="always")
def _store_direction(directions, out, stratum, per_axis, jitter_u, jitter_v, n, frame):
    """Write to ``directions[out]`` the cosine-weighted direction of a jittered point in
    stratum ``stratum`` of the unit square, in the frame (t, b) about unit normal n."""
    u = ((stratum // per_axis) + jitter_u) / per_axis
    v = ((stratum % per_axis) + jitter_v) / per_axis
    x, y, z = _disk_to_hemisphere(u, v)
    tx, ty, tz, bx, by, bz = frame
    directions[out, 0] = x * tx + y * bx + z * n[0]
    directions[out, 1] = x * ty + y * by + z * n[1]
    directions[out, 2] = x * tz + y * bz + z * n[2]


@njit(cache=True, inline="always")
def _frame(nx, ny, nz):
    """Two unit tangents (t, b) with (t, b, n) right-handed, as sampling.tangent_frames."""
    if abs(nx) < 0.9:
        hx, hy, hz = 1.0, 0.0, 0.0
    else:
        hx, hy, hz = 0.0, 1.0, 0.0
    tx, ty, tz = hy * nz - hz * ny, hz * nx - hx * nz, hx * ny - hy * nx
    length = np.sqrt(tx * tx + ty * ty + tz * tz)
    tx, ty, tz = tx / length, ty / length, tz / length
    return tx, ty, tz, ny * tz - nz * ty, nz * tx - nx * tz, nx * ty - ny * tx


@njit(cache=True, nogil=True)
def patch_rays(corners, is_triangle, normals, lift, rows, per_axis, key):
    """Cosine-weighted rays from stratified points of each patch in rows.

    Each row has per_axis² rays; ray k starts in stratum k of the patch and leaves through
    stratum π(k) of the disk, π a shuffle of the row's own, so position and direction
    strata are paired at random while each stays stratified.

    Parameters
    ----------
    corners : (p, 4, 3) float64; is_triangle : (p,) bool; normals : (p, 3) float64
    lift : (r,) float64, how far off its patch each row's rays start
    rows : (r,) int64, patch of each row; per_axis : int; key : uint64, the stream

    Returns
    -------
    origins, directions : (r·per_axis², 3) float32
    """
    count = per_axis * per_axis
    origins = np.empty((len(rows) * count, 3), np.float32)
    directions = np.empty((len(rows) * count, 3), np.float32)
    order = np.empty(count, np.int64)
    for i in range(len(rows)):
        patch = rows[i]
        for k in range(count):
            order[k] = k
        for k in range(count - 1, 0, -1):           # Fisher–Yates with the row's own numbers
            j = int(_uniforms(key, patch, k, 3)[0] * (k + 1))
            order[k], order[j] = order[j], order[k]
        n = normals[patch]
        frame = _frame(n[0], n[1], n[2])
        c = corners[patch]
        for k in range(count):
            jitter_s, jitter_t = _uniforms(key, patch, k, 0)
            s = ((k // per_axis) + jitter_s) / per_axis
            t = ((k % per_axis) + jitter_t) / per_axis
            if is_triangle[patch]:
                root = np.sqrt(s)
                w0, w1, w2, w3 = 1.0 - root, root * (1.0 - t), root * t, 0.0
            else:
                w0, w1, w2, w3 = (1 - s) * (1 - t), s * (1 - t), s * t, (1 - s) * t
            out = i * count + k
            for d in range(3):
                origins[out, d] = (w0 * c[0, d] + w1 * c[1, d] + w2 * c[2, d] + w3 * c[3, d]
                                   + lift[i] * normals[patch, d])
            jitter_u, jitter_v = _uniforms(key, patch, k, 1)
            _store_direction(directions, out, order[k], per_axis, jitter_u, jitter_v, n, frame)
    return origins, directions


@njit(cache=True, nogil=True)
def tally(hits, directions, triangle_patch, normals, twin, rows_count, per_row):
    """Rows of shares from the triangle each ray hit (Embree's primID, -1 for none).

    A ray landing on a face's front counts for that patch, one landing on its back for the
    back twin (nothing for a one-sided face).

    Returns
    -------
    indptr (r + 1,) int64, indices (e,) int32, values (e,) float32, escape (r,) float32,
    back (r,) float32: share of each row's rays that hit the back of a face
    """
    landed = np.empty(per_row, np.int64)
    counts = np.zeros(rows_count, np.int64)
    indices = np.empty(rows_count * per_row, np.int32)
    values = np.empty(rows_count * per_row, np.float32)
    escape = np.zeros(rows_count, np.float32)
    back = np.zeros(rows_count, np.float32)
    filled = 0
    indptr = np.zeros(rows_count + 1, np.int64)
    for i in range(rows_count):
        seen = 0
        for k in range(per_row):
            ray = i * per_row + k
            triangle = hits[ray]
            if triangle < 0:
                escape[i] += 1.0
                continue
            front = triangle_patch[triangle]
            facing = (directions[ray, 0] * normals[front, 0] + directions[ray, 1] * normals[front, 1]
                      + directions[ray, 2] * normals[front, 2])
            if facing < 0:
                landed[seen] = front
                seen += 1
            else:
                back[i] += 1.0
                if twin[front] >= 0:
                    landed[seen] = twin[front]
                    seen += 1
        ordered = landed[:seen]
        ordered.sort()
        k = 0
        while k < seen:
            j = k
            while j < seen and ordered[j] == ordered[k]:
                j += 1
            indices[filled] = ordered[k]
            values[filled] = (j - k) / per_row
            filled += 1
            k = j
        indptr[i + 1] = filled
        escape[i] /= per_row
        back[i] /= per_row
    return indptr, indices[:filled].copy(), values[:filled].copy(), escape, back


@njit(cache=True, nogil=True)
def point_rays(points, normals, lift, nodes, per_axis, key):
    """Cosine-weighted rays from single points (the gather's nodes), stratified on the disk:
    origins and directions (r·per_axis², 3) float32. ``nodes`` key each point's stream."""
    count = per_axis * per_axis
    origins = np.empty((len(points) * count, 3), np.float32)
    directions = np.empty((len(points) * count, 3), np.float32)
    for i in range(len(points)):
        n = normals[i]
        frame = _frame(n[0], n[1], n[2])
        for k in range(count):
            out = i * count + k
            for d in range(3):
                origins[out, d] = points[i, d] + lift[i] * n[d]
            jitter_u, jitter_v = _uniforms(key, nodes[i], k, 0)
            _store_direction(directions, out, k, per_axis, jitter_u, jitter_v, n, frame)
    return origins, directions


def stream_key(seed: int, *identity: int) -> np.uint64:
    """The 64-bit key of a random stream from the bake's seed and what the stream is for."""
    return np.uint64(np.random.SeedSequence([seed, *identity]).generate_state(1, np.uint64)[0])
