"""Pairs of faces whose bounds come within a distance of each other: the contacts' broad phase.

A sweep along one direction, in numpy: boxes sorted by the low end of their shadow on it,
each paired with the boxes that start before its high end (plus the distance), then kept
where they meet on all three axes. The direction is the one of a few that makes the
fewest pairs: a room's walls are flat across one axis each, and sweeping along that axis
would pair every face of a wall with every other (840k pairs for a wall of 36 × 36 faces);
along a direction askew to every axis the faces of any flat grid spread out (about 36 a
face). Pairs are made a chunk at a time so that memory stays bounded.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

# Candidate pairs made at once (a few arrays of this many int64).
CHUNK_PAIRS = 1 << 21
# The directions tried: the axes, and two askew to all three (no simple ratio between
# their components, so no grid of faces lines up along them).
DIRECTIONS = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0],
                       [1.0, 1.618034, 2.414214], [-2.236068, 1.0, 1.732051]])


def near_pairs(lows: np.ndarray, highs: np.ndarray, distance: float, group: np.ndarray | None = None,
               progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (i, j), i ≠ j once each, of boxes (n, 3) no farther apart than ``distance``
    along each axis, and of one ``group`` (n,) int if given; ``progress(done, total)``
    hears how many boxes were swept."""
    n = len(lows)
    if n < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if group is not None:
        # Each group moved apart from the others along every axis, so none meets another.
        span = float(np.ptp(np.concatenate([lows, highs]), axis=0).max()) + 2 * distance + 1.0
        shift = (np.unique(group, return_inverse=True)[1].reshape(-1) * span)[:, None]
        lows, highs = lows + shift, highs + shift
    best = None
    for direction in DIRECTIONS / np.linalg.norm(DIRECTIONS, axis=1)[:, None]:
        # A box's shadow on the direction; boxes within ``distance`` on every axis have
        # shadows within ``distance`` times the direction's 1-norm.
        low = np.minimum(lows * direction, highs * direction).sum(axis=1)
        high = np.maximum(lows * direction, highs * direction).sum(axis=1)
        order = np.argsort(low, kind="stable")
        ends = np.searchsorted(low[order], high[order] + distance * np.abs(direction).sum(), "right")
        counts = np.maximum(ends - np.arange(1, n + 1), 0)
        total = int(counts.sum())
        if best is None or total < best[0]:
            best = (total, order, counts)
    _, order, counts = best
    found_i, found_j = [], []
    cumulative = np.cumsum(counts)
    start = 0
    while start < n:
        # As many swept boxes as make about CHUNK_PAIRS pairs (at least one).
        stop = max(start + 1, int(np.searchsorted(cumulative, cumulative[start] - counts[start] + CHUNK_PAIRS,
                                                   "right")))
        stop = min(stop, n)
        chunk = counts[start:stop]
        rank = np.repeat(np.arange(start, stop), chunk)
        partner = rank + 1 + np.arange(int(chunk.sum())) - np.repeat(np.cumsum(chunk) - chunk, chunk)
        i, j = order[rank], order[partner]
        meets = np.all((lows[j] <= highs[i] + distance) & (highs[j] >= lows[i] - distance), axis=1)
        found_i.append(i[meets])
        found_j.append(j[meets])
        if progress is not None:
            progress(stop, n)
        start = stop
    return np.concatenate(found_i), np.concatenate(found_j)


def segments_of(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For runs of ``counts`` items laid end to end: each run's start, and each item's place in its run."""
    starts = np.cumsum(counts) - counts
    return starts, np.arange(int(counts.sum())) - np.repeat(starts, counts)
