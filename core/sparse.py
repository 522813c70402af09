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
from scipy.sparse import csr_array

from .formfactors import RAY_CHUNK, FormFactorSettings, hemisphere_rays
from .geometry import PatchGeometry
from .sampling import job_rng

# Bytes per stored entry: a float32 value and an int32 column.
ENTRY_BYTES = 8


@dataclass(frozen=True)
class SparseBlock:
    """Rows ``start:stop`` of F in compressed-row form, and each row's escaping share.

    Attributes
    ----------
    start, stop : int, the rows
    size : int, n, the number of columns (patches)
    indptr : (stop - start + 1,) int64, row r's entries are ``indptr[r]:indptr[r + 1]``
    indices : (e,) int32, columns, ascending within a row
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
        """Rows of F·X for X (n, k), (r, k) float64 (scipy's row loop: the same bits anywhere)."""
        rows = csr_array((self.values.astype(np.float64), self.indices, self.indptr),
                         shape=(self.stop - self.start, self.size))
        return np.asarray(rows @ vectors)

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
    rng = job_rng(settings.seed, start, stop, 7)
    before = geometry.tracer.rays_cast
    per_axis = max(1, int(round(np.sqrt(settings.rays))))
    count = per_axis * per_axis
    rows = np.arange(start, stop)
    chunk_rows = max(1, RAY_CHUNK // count)
    indptr = [np.zeros(1, np.int64)]
    indices, values, escape = [], [], []
    for lo in range(0, len(rows), chunk_rows):
        part = rows[lo:lo + chunk_rows]
        origins, directions = hemisphere_rays(geometry, part, per_axis, rng)
        hits = geometry.tracer.first_hits(origins, directions)
        landed = geometry.hit_patches(directions, hits)
        local = np.repeat(np.arange(len(part)), count)
        on = landed >= 0
        keys, tally = np.unique(local[on] * n + landed[on], return_counts=True)
        per_row = np.bincount(keys // n, minlength=len(part))
        indptr.append(indptr[-1][-1] + np.cumsum(per_row))
        indices.append((keys % n).astype(np.int32))
        values.append((tally / count).astype(np.float32))
        escape.append(np.bincount(local[hits < 0], minlength=len(part)) / count)
    return SparseBlock(start, stop, n, np.concatenate(indptr), _join(indices, np.int32),
                       _join(values, np.float32), np.concatenate(escape).astype(np.float32),
                       geometry.tracer.rays_cast - before)


def _join(parts: list, dtype) -> np.ndarray:
    return np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros(0, dtype)


def estimated_bytes(patch_count: int, settings: FormFactorSettings) -> int:
    """An upper bound on the bytes F takes: one entry per ray, plus row pointers."""
    rays = max(1, int(round(np.sqrt(settings.rays)))) ** 2
    return patch_count * (rays * ENTRY_BYTES + 8 + 4)
