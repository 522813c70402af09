"""Light-transport methods by name, what each needs in memory, and the automatic choice.

``dense`` is the paper's full matrix F (n² entries; LU, Jacobi, Gauss–Seidel or
progressive shooting), the oracle for small scenes. ``sparse`` samples each row of F with
cosine-weighted rays and keeps only the entries that rays found (n·rays at most), solved
by Jacobi sweeps next to the rows: memory and time grow about linearly with the scene.
Both keep F, so a re-solve after a colour, emission or lamp change needs no new rays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Callable

from .bright import MOST as BRIGHT_PATCHES
from .errors import SceneError
from .formfactors import FormFactorSettings
from .sparse import estimated_bytes

if TYPE_CHECKING:
    from .render import RenderSize

METHODS = ("dense", "sparse")
CHOICES = ("auto",) + METHODS
# Bytes per entry of dense F at the solve, the dense bake's peak, by solver (tracemalloc
# of bench/memory.py, 2026-12-18: 4224 patches measured 20.7, 5.2, 16.2 and 16.3): float32
# F's blocks (4), and LU's float64 system I − ρF of each band solved at once (16 each, one
# band per thread: the system and the copy numpy's gesv factorises, which tracemalloc does
# not see; scipy's in-place getrf needed 8, docs/packaging.md), Jacobi's products a block
# at a time (~1), the sequential solvers' assembled float32 F (4) and its float64 copy or
# transpose (8).
DENSE_BYTES_PER_ENTRY = {"jacobi": 5, "gauss_seidel": 17, "progressive": 17}
LU_BAND_BYTES_PER_ENTRY = 16
# Bytes per patch besides F (patch and node arrays, the Embree scene, gather and
# direct-light temporaries: an upper bound from /usr/bin/time -v of bench/scale.py), and
# what any bake holds whatever its size: 12 MiB since the contour integral runs compiled
# (core/contour.py; its numpy chunks held ~9 MiB more, and tests/core/test_memory.py's
# dense Cornell bakes peak at 72 MiB with LU and 17 MiB with Jacobi).
PATCH_BYTES = 4096
FIXED_BYTES = 12 << 20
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
    render : bytes of them a camera render takes (0 without one)
    """

    method: str
    patches: int
    bytes: int
    budget: int
    reason: str
    render: int = 0

    def describe(self) -> str:
        render = f" (the render's {size_text(self.render)} included)" if self.render else ""
        return (f"{self.patches} patches, method {self.method} ({self.reason}): about "
                f"{size_text(self.bytes)}{render} of the {size_text(self.budget)} memory budget")


def dense_bytes_per_entry(solver: str | None = None, threads: int | None = None) -> float:
    """Peak bytes per entry of F of a dense bake solved by ``solver`` (LU by default) with
    ``threads`` jobs at once in this process (its usable cores by default)."""
    if solver in (None, "lu"):
        from .bake import usable_cores

        bands = min(3, threads or usable_cores())
        return 4 + LU_BAND_BYTES_PER_ENTRY * bands + 1
    return DENSE_BYTES_PER_ENTRY.get(solver, max(DENSE_BYTES_PER_ENTRY.values()))


def estimate(method: str, patch_count: float, settings: FormFactorSettings, gather_rays: int = 0,
             solver: str | None = None) -> int:
    """Peak bytes of a bake of ``patch_count`` patches by ``method`` (and, dense, ``solver``),
    with a final gather of ``gather_rays`` per node (about one node per patch; its rows
    are kept like F's, and beside them those of the brightest patches, core/bright.py)."""
    if method == "dense":
        matrix = dense_bytes_per_entry(solver) * float(patch_count) * float(patch_count)
    elif method == "sparse":
        matrix = estimated_bytes(patch_count, settings)
    else:
        raise SceneError(f"unknown light-transport method {method!r}: use one of {', '.join(CHOICES)}")
    # The gather's rows, each node's point, and its float32 row of the brightest patches' light.
    gather = (estimated_bytes(patch_count, replace(settings, rays=gather_rays))
              + (24 + 4 * BRIGHT_PATCHES) * patch_count if gather_rays else 0)
    return _whole(matrix + gather + PATCH_BYTES * patch_count + FIXED_BYTES)


def least_bytes(patch_count: float) -> int:
    """What any bake of ``patch_count`` patches holds whatever its method: the patch arrays
    and what every bake holds (the guard before subdivision, core/patches.py)."""
    return _whole(PATCH_BYTES * patch_count + FIXED_BYTES)


def elements(patch_count: float, refine_passes: int = 0, element_budget: int | None = None) -> float:
    """The most elements a bake that starts from ``patch_count`` patches holds: adaptive
    refinement splits patches up to its element budget, 4× the initial patches unless
    given (core/bake.py)."""
    if refine_passes <= 0:
        return patch_count
    return max(patch_count, element_budget or 4 * patch_count)


