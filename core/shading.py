"""From patch radiosity to smooth radiance at shading nodes and at the scene's corners."""

from __future__ import annotations

import numpy as np

from .patches import Patches


def radiance(radiosity: np.ndarray) -> np.ndarray:
    """Outgoing radiance of a Lambertian patch, L = B / π (Cycles' units), (n, 3)."""
    return radiosity / np.pi


def node_values(patches: Patches, values: np.ndarray) -> np.ndarray:
    """Area-weighted mean of per-patch values at each shading node.

    Nodes are shared only within one surface and side, so creases and the two sides
    of a face never blur into each other.

    Parameters
    ----------
    values : (p, 3) float64

    Returns
    -------
    (q, 3) float64
    """
    slots = _distinct_slots(patches)
    weight = np.where(slots, patches.areas[:, None], 0.0)          # (p, 4)
    q = len(patches.node_positions)
    total_weight = np.bincount(patches.nodes.ravel(), weight.ravel(), minlength=q)
    result = np.empty((q, values.shape[1]))
    for band in range(values.shape[1]):
        result[:, band] = np.bincount(patches.nodes.ravel(), (weight * values[:, band, None]).ravel(),
                                      minlength=q)
    return result / np.maximum(total_weight, 1e-300)[:, None]


def corner_values(patches: Patches, nodes: np.ndarray) -> np.ndarray:
    """Node values at the scene's face corners (front side); zero at skipped faces, (c, 3)."""
    known = patches.corner_nodes >= 0
    return np.where(known[:, None], nodes[np.maximum(patches.corner_nodes, 0)], 0.0)


def _distinct_slots(patches: Patches) -> np.ndarray:
    """(p, 4) bool: the corner slots that are real corners (a triangle's repeat is not)."""
    slots = np.ones(patches.nodes.shape, bool)
    slots[patches.is_triangle, 3] = False
    return slots
