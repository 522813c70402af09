"""The form-factor matrix as row blocks that stay where they were computed.

A runner keeps each block where its job ran (an array here, a Dask future on a farm);
products with radiosity vectors run next to the blocks, so only (n, 3) vectors travel.
Every product is taken block by block, with the same boundaries whatever runs it, so
the bits do not depend on where or how many.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from .formfactors import FormFactorBlock, assemble


def one_blas_thread(job):
    """Run a job with one BLAS thread, here as on every worker: LAPACK's results depend
    on its thread count, and a bake's bits must not."""
    @functools.wraps(job)  # keeps the job's qualified name, so it pickles by reference
    def limited(*args):
        with threadpool_limits(limits=1, user_api="blas"):
            return job(*args)
    return limited


@one_blas_thread
def block_product(vectors: np.ndarray, *blocks) -> list[np.ndarray]:
    """Job: rows of F·X for each of some blocks (dense or sparse), (r, 3) float64 each.

    A block's rows come out the same whichever blocks share its job."""
    return [block.product(vectors) for block in blocks]


def block_points(block) -> tuple[int, int, np.ndarray]:
    """Job: where a gather block's nodes gathered: rows and points (r, 3)."""
    return block.start, block.stop, block.points


def block_summary(block: FormFactorBlock) -> tuple[int, int, np.ndarray, int]:
    """Job: what the client needs of a block without its matrix: rows, escape, rays."""
    return block.start, block.stop, block.escape, block.rays


@one_blas_thread
def solve_on_one_worker(method: str, rho: np.ndarray, emitted: np.ndarray, areas: np.ndarray,
                        tolerance: float, *blocks: FormFactorBlock):
    """Job: the whole system where the blocks meet (sequential solvers need all of F)."""
    from . import solvers

    return solvers.solve(method, assemble(blocks, len(rho))[0], rho, emitted, areas, tolerance)


@one_blas_thread
def solve_band_lu(rho: np.ndarray, emitted: np.ndarray, *blocks: FormFactorBlock) -> np.ndarray:
    """Job: one colour band by LU, (n,) float64 (the paper's one job per band)."""
    from .solvers import lu_solve_system

    system = np.zeros((len(rho), len(rho)))      # I − ρF, straight from the blocks: no copy of F
    for block in blocks:
        system[block.start:block.stop] = -rho[block.start:block.stop, None] * block.matrix
    system[np.diag_indices(len(rho))] += 1.0
    return lu_solve_system(system, emitted)


@dataclass
class BlockMatrix:
    """F held as row-block handles by a runner.

    Attributes
    ----------
    run : the runner holding the blocks (``keep``, ``fetch``, ``release``, and calls)
    handles : one per block, in row order
    size : n, the number of patches
    """

    run: object
    handles: list
    size: int

    def product(self, vectors: np.ndarray) -> np.ndarray:
        """F·X for X (n, 3), one job where each group of blocks lives; (n, 3) float64."""
        groups = self.run.groups(self.handles)
        parts = self.run(block_product, [(vectors, *(self.handles[i] for i in group)) for group in groups])
        rows = [None] * len(self.handles)
        for group, products in zip(groups, parts):
            for i, product in zip(group, products):
                rows[i] = product
        return np.concatenate(rows, axis=0) if rows else np.zeros((0, vectors.shape[1]))

    def near(self) -> BlockMatrix:
        """This matrix with its blocks in this process when its runner says they are cheap
        to bring here (``run.near``: a farm on this machine, one copy over loopback); else
        itself. A solver that sweeps F many times then makes no farm round trip a sweep.
        The bake's plan counts F in this process's memory, so the copy fits its budget."""
        from .bake import run_here

        if self.run is run_here or not getattr(self.run, "near", False):
            return self
        return BlockMatrix(run_here, self.run.fetch(self.handles), self.size)

    def summaries(self) -> tuple[np.ndarray, int]:
        """The escape fractions (n,) float32 and the rays cast, gathered without F."""
        escape = np.zeros(self.size, np.float32)
        rays = 0
        for start, stop, part, count in self.run(block_summary, [(h,) for h in self.handles]):
            escape[start:stop] = part
            rays += count
        return escape, rays

    def blocks(self):
        """F's blocks, fetched one at a time (for streaming into the cache)."""
        for handle in self.handles:
            yield self.run.fetch([handle])[0]

    def row_blocks(self):
        """F's rows as dense blocks, fetched one at a time."""
        for block in self.blocks():
            yield block.matrix

    def dense(self) -> np.ndarray:
        """All of F, (n, n) float32, fetched here (tests, reciprocity, small scenes)."""
        return assemble(self.run.fetch(self.handles), self.size)[0]

    def release(self) -> None:
        self.run.release(self.handles)
        self.handles = []


def solve(method: str, matrix: BlockMatrix, rho: np.ndarray, emitted: np.ndarray, areas: np.ndarray,
          tolerance: float, on_sweep=None):
    """Solve B = E + ρ·F·B with F in blocks: Jacobi next to the blocks (only B travels),
    LU as one job per colour band, the sequential methods as one job where F is gathered.
    ``on_sweep(k, F·B)`` is called after each Jacobi sweep (see ``solvers.jacobi``)."""
    from . import solvers

    if method not in solvers.METHODS:
        solvers.solve(method, np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((0, 3)))  # names the valid ones
    run = matrix.run
    if method == "jacobi":
        matrix = matrix.near()
        B, iterations = solvers.jacobi(matrix.product, rho, emitted, tolerance, on_sweep=on_sweep)
    elif method == "lu":
        bands = run(solve_band_lu, [(rho[:, band], emitted[:, band], *matrix.handles) for band in range(3)])
        B, iterations = np.stack(bands, axis=1), 1
    else:
        found = run(solve_on_one_worker, [(method, rho, emitted, areas, tolerance, *matrix.handles)])[0]
        B, iterations = found.radiosity, found.iterations
    scale = max(float(np.abs(B).max(initial=0.0)), 1e-300)
    residual = float(np.abs(emitted + rho * matrix.product(B) - B).max(initial=0.0) / scale)
    return solvers.checked(solvers.Solution(B, method, iterations, residual), tolerance)
