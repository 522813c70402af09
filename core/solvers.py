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
    F = np.asarray(form_factors, np.float64)
    areas = np.ones(n) if areas is None else np.asarray(areas, np.float64)
    B, iterations = method_function(F, rho, emitted, areas, tolerance, max_iterations, preview)
    return Solution(B, method, iterations, residual(F, rho, emitted, B))


def residual(F: np.ndarray, rho: np.ndarray, emitted: np.ndarray, B: np.ndarray) -> float:
    """max |E + ρFB − B| / max |B| over all patches and bands."""
    scale = max(float(np.abs(B).max(initial=0.0)), 1e-300)
    return float(np.abs(emitted + rho * (F @ B) - B).max(initial=0.0) / scale)


def _lu(F, rho, emitted, areas, tolerance, max_iterations, preview):
    """One LU factorisation and solve per band (LAPACK gesv), as in the paper."""
    n = len(F)
    B = np.empty_like(emitted)
    for band in range(3):
        system = -rho[:, band, None] * F
        system[np.diag_indices(n)] += 1.0
        B[:, band] = np.linalg.solve(system, emitted[:, band])
    return B, 1


def _jacobi(F, rho, emitted, areas, tolerance, max_iterations, preview):
    return jacobi(F.__matmul__, rho, emitted, tolerance, max_iterations)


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
    columns = np.ascontiguousarray(F.T)  # columns[i] = F[:, i], read once per shot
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
