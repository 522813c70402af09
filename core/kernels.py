"""Compiled kernels (numba) for the ray stages' own work: making rays and tallying hits.

Embree traces fast; what numpy spent around it — stratified samples, the disk map, the
front/back test and the per-row tally — took 60 % of the sparse form-factor stage. These
kernels do that work in one pass each, in float32 where Embree reads it. Random numbers
come from a counter-based hash of (seed, stream, row, sample), so every ray is a pure
function of its identity: any block, worker or retry that makes it makes the same bits.

What keeps them near Embree's own speed (bench/methods.py): one hash per row and one
per pair of numbers, no library trigonometry (a short series on a quarter turn), selects
instead of branches where the choice is a coin toss, and no sorting in the tally. No
fast-math: plain IEEE arithmetic gives the same bits on every x86-64 and ARM worker.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# splitmix64's constants; the hash of a counter is a uniform 64-bit word.
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
# Taylor coefficients of cos (x^2 … x^10) and sin (x^3 … x^11).
_C2, _C4, _C6, _C8, _C10 = -1 / 2, 1 / 24, -1 / 720, 1 / 40320, -1 / 3628800
_S3, _S5, _S7, _S9, _S11 = -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800


@njit(cache=True, inline="always")
def _hash(x):
    x = x + _GOLDEN
    x = (x ^ (x >> np.uint64(30))) * _MIX1
    x = (x ^ (x >> np.uint64(27))) * _MIX2
    return x ^ (x >> np.uint64(31))


@njit(cache=True, inline="always")
def _row_key(key, row):
    """The stream of one row (patch or node) within the stream ``key``."""
    return _hash(key ^ _hash(np.uint64(row)))


@njit(cache=True, inline="always")
def _uniforms(row_key, sample, dim):
    """Two uniform numbers in [0, 1) for one ray's pair of dimensions ``dim``: the two
    32-bit halves of one hash of the ray's identity within its row."""
    h = _hash(row_key + np.uint64(sample * 4 + dim))
    scale = 1.0 / 4294967296.0
    return (h >> np.uint64(32)) * scale, (h & np.uint64(0xFFFFFFFF)) * scale


@njit(cache=True, inline="always")
def _cos_sin(angle):
    """cos and sin of |angle| <= π/4 by their Taylor series to the 10th and 11th power
    (error < 3e-10, far below float32's): Horner's rule on constant coefficients, no
    division and no library call."""
    a2 = angle * angle
    c = 1.0 + a2 * (_C2 + a2 * (_C4 + a2 * (_C6 + a2 * (_C8 + a2 * _C10))))
    s = angle * (1.0 + a2 * (_S3 + a2 * (_S5 + a2 * (_S7 + a2 * (_S9 + a2 * _S11)))))
    return c, s


@njit(cache=True, inline="always")
def _disk_to_hemisphere(u, v):
    """Shirley's concentric map of the unit square to the disk, lifted to a cosine-weighted
    direction (x, y, z) about +z.

    Its two wedges are φ = π/4·b/a and φ = π/2 − π/4·a/b; the second is the first with
    cos and sin swapped, so both take one angle within a quarter turn, chosen by selects.
    """
    a, b = 2.0 * u - 1.0, 2.0 * v - 1.0
    wide = abs(a) > abs(b)
    r = a if wide else b
    other = b if wide else a
    c, s = _cos_sin(np.pi / 4 * other / (r if r != 0.0 else 1.0))
    x = r * (c if wide else s)
    y = r * (s if wide else c)
    return x, y, np.sqrt(max(0.0, 1.0 - x * x - y * y))


@njit(cache=True, inline="always")
def _store_direction(directions, out, column, row, inverse, jitter_u, jitter_v, n, frame):
    """Write to ``directions[out]`` the cosine-weighted direction of a jittered point in
    stratum (column, row) of the unit square, cut ``1 / inverse`` times along each side,
    in the frame (t, b) about unit normal n."""
    u = (column + jitter_u) * inverse
    v = (row + jitter_v) * inverse
    x, y, z = _disk_to_hemisphere(u, v)
    tx, ty, tz, bx, by, bz = frame
    directions[out, 0] = x * tx + y * bx + z * n[0]
    directions[out, 1] = x * ty + y * by + z * n[1]
    directions[out, 2] = x * tz + y * bz + z * n[2]


@njit(cache=True, inline="always")
def _strata(per_axis):
    """Column and row of each of the per_axis² strata of the unit square, looked up rather
    than divided out for every ray."""
    count = per_axis * per_axis
    column, row = np.empty(count, np.int64), np.empty(count, np.int64)
    for k in range(count):
        column[k], row[k] = k // per_axis, k % per_axis
    return column, row


