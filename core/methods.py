"""Light-transport methods by name, what each needs in memory, and the automatic choice.

``dense`` is the paper's full matrix F (n² entries; LU, Jacobi, Gauss–Seidel or
progressive shooting), the oracle for small scenes. ``sparse`` samples each row of F with
cosine-weighted rays and keeps only the entries that rays found (n·rays at most), solved
by Jacobi sweeps next to the rows: memory and time grow about linearly with the scene.
Both keep F, so a re-solve after a colour, emission or lamp change needs no new rays.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from .errors import SceneError
from .formfactors import FormFactorSettings
from .sparse import estimated_bytes

METHODS = ("dense", "sparse")
CHOICES = ("auto",) + METHODS
# Bytes per entry of dense F at the solve, the dense bake's peak, by solver (tracemalloc
# of bench/memory.py, 2026-12-18: 4224 patches measured 20.7, 5.2, 16.2 and 16.3): float32
# F's blocks (4), and LU's float64 system I − ρF of each band solved at once (8 each, one
# band per thread, factorised in place), Jacobi's products a block at a time (~1), the
# sequential solvers' assembled float32 F (4) and its float64 copy or transpose (8).
DENSE_BYTES_PER_ENTRY = {"jacobi": 5, "gauss_seidel": 17, "progressive": 17}
LU_BAND_BYTES_PER_ENTRY = 8
# Bytes per patch besides F (patch and node arrays, the Embree scene, gather and
# direct-light temporaries: an upper bound from /usr/bin/time -v of bench/scale.py), and
# what any bake holds whatever its size.
PATCH_BYTES = 4096
FIXED_BYTES = 32 << 20
# Below this many patches the dense analytic F is exact and cheap enough (seconds) that
# auto prefers it; above it the sparse method is faster for the same error
# (docs/methods.md).
AUTO_DENSE_PATCHES = 0


@dataclass(frozen=True)
class Plan:
    """What a bake will do, decided before any work starts.

    Attributes
    ----------
    method : "dense" or "sparse"
    patches : int
    bytes : estimated peak memory
    budget : bytes allowed
    reason : why this method (auto), for the line printed before the bake
    """

    method: str
    patches: int
    bytes: int
    budget: int
    reason: str

    def describe(self) -> str:
        return (f"{self.patches} patches, method {self.method} ({self.reason}): about "
                f"{_gib(self.bytes)} of the {_gib(self.budget)} memory budget")


def dense_bytes_per_entry(solver: str | None = None, threads: int | None = None) -> float:
    """Peak bytes per entry of F of a dense bake solved by ``solver`` (LU by default) with
    ``threads`` jobs at once in this process (its usable cores by default)."""
    if solver in (None, "lu"):
        from .bake import usable_cores

        bands = min(3, threads or usable_cores())
        return 4 + LU_BAND_BYTES_PER_ENTRY * bands + 1
    return DENSE_BYTES_PER_ENTRY.get(solver, max(DENSE_BYTES_PER_ENTRY.values()))


def estimate(method: str, patch_count: int, settings: FormFactorSettings, gather_rays: int = 0,
             solver: str | None = None) -> int:
    """Peak bytes of a bake of ``patch_count`` patches by ``method`` (and, dense, ``solver``),
    with a final gather of ``gather_rays`` per node (about one node per patch; its rows
    are kept like F's)."""
    if method == "dense":
        matrix = int(dense_bytes_per_entry(solver) * patch_count ** 2)
    elif method == "sparse":
        matrix = estimated_bytes(patch_count, settings)
    else:
        raise SceneError(f"unknown light-transport method {method!r}: use one of {', '.join(CHOICES)}")
    gather = estimated_bytes(patch_count, replace(settings, rays=gather_rays)) + 24 * patch_count if gather_rays else 0
    return matrix + gather + PATCH_BYTES * patch_count + FIXED_BYTES


def default_budget() -> int:
    """Half the memory this machine has free now."""
    import psutil

    return int(0.5 * psutil.virtual_memory().available)


def plan(method: str, patch_count: int, settings: FormFactorSettings, budget: int | None = None,
         gather_rays: int = 0, solver: str | None = None) -> Plan:
    """Pick the method (for "auto") and refuse a bake that would not fit the budget.

    Raises SceneError before any work, with the estimate and what to change.
    """
    if method not in CHOICES:
        raise SceneError(f"unknown light-transport method {method!r}: use one of {', '.join(CHOICES)}")
    budget = default_budget() if budget is None else int(budget)
    if method == "auto":
        dense = estimate("dense", patch_count, settings, gather_rays, solver)
        if patch_count <= AUTO_DENSE_PATCHES and dense <= budget:
            method, reason = "dense", f"auto: at most {AUTO_DENSE_PATCHES} patches"
        else:
            method, reason = "sparse", "auto"
    else:
        reason = "as asked"
    needed = estimate(method, patch_count, settings, gather_rays, solver)
    if needed > budget:
        hint = ("use --method sparse, " if method == "dense" else "lower the rays per patch, ")
        raise SceneError(f"{patch_count} patches by the {method} method need about {_gib(needed)}, more "
                         f"than the memory budget of {_gib(budget)}: {hint}raise --patch-size, or raise "
                         "--memory-budget if the machine has the memory")
    return Plan(method, patch_count, needed, budget, reason)


def _gib(size: int) -> str:
    return f"{size / 2**30:.2f} GiB" if size >= 2**28 else f"{size / 2**20:.0f} MiB"
