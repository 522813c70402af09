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
# Bytes per entry of dense F in the worst stage: float32 F, the float64 system of one
# band and LAPACK's working copy of it (4 + 8 + 8), plus F assembled for the band job.
DENSE_BYTES_PER_ENTRY = 28
# Bytes per patch besides F: patch and node arrays, the Embree scene, gather and
# direct-light temporaries (an upper bound from /usr/bin/time -v of bench/scale.py).
PATCH_BYTES = 4096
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


def estimate(method: str, patch_count: int, settings: FormFactorSettings, gather_rays: int = 0) -> int:
    """Peak bytes of a bake of ``patch_count`` patches by ``method``, with a final gather of
    ``gather_rays`` per node (about one node per patch; its rows are kept like F's)."""
    if method == "dense":
        matrix = DENSE_BYTES_PER_ENTRY * patch_count ** 2
    elif method == "sparse":
        matrix = estimated_bytes(patch_count, settings)
    else:
        raise SceneError(f"unknown light-transport method {method!r}: use one of {', '.join(CHOICES)}")
    gather = estimated_bytes(patch_count, replace(settings, rays=gather_rays)) + 24 * patch_count if gather_rays else 0
    return matrix + gather + PATCH_BYTES * patch_count


def default_budget() -> int:
    """Half the memory this machine has free now."""
    import psutil

    return int(0.5 * psutil.virtual_memory().available)


def plan(method: str, patch_count: int, settings: FormFactorSettings, budget: int | None = None,
         gather_rays: int = 0) -> Plan:
    """Pick the method (for "auto") and refuse a bake that would not fit the budget.

    Raises SceneError before any work, with the estimate and what to change.
    """
    if method not in CHOICES:
        raise SceneError(f"unknown light-transport method {method!r}: use one of {', '.join(CHOICES)}")
    budget = default_budget() if budget is None else int(budget)
    if method == "auto":
        dense = estimate("dense", patch_count, settings, gather_rays)
        if patch_count <= AUTO_DENSE_PATCHES and dense <= budget:
            method, reason = "dense", f"auto: at most {AUTO_DENSE_PATCHES} patches"
        else:
            method, reason = "sparse", "auto"
    else:
        reason = "as asked"
    needed = estimate(method, patch_count, settings, gather_rays)
    if needed > budget:
        hint = ("use --method sparse, " if method == "dense" else "lower the rays per patch, ")
        raise SceneError(f"{patch_count} patches by the {method} method need about {_gib(needed)}, more "
                         f"than the memory budget of {_gib(budget)}: {hint}raise --patch-size, or raise "
                         "--memory-budget if the machine has the memory")
    return Plan(method, patch_count, needed, budget, reason)


def _gib(size: int) -> str:
    return f"{size / 2**30:.2f} GiB" if size >= 2**28 else f"{size / 2**20:.0f} MiB"
