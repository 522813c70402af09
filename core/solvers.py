"""Solvers of the radiosity system B = E + ρ·F·B, all three colour bands at once."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .errors import SceneError

Preview = Callable[[np.ndarray, int], None]


@dataclass(frozen=True)
class Solution:
    """Radiosity per patch and how the solver got there.

    Attributes
    ----------
    radiosity : (n, 3) float64, exitance W/m² per band
    method : str
    iterations : int, sweeps (jacobi, gauss_seidel), shots (progressive), 1 for lu
    residual : float, max |E + ρFB − B| / max |B|
    """

    radiosity: np.ndarray
    method: str
    iterations: int
    residual: float


def solve(method: str, form_factors: np.ndarray, rho: np.ndarray, emitted: np.ndarray,
          areas: np.ndarray | None = None, tolerance: float = 1e-6,
          max_iterations: int | None = None, preview: Preview | None = None) -> Solution:
    """Solve B = E + ρ·(F B) per band with the named method.

    Parameters
    ----------
    method : "lu", "jacobi", "gauss_seidel" or "progressive"
    form_factors : (n, n) float32 or float64, F[i, j] from i to j
    rho : (n, 3) float64, reflectance in 0..1
    emitted : (n, 3) float64, E: self-emitted plus directly reflected exitance
    areas : (n,) float64, patch areas; progressive shoots by power B·A (equal if None)
    tolerance : relative residual at which iterative methods stop
    max_iterations : cap on sweeps or shots (a default that scales with n if None)
    preview : called now and then by progressive with (B + ambient term, shots so far)
    """
    try:
        method_function = METHODS[method]
    except KeyError:
        raise SceneError(f"unknown solver {method!r}: use one of {', '.join(METHODS)}") from None
    n = len(rho)
    if np.shape(form_factors) != (n, n) or np.shape(emitted) != (n, 3) or np.shape(rho) != (n, 3):
        raise ValueError(f"F must be (n, n) and rho, E (n, 3); got {np.shape(form_factors)}, "
                         f"{np.shape(rho)}, {np.shape(emitted)}")
    F = np.asarray(form_factors)              # LU reads float32 F as it is; the others copy it
    areas = np.ones(n) if areas is None else np.asarray(areas, np.float64)
    B, iterations = method_function(F, rho, emitted, areas, tolerance, max_iterations, preview)
    return checked(Solution(B, method, iterations, residual(F, rho, emitted, B)), tolerance)


# A solution whose residual is more than this many times the tolerance did not converge
# (Jacobi's residual is its last change, so it ends below 1×; the others near it).
RESIDUAL_SLACK = 10.0
# LU's residual is a few ulps whatever the matrix; a reciprocal condition number below
# this says its digits mean nothing (1e-12 leaves ~4 of float64's 16).
MIN_RCOND = 1e-12
ESCAPE_HINT = ("the light has no steady state where surfaces reflect all of it and none escapes: lower the "
               "brightest reflectances below 1 (Base Color 0.95, say), or let light out of the scene")


# In a band where every patch keeps at least this share of the light it gathers (its row
# sum of ρF, ρ·(1 − escape)), light has no steady state within reach: ρF's spectral radius
# is no less than its smallest row sum (Perron–Frobenius), so LU finds I − ρF singular and
# the iterative solvers run to their limit short of the tolerance. Refused before any of it.
KEPT_LIMIT = 1.0 - 1e-6
BANDS = ("red", "green", "blue")


def check_steady_state(rho: np.ndarray, escape: np.ndarray) -> None:
    """Refuse, before the solve, a scene whose light cannot settle in some band (see KEPT_LIMIT)."""
    kept = np.asarray(rho, np.float64) * (1.0 - np.asarray(escape, np.float64))[:, None]
    if not len(kept):
        return
    for band in np.flatnonzero(kept.min(axis=0) >= KEPT_LIMIT):
        raise SceneError(f"every surface reflects all the {BANDS[band]} light it gathers, and none of it escapes "
                         f"the scene: {ESCAPE_HINT}")


def checked(solution: Solution, tolerance: float) -> Solution:
    """The solution, if it solves the system; a SceneError saying how it failed if not."""
    B = solution.radiosity
    if not np.isfinite(B).all():
        raise SceneError(f"the {solution.method} solve gave non-finite radiosity: {ESCAPE_HINT}")
    if B.min(initial=0.0) < -1e-9 * max(float(B.max(initial=0.0)), 1e-300):
        raise SceneError(f"the {solution.method} solve gave negative radiosity ({B.min():.3g}): {ESCAPE_HINT}")
    limit = 1e-9 if solution.method == "lu" else RESIDUAL_SLACK * tolerance
    if solution.residual > limit:
        raise SceneError(f"the {solution.method} solve did not converge: residual {solution.residual:.1e} after "
                         f"{solution.iterations} iterations (tolerance {tolerance:.0e}); {ESCAPE_HINT}")
    return solution


def lu_band(F: np.ndarray, rho: np.ndarray, emitted: np.ndarray) -> np.ndarray:
    """One band of (I − ρF)·B = E by LU, (n,) float64 (see ``lu_solve_system``)."""
    system = -rho[:, None] * F                    # a new float64 array, ours to overwrite
    system[np.diag_indices(len(rho))] += 1.0
    return lu_solve_system(system, emitted)


def lu_solve_system(system: np.ndarray, emitted: np.ndarray) -> np.ndarray:
    """Solve system·B = E by LU (numpy's LAPACK gesv, which factorises a copy of the
    float64 ``system``); refuses a system too close to singular for its answer to mean
    anything.

    The system is I − ρF with ρF ≥ 0, so while light settles its inverse is the series
    I + ρF + (ρF)² + … ≥ 0, and solving for the vector of ones as well (the same
    factorisation, one more column) gives R = (I − ρF)⁻¹·1 ≥ 1 whose largest entry is
    ‖(I − ρF)⁻¹‖∞ exactly: the condition number for free, where LAPACK's gecon estimates it.
    An entry below 1 says the series diverges: no steady state."""
    n = len(system)
    # ‖system‖∞, its largest row sum of |system|, a few rows at a time.
    norm = max((float(np.abs(system[lo:lo + RESIDUAL_ROWS]).sum(axis=1).max())
                for lo in range(0, n, RESIDUAL_ROWS)), default=0.0)
    if not n:
        return np.zeros(0)
    try:
        solved = np.linalg.solve(system, np.stack([emitted, np.ones(n)], axis=1))
    except np.linalg.LinAlgError:
        solved = np.full((n, 2), np.nan)
    reach = solved[:, 1]
    rcond = 1.0 / (norm * float(reach.max())) if np.isfinite(reach).all() and reach.min() >= 1.0 - 1e-9 else 0.0
    if not rcond >= MIN_RCOND:
        raise SceneError(f"the radiosity system is singular or nearly so (reciprocal condition number "
                         f"{rcond:.1e}): {ESCAPE_HINT}")
    return solved[:, 0]


# Rows turned to float64 at a time (the residual, the norm): F·B of a float32 F would
# otherwise make a float64 copy of all of it.
RESIDUAL_ROWS = 128


def residual(F: np.ndarray, rho: np.ndarray, emitted: np.ndarray, B: np.ndarray) -> float:
    """max |E + ρFB − B| / max |B| over all patches and bands."""
    scale = max(float(np.abs(B).max(initial=0.0)), 1e-300)
    worst = 0.0
    for lo in range(0, len(B), RESIDUAL_ROWS):
        rows = slice(lo, lo + RESIDUAL_ROWS)
        gathered = np.asarray(F[rows], np.float64) @ B
        worst = max(worst, float(np.abs(emitted[rows] + rho[rows] * gathered - B[rows]).max(initial=0.0)))
    return worst / scale


def _lu(F, rho, emitted, areas, tolerance, max_iterations, preview):
    """One LU factorisation and solve per band (LAPACK gesv), as in the paper."""
    B = np.empty_like(emitted)
    for band in range(3):
        B[:, band] = lu_band(F, rho[:, band], emitted[:, band])
    return B, 1


def _jacobi(F, rho, emitted, areas, tolerance, max_iterations, preview):
    return jacobi(np.asarray(F, np.float64).__matmul__, rho, emitted, tolerance, max_iterations)


def jacobi(product, rho, emitted, tolerance, max_iterations=None, on_sweep=None):
    """Jacobi sweeps B ← E + ρ·F·B, with F·X given as ``product(X)`` (so F may live elsewhere).

    Sweep k gathers light that has bounced k times; ``on_sweep(k, F·B)`` sees what it
    gathered (the light arriving at each patch so far), for a live preview."""
    B = emitted.copy()
    limit = max_iterations or 10_000
    for sweep in range(1, limit + 1):
        gathered = product(B)
        if on_sweep is not None:
            on_sweep(sweep, gathered)
        new = emitted + rho * gathered
        change = np.abs(new - B).max()
        B = new
        if change <= tolerance * max(np.abs(B).max(), 1e-300):
            return B, sweep
    return B, limit


def _gauss_seidel(F, rho, emitted, areas, tolerance, max_iterations, preview):
    F = np.asarray(F, np.float64)
    B = emitted.copy()
    limit = max_iterations or 10_000
    for sweep in range(1, limit + 1):
        change = 0.0
        for i in range(len(F)):
            value = emitted[i] + rho[i] * (F[i] @ B)
            change = max(change, float(np.abs(value - B[i]).max()))
            B[i] = value
        if change <= tolerance * max(np.abs(B).max(), 1e-300):
            return B, sweep
    return B, limit


def _progressive(F, rho, emitted, areas, tolerance, max_iterations, preview):
    """Cohen et al. 1988 shooting: the patch with most unshot power shoots first.

    Shooting from i adds ρ_j F_ji ΔB_i to every j, so the result is the solution of
    the same system the other methods solve. The invariant B − ρF(B − U) = E makes
    the residual ρ·F·U, so stopping on the unshot radiosity U bounds the residual.
    """
    n = len(F)
    columns = np.ascontiguousarray(F.T, np.float64)  # columns[i] = F[:, i], read once per shot
    B = emitted.copy()
    unshot = emitted.copy()
    limit = max_iterations or 500 * n + 1000
    report_every = max(1, n // 4)
    shots = 0
    while shots < limit:
        power = unshot.sum(axis=1) * areas
        i = int(np.argmax(power))
        if np.abs(unshot).max() <= tolerance * max(np.abs(B).max(), 1e-300):
            break
        gain = rho * columns[i][:, None] * unshot[i]
        unshot[i] = 0.0
        B += gain
        unshot += gain
        shots += 1
        if preview is not None and shots % report_every == 0:
            preview(B + rho * _ambient(unshot, rho, areas), shots)
    return B, shots


def _ambient(unshot, rho, weights):
    """Cohen's ambient term: unshot power spread evenly, reflected 1/(1 − ρ̄) times."""
    total = weights.sum()
    mean_rho = (rho * weights[:, None]).sum(axis=0) / total
    return (unshot * weights[:, None]).sum(axis=0) / total / np.maximum(1e-6, 1 - mean_rho)


METHODS = {"lu": _lu, "jacobi": _jacobi, "gauss_seidel": _gauss_seidel, "progressive": _progressive}