@njit(cache=True, inline="always")
def _lifted(point, lift, n):
    """``point`` moved ``lift`` along n, as a tuple."""
    return point[0] + lift * n[0], point[1] + lift * n[1], point[2] + lift * n[2]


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
    inverse = 1.0 / per_axis
    column, row = _strata(per_axis)
    for i in range(len(rows)):
        patch = rows[i]
        stream = _row_key(key, patch)
        for k in range(count):
            order[k] = k
        for k in range(count - 1, 0, -1):           # Fisher–Yates with the row's own numbers
            j = int(_uniforms(stream, k, 3)[0] * (k + 1))
            order[k], order[j] = order[j], order[k]
        n = (normals[patch, 0], normals[patch, 1], normals[patch, 2])
        frame = _frame(n[0], n[1], n[2])
        # The corners lifted off the patch (the weights sum to one), held as values.
        c, up = corners[patch], lift[i]
        p0, p1, p2, p3 = _lifted(c[0], up, n), _lifted(c[1], up, n), _lifted(c[2], up, n), _lifted(c[3], up, n)
        triangle = is_triangle[patch]
        for k in range(count):
            jitter_s, jitter_t = _uniforms(stream, k, 0)
            s = (column[k] + jitter_s) * inverse
            t = (row[k] + jitter_t) * inverse
            root = np.sqrt(s)                         # selects, not branches: the loop vectorises
            w0 = 1.0 - root if triangle else (1 - s) * (1 - t)
            w1 = root * (1.0 - t) if triangle else s * (1 - t)
            w2 = root * t if triangle else s * t
            w3 = 0.0 if triangle else (1 - s) * t
            out = i * count + k
            for d in range(3):
                origins[out, d] = w0 * p0[d] + w1 * p1[d] + w2 * p2[d] + w3 * p3[d]
            jitter_u, jitter_v = _uniforms(stream, k, 1)
            stratum = order[k]                        # divided out: a second lookup was slower
            _store_direction(directions, out, stratum // per_axis, stratum % per_axis, inverse,
                             jitter_u, jitter_v, n, frame)
    return origins, directions


@njit(cache=True, nogil=True)
def tally(hits, directions, triangle_patch, normals, twin, rows_count, per_row):
    """Rows of shares from the triangle each ray hit (Embree's primID, -1 for none).

    A ray landing on a face's front counts for that patch, one landing on its back for the
    back twin (nothing for a one-sided face). A row's columns come in the order its rays
    first reached them (the same on every run; sorting them cost as much as the tally).

    Returns
    -------
    indptr (r + 1,) int64, indices (e,) int32, values (e,) float32, escape (r,) float32,
    back (r,) float32: share of each row's rays that hit the back of a face
    """
    counts = np.zeros(len(normals), np.int32)       # rays of the current row per patch
    touched = np.empty(per_row, np.int64)
    indices = np.empty(rows_count * per_row, np.int32)
    values = np.empty(rows_count * per_row, np.float32)
    escape = np.empty(rows_count, np.float32)
    back = np.empty(rows_count, np.float32)
    indptr = np.zeros(rows_count + 1, np.int64)
    filled = 0
    for i in range(rows_count):
        seen = escaped = backs = 0
        for k in range(per_row):
            ray = i * per_row + k
            triangle = hits[ray]
            if triangle < 0:
                escaped += 1
                continue
            landed = triangle_patch[triangle]
            facing = (directions[ray, 0] * normals[landed, 0] + directions[ray, 1] * normals[landed, 1]
                      + directions[ray, 2] * normals[landed, 2])
            if facing >= 0:
                backs += 1
                landed = twin[landed]
                if landed < 0:
                    continue
            if counts[landed] == 0:
                touched[seen] = landed
                seen += 1
            counts[landed] += 1
        for k in range(seen):
            indices[filled] = touched[k]
            values[filled] = counts[touched[k]] / per_row
            counts[touched[k]] = 0
            filled += 1
        indptr[i + 1] = filled
        escape[i] = escaped / per_row
        back[i] = backs / per_row
    return indptr, indices[:filled].copy(), values[:filled].copy(), escape, back


@njit(cache=True, nogil=True)
def point_rays(points, normals, lift, nodes, per_axis, key):
    """Cosine-weighted rays from single points (the gather's nodes), stratified on the disk:
    origins and directions (r·per_axis², 3) float32. ``nodes`` key each point's stream."""
    count = per_axis * per_axis
    origins = np.empty((len(points) * count, 3), np.float32)
    directions = np.empty((len(points) * count, 3), np.float32)
    inverse = 1.0 / per_axis
    column, row = _strata(per_axis)
    for i in range(len(points)):
        stream = _row_key(key, nodes[i])
        n = (normals[i, 0], normals[i, 1], normals[i, 2])   # held, not re-read after each store
        frame = _frame(n[0], n[1], n[2])
        ox, oy, oz = (points[i, 0] + lift[i] * n[0], points[i, 1] + lift[i] * n[1],
                      points[i, 2] + lift[i] * n[2])
        for k in range(count):
            out = i * count + k
            origins[out, 0], origins[out, 1], origins[out, 2] = ox, oy, oz
            jitter_u, jitter_v = _uniforms(stream, k, 0)
            _store_direction(directions, out, column[k], row[k], inverse, jitter_u, jitter_v, n, frame)
    return origins, directions


def stream_key(seed: int, *identity: int) -> np.uint64:
    """The 64-bit key of a random stream from the bake's seed and what the stream is for."""
    return np.uint64(np.random.SeedSequence([seed, *identity]).generate_state(1, np.uint64)[0])


@njit(cache=True, nogil=True)
def rows_product(indptr, indices, values, vectors):
    """Rows of F·X for compressed rows of F: (r, k) float64 from float32 values, X (n, k) float64.

    Each row's sum runs over its entries in stored order, without fast-math, so the bits
    are the same on any machine; the values are widened one at a time, with no float64
    copy of the row block."""
    out = np.zeros((len(indptr) - 1, vectors.shape[1]))
    for row in range(len(indptr) - 1):
        for entry in range(indptr[row], indptr[row + 1]):
            value = np.float64(values[entry])
            column = indices[entry]
            for k in range(vectors.shape[1]):
                out[row, k] += value * vectors[column, k]
    return out
