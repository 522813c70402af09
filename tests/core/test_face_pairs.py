"""The contacts' broad phase: every pair of boxes within a distance, none more, each once."""

import numpy as np
import pytest

from goral.core import face_pairs


def brute_force(lows, highs, distance, group=None):
    found = set()
    for i in range(len(lows)):
        for j in range(i + 1, len(lows)):
            if group is not None and group[i] != group[j]:
                continue
            if np.all((lows[j] <= highs[i] + distance) & (highs[j] >= lows[i] - distance)):
                found.add((i, j))
    return found


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("grouped", [False, True])
def test_the_sweep_finds_the_pairs_brute_force_finds(seed, grouped, monkeypatch):
    monkeypatch.setattr(face_pairs, "CHUNK_PAIRS", 37)        # many chunks, some of one box
    rng = np.random.default_rng(seed)
    n = 150
    lows = rng.uniform(0, 10, (n, 3))
    # Flat boxes as faces are: each thin across one axis, like a room's walls and floor.
    sizes = rng.uniform(0, 2, (n, 3))
    sizes[np.arange(n), rng.integers(0, 3, n)] = 0.0
    highs = lows + sizes
    group = rng.integers(0, 3, n) if grouped else None
    i, j = face_pairs.near_pairs(lows, highs, 0.1, group)
    found = {(min(a, b), max(a, b)) for a, b in zip(i.tolist(), j.tolist())}
    assert len(found) == len(i)                               # each pair once
    assert found == brute_force(lows, highs, 0.1, group)


def test_a_wall_flat_across_the_sweep_is_swept_along_another_axis():
    # 400 faces of a wall at x = 0: along x every one meets every other.
    y, z = np.meshgrid(np.arange(20.0), np.arange(20.0))
    lows = np.stack([np.zeros(400), y.ravel(), z.ravel()], axis=1)
    i, j = face_pairs.near_pairs(lows, lows + [0.0, 1.0, 1.0], 0.0)
    assert len(i) == len(brute_force(lows, lows + [0.0, 1.0, 1.0], 0.0))
    assert len(i) < 4 * 400                                   # neighbours only: ≤ 4 each (8 around, halved)
