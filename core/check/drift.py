"""How far a bake drifted from its baseline: each object's mean radiance per band, and the
render per pixel and per block of an 8×8 grid, each change against its limit."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import GoralError
from .tolerances import Tolerances

GRID = 8                       # the render is cut into GRID×GRID blocks whose means are compared
BANDS = ("R", "G", "B")
# Relative changes are taken against at least this fraction of a typical value (the median
# object band; the render's mean pixel): a band an object hardly reflects, or a pixel that
# is almost black, would otherwise turn a noise of 1e-6 into a change of 100 %.
OBJECT_FLOOR = 1e-3
PIXEL_FLOOR = 0.05
RENDER = "render"              # the test name of the image


@dataclass(frozen=True)
class Measure:
    """One compared value: an object's band, or one of the render's two measures.

    ``change`` is relative: signed for an object's band (after against before); for the
    render the mean relative L1 difference over pixels (``pixels``) or over the blocks
    of an 8×8 grid (``blocks``). ``before`` and ``after`` are the values compared: the
    band's mean radiance, or the render's mean."""

    test: str                  # an object's key, or RENDER
    band: str                  # "R", "G", "B", or "pixels", "blocks"
    before: float
    after: float
    change: float
    limit: float

    @property
    def drifted(self) -> bool:
        return not abs(self.change) <= self.limit          # NaN drifts too

    @property
    def change_text(self) -> str:
        """The change in percent: signed for a band, whose direction says something."""
        return f"{100 * self.change:{'+' if self.band in BANDS else ''}.2f} %"

    @property
    def closeness(self) -> float:
        """How much of its limit the change takes (1 at the limit)."""
        return math.inf if not math.isfinite(self.change) else abs(self.change) / self.limit


def compare_objects(before: dict[str, np.ndarray], after: dict[str, np.ndarray],
                    limits: Tolerances) -> list[Measure]:
    """Each object's mean radiance, band by band; both dicts hold the same keys, (3,) each."""
    typical = np.median(np.abs(np.concatenate([before[name] for name in before])))
    floor = max(OBJECT_FLOOR * float(typical), 1e-12)
    measures = []
    for name, old in before.items():
        new = after[name]
        for band, was, now in zip(BANDS, old, new):
            change = (now - was) / max(abs(was), floor)
            measures.append(Measure(name, band, float(was), float(now), float(change), limits.of(name)))
    return measures


def compare_renders(before: np.ndarray, after: np.ndarray, limits: Tolerances) -> tuple[list[Measure], np.ndarray]:
    """The render's change, as two means of the relative L1 difference: over its pixels,
    and over the blocks of an 8×8 grid, of their means. Noise between pixels cancels in a
    block's mean, so the second takes a tight limit and sees a change of the whole view
    (light, exposure, a material over much of it) that pixel noise would hide. Also
    returns the per-pixel relative difference, (h, w) float32, for the heat map.

    before, after : (h, w, 3) float32 linear RGB of the same size.
    """
    if before.shape != after.shape:
        raise GoralError(f"the render is {after.shape[1]}x{after.shape[0]} and the baseline's "
                         f"{before.shape[1]}x{before.shape[0]}: write a new baseline with --update")
    floor = max(PIXEL_FLOOR * float(np.abs(before).sum(axis=2).mean()), 1e-12)
    per_pixel = _relative_l1(before, after, floor)
    per_block = _relative_l1(block_means(before), block_means(after), floor)
    was, now = float(before.mean()), float(after.mean())
    measures = [Measure(RENDER, "pixels", was, now, float(per_pixel.mean()), limits.pixels),
                Measure(RENDER, "blocks", was, now, float(per_block.mean()), limits.blocks)]
    return measures, per_pixel.astype(np.float32)


def _relative_l1(before: np.ndarray, after: np.ndarray, floor: float) -> np.ndarray:
    """Σ|after − before| / (Σ|before| + floor) over the bands; a pixel that is not finite
    (NaN or infinite radiance) is an infinite change, never a pass."""
    change = np.abs(after.astype(np.float64) - before).sum(axis=-1) / (np.abs(before).sum(axis=-1) + floor)
    return np.where(np.isfinite(change), change, np.inf)


def block_means(image: np.ndarray, grid: int = GRID) -> np.ndarray:
    """Means of the blocks of a ``grid``×``grid`` cut of the image (fewer in an image
    smaller than that), (grid, grid, 3): each block is the same part of the view at any
    resolution, so a limit measured on small renders holds on large ones, whose blocks
    average more pixels."""
    height, width = image.shape[:2]
    rows = np.arange(min(grid, height)) * height // min(grid, height)
    columns = np.arange(min(grid, width)) * width // min(grid, width)
    sums = np.add.reduceat(np.add.reduceat(image.astype(np.float64), rows, axis=0), columns, axis=1)
    counts = np.outer(np.diff(np.append(rows, height)), np.diff(np.append(columns, width)))
    return sums / counts[..., None]


def table(measures: list[Measure]) -> str:
    """A plain-text table: object, band, before, after, change %, limit % and status."""
    rows = [("object", "band", "before", "after", "change", "limit", "status")]
    for m in measures:
        rows.append((m.test, m.band, f"{m.before:.5g}", f"{m.after:.5g}", m.change_text, f"{100 * m.limit:.3g} %",
                     "DRIFTED" if m.drifted else "ok"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    left = (True, True, False, False, False, False, True)        # names left, numbers right
    return "\n".join("  ".join(cell.ljust(w) if flush else cell.rjust(w) for cell, w, flush in zip(row, widths, left))
                     .rstrip() for row in rows)


def worst_of_each(measures: list[Measure]) -> dict[str, Measure]:
    """Per test (object or render), the measure nearest its limit (past it, if one is)."""
    worst: dict[str, Measure] = {}
    for m in measures:
        if m.test not in worst or m.closeness > worst[m.test].closeness:
            worst[m.test] = m
    return worst
