"""Rows of an integer array told apart: np.unique(axis=0) at the speed of a lexsort.

np.unique with axis=0 sorts the rows as opaque records; on the 360k five-column keys of
a 30k-patch room's shading nodes that took 1.5 s, a sort by columns 0.3 s.
"""

from __future__ import annotations

import numpy as np


def unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows of an (n, d) array in lexicographic order, and each row's index
    among them, (n,): what np.unique(rows, axis=0, return_inverse=True) returns."""
    if len(rows) == 0:
        return rows[:0], np.zeros(0, np.int64)
    order = np.lexsort(rows.T[::-1])
    ordered = rows[order]
    starts = np.ones(len(rows), bool)
    starts[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    inverse = np.empty(len(rows), np.int64)
    inverse[order] = np.cumsum(starts) - 1
    return ordered[starts], inverse