def least_patch_size(count_at: Callable[[float], float], fits: Callable[[float], bool],
                     patch_size: float) -> float | None:
    """The smallest patch size above ``patch_size`` at which ``count_at(size)`` patches
    ``fits``, to two significant digits rounded up; None when even one patch a face does not.

    ``count_at`` never grows with the size, and stops falling once every face is one patch
    (a side longer than the size always has fewer pieces at twice the size), so stepping
    up finds that floor, and bisection (in log space) the size between.
    """
    patch_size = max(patch_size, 1e-300)
    low, high = patch_size, patch_size
    count = count_at(high)
    while not fits(count):
        low, high = high, high * 16
        larger = count_at(high)
        if larger == count and math.isfinite(count):
            return None                       # every face is one patch already
        count = larger
    if high == patch_size:
        return patch_size
    for _ in range(60):
        middle = math.sqrt(low * high)
        if fits(count_at(middle)):
            high = middle
        else:
            low = middle
    digits = 10 ** (math.floor(math.log10(high)) - 1)
    return math.ceil(high / digits) * digits


def default_budget() -> int:
    """Half the memory this machine has free now."""
    import psutil

    return int(0.5 * psutil.virtual_memory().available)


def plan(method: str, patch_count: float, settings: FormFactorSettings, budget: int | None = None,
         gather_rays: int = 0, solver: str | None = None, *, refine_passes: int = 0,
         element_budget: int | None = None, render: RenderSize | None = None,
         count_at: Callable[[float], float] | None = None, patch_size: float | None = None) -> Plan:
    """Pick the method (for "auto") and refuse a bake that would not fit the budget.

    The estimate is of the most elements the bake may hold (``refine_passes`` rounds of
    refinement grow it to ``element_budget``, see :func:`elements`), plus a camera
    ``render`` made while the bake's arrays are still held. Given ``count_at`` (the patches
    at a patch size, in the unit of ``patch_size``, the one asked for), a refusal names
    the smallest patch size that fits.

    Raises SceneError before any work, with the estimate and what to change.
    """
    if method not in CHOICES:
        raise SceneError(f"unknown light-transport method {method!r}: use one of {', '.join(CHOICES)}")
    budget = default_budget() if budget is None else int(budget)
    most = elements(patch_count, refine_passes, element_budget)
    if method == "auto":
        dense = estimate("dense", most, settings, gather_rays, solver)
        if patch_count <= AUTO_DENSE_PATCHES and dense <= budget:
            method, reason = "dense", f"auto: at most {AUTO_DENSE_PATCHES} patches"
        else:
            method, reason = "sparse", "auto"
    else:
        reason = "as asked"

    def needed_at(count: float) -> int:
        return estimate(method, elements(count, refine_passes, element_budget), settings, gather_rays, solver)

    needed = needed_at(patch_count)
    refined = f" (refined up to {count_text(most)} elements)" if most > patch_count else ""
    if needed > budget:
        sparse = "use --method sparse, " if method == "dense" else ""
        more = "raise --memory-budget if the machine has the memory"
        if count_at is None:
            fix = f"{sparse or 'lower the rays per patch, '}raise --patch-size, or {more}"
        else:
            least = least_patch_size(count_at, lambda n: needed_at(n) <= budget, patch_size)
            fix = (f"even one patch a face is more: {sparse}{more}" if least is None
                   else f"{sparse}raise --patch-size to at least {least:g}, or {more}")
        raise SceneError(f"{count_text(patch_count)} patches by the {method} method need about "
                         f"{size_text(needed)}{refined}, more than the memory budget of {size_text(budget)}: "
                         f"{fix}")
    shown = 0
    if render is not None:
        shown = render.bytes()
        if needed + shown > budget:
            fits = render.largest_fitting(budget - needed)
            fix = ("lower --resolution" if fits is None else
                   f"render at most {fits[0]}x{fits[1]} (--resolution {fits[0]}x{fits[1]})")
            raise SceneError(f"a {render.width}x{render.height} render at {render.aa}x{render.aa} samples a "
                             f"pixel needs about {size_text(shown)} on top of the bake's {size_text(needed)}, "
                             f"more than the memory budget of {size_text(budget)}: {fix}, or raise "
                             "--memory-budget if the machine has the memory")
    return Plan(method, int(patch_count), needed + shown, budget, reason, shown)


def count_text(count: float) -> str:
    """A patch count for a message: whole below a quadrillion, else in powers of ten."""
    if not math.isfinite(count):
        return "more than 1e+308"
    return str(int(count)) if count < 1e15 else f"{count:.2g}"


def _whole(size: float) -> int:
    """Bytes as an int, finite even for a count no machine could hold."""
    return int(min(size, 2.0 ** 120))


def size_text(size: int) -> str:
    """Bytes for a message: MiB, GiB or TiB."""
    if size >= 2**40:
        tebibytes = size / 2**40
        return f"{tebibytes:,.1f} TiB" if tebibytes < 1e5 else f"{tebibytes:.2g} TiB"
    return f"{size / 2**30:.2f} GiB" if size >= 2**28 else f"{size / 2**20:.0f} MiB"
