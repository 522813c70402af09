"""Stratified samples, cosine-weighted directions and per-job random streams."""

from __future__ import annotations

import numpy as np


def job_rng(seed: int, *identity: int) -> np.random.Generator:
    """A random stream that depends only on the bake's seed and the job's identity.

    Any worker, retry or worker count that runs the same job draws the same numbers.
    """
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, *identity])))


def _cells(per_axis: int) -> np.ndarray:
    i, j = np.meshgrid(np.arange(per_axis), np.arange(per_axis), indexing="ij")
    return np.stack([i.ravel(), j.ravel()], axis=1).astype(float)


def stratum_centres(per_axis: int) -> np.ndarray:
    """Centres of the per_axis × per_axis strata of the unit square, (per_axis², 2).

    Midpoint quadrature: for smooth integrands it beats jitter, which only adds noise.
    """
    return (_cells(per_axis) + 0.5) / per_axis


def stratified_square(count: int, per_axis: int, rng: np.random.Generator) -> np.ndarray:
    """Jittered per_axis × per_axis samples of the unit square, for ``count`` independent sets.

    Returns
    -------
    (count, per_axis**2, 2) float64 in [0, 1)
    """
    return (_cells(per_axis)[None] + rng.random((count, per_axis * per_axis, 2))) / per_axis


def shuffled_strata(count: int, per_axis: int, rng: np.random.Generator) -> np.ndarray:
    """Like :func:`stratified_square`, with the strata in a random order in each set.

    Pairing two such sets decorrelates them (positions and directions of hemisphere
    rays, say) while each stays stratified on its own.
    """
    samples = stratified_square(count, per_axis, rng)
    order = np.argsort(rng.random(samples.shape[:2]), axis=1)
    return np.take_along_axis(samples, order[..., None], axis=1)


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents per unit normal, forming right-handed frames (t, b, n)."""
    helper = np.where(np.abs(normals[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    tangent = np.cross(helper, normals)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    return tangent, np.cross(normals, tangent)


def cosine_directions(normals: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Cosine-weighted directions about each normal from unit-square samples.

    Uses Shirley's concentric disk map, which keeps strata compact, then lifts the
    disk onto the hemisphere (Malley's method).

    Parameters
    ----------
    normals : (k, 3) float64, unit; or (r, 1, 3), one normal for each row of uv
    uv : (k, 2) float64 in [0, 1); or (r, m, 2)

    Returns
    -------
    (k, 3) or (r, m, 3) float64, unit
    """
    a = 2 * uv[..., 0] - 1
    b = 2 * uv[..., 1] - 1
    first = np.abs(a) > np.abs(b)
    safe_a = np.where(a == 0, 1, a)
    safe_b = np.where(b == 0, 1, b)
    radius = np.where(first, a, b)
    angle = np.where(first, np.pi / 4 * (b / safe_a), np.pi / 2 - np.pi / 4 * (a / safe_b))
    x, y = radius * np.cos(angle), radius * np.sin(angle)
    z = np.sqrt(np.maximum(0.0, 1 - x * x - y * y))
    tangent, bitangent = (frame.reshape(normals.shape) for frame in tangent_frames(normals.reshape(-1, 3)))
    return x[..., None] * tangent + y[..., None] * bitangent + z[..., None] * normals
