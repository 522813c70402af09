"""Form factors sampled by cosine-weighted rays and kept sparse: memory O(N·rays), not O(N²).

Each row of F is estimated from stratified cosine-weighted rays leaving stratified points
of its patch (Malley's method): F_ij is the share of i's rays that land on j. A row then
has at most as many entries as rays, whatever the scene's size, so F for a million
patches fits where the dense matrix of thirty thousand would not. Rows are computed in
blocks, one job each, with a random stream keyed by the block (the same bits on any
worker), and stay where they were made; products with radiosity vectors run beside them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels
from .formfactors import FormFactorSettings
from .geometry import PatchGeometry

# Bytes per stored entry: a float32 value and an int32 column.
ENTRY_BYTES = 8
# Rays given to Embree at once: over 10⁵ so a call's fixed cost vanishes, few enough
# (3 MiB of rays) to stay in cache. Results do not depend on it: rays are keyed by row.
RAY_BATCH = 1 << 17


@dataclass(frozen=True)
class SparseBlock:
    """Rows ``start:stop`` of F in compressed-row form, and each row's escaping share.

    Attributes
    ----------
    start, stop : int, the rows
    size : int, n, the number of columns (patches)
    indptr : (stop - start + 1,) int64, row r's entries are ``indptr[r]:indptr[r + 1]``
    indices : (e,) int32, columns (in the order the row's rays first reached them)
    values : (e,) float32, F[i, j]
    escape : (stop - start,) float32, share of the row's rays that reach the sky
    rays : int, rays cast to make the block
    """

    start: int
    stop: int
    size: int
    indptr: np.ndarray
    indices: np.ndarray
    values: np.ndarray
    escape: np.ndarray
    rays: int

    @property
    def nbytes(self) -> int:
        return self.indptr.nbytes + self.indices.nbytes + self.values.nbytes + self.escape.nbytes

    def product(self, vectors: np.ndarray) -> np.ndarray:
        """Rows of F·X for X (n, k), (r, k) float64 (a compiled row loop: the same bits anywhere)."""
        return kernels.rows_product(self.indptr, self.indices, self.values,
                                    np.ascontiguousarray(vectors, np.float64))

    @property
    def matrix(self) -> np.ndarray:
        """The rows as a dense (r, n) float32 array: for tests and small scenes only."""
        dense = np.zeros((self.stop - self.start, self.size), np.float32)
        row = np.repeat(np.arange(self.stop - self.start), np.diff(self.indptr))
        dense[row, self.indices] = self.values
        return dense


def compute_block(geometry: PatchGeometry, start: int, stop: int,
                  settings: FormFactorSettings) -> SparseBlock:
    """One job: rows ``start:stop`` of F from ``settings.rays`` rays per patch, sparse.

    A pure function of its inputs: the random stream is keyed by the seed and the rows.
    """
    n = len(geometry.patches)
    patches = geometry.patches
    key = kernels.stream_key(settings.seed, 7)
    before = geometry.tracer.rays_cast
    per_axis = max(1, int(round(np.sqrt(settings.rays))))
    count = per_axis * per_axis
    rows = np.arange(start, stop)
    chunk_rows = max(1, RAY_BATCH // count)
    parts = []
    for lo in range(0, len(rows), chunk_rows):
        part = rows[lo:lo + chunk_rows]
        origins, directions = kernels.patch_rays(patches.corners, patches.is_triangle, patches.normals,
                                                 geometry.lift(part), part, per_axis, key)
        hits = geometry.tracer.first_hits(origins, directions)
        parts.append(kernels.tally(hits, directions, geometry.triangle_patch, patches.normals, patches.twin,
                                   len(part), count))
    return joined(parts, start, n, geometry.tracer.rays_cast - before)


def joined(parts: list, start: int, columns: int, rays: int) -> SparseBlock:
    """One block from consecutive pieces of rows, each (indptr, indices, values, escape, …)."""
    indptr, indices, values, escape = stacked(parts)[:4]
    return SparseBlock(start, start + len(indptr) - 1, columns, indptr, indices, values, escape, rays)


def stacked(parts: list) -> tuple:
    """Consecutive pieces of rows, each (indptr, indices, values, then per-row arrays), as
    one such tuple."""
    offsets = np.cumsum([0] + [len(part[1]) for part in parts])
    indptr = np.concatenate([np.zeros(1, np.int64)] + [part[0][1:] + offset for part, offset in zip(parts, offsets)])
    return (indptr, *(np.concatenate([part[k] for part in parts]) for k in range(1, len(parts[0]))))


def estimated_bytes(patch_count: int, settings: FormFactorSettings) -> int:
    """An upper bound on the bytes F takes: one entry per ray, plus row pointers."""
    rays = max(1, int(round(np.sqrt(settings.rays)))) ** 2
    return patch_count * (rays * ENTRY_BYTES + 8 + 4)
