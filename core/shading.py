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


def corner_values(patches: Patches, nodes: np.ndarray, back: np.ndarray | None = None) -> np.ndarray:
    """Node values at the scene's face corners, (c, 3): of the front side, or of the back
    at the corners ``back`` (c,) bool picks (where the face has one); zero at skipped faces."""
    chosen = patches.corner_nodes
    if back is not None and patches.back_corner_nodes is not None:
        chosen = np.where(back & (patches.back_corner_nodes >= 0), patches.back_corner_nodes, chosen)
    return np.where((chosen >= 0)[:, None], nodes[np.maximum(chosen, 0)], 0.0)


# An object is shown by the back of its faces when the backs gather this many times the
# light the fronts do: a room made from a cube, its normals out and its lamp inside, is lit
# on the backs only, and Cycles renders those (materials are two-sided). A colour
# attribute holds one value per corner, so one side per object is written; thin objects
# lit about equally on both sides keep their fronts, and so do emitters (their two sides
# shine alike; what they reflect is little beside it).
BACKLIT = 2.0


def backlit_objects(patches: Patches, object_of_face: np.ndarray | None, irradiance: np.ndarray) -> np.ndarray:
    """Ids of the objects that emit nothing and whose faces' backs gather over BACKLIT
    times the light their fronts do (all light arriving, area-weighted, summed over
    bands), (k,) int64."""
    if object_of_face is None or not (patches.side < 0).any():
        return np.zeros(0, np.int64)
    owner = object_of_face[patches.face]
    light = patches.areas * irradiance.sum(axis=1)
    count = int(object_of_face.max(initial=-1)) + 1
    front = np.bincount(owner[patches.side > 0], light[patches.side > 0], minlength=count)
    back = np.bincount(owner[patches.side < 0], light[patches.side < 0], minlength=count)
    emits = np.bincount(owner, patches.emission.max(axis=1), minlength=count) > 0
    return np.flatnonzero((back > BACKLIT * front) & ~emits)


def corners_of_objects(face_starts: np.ndarray, object_of_face: np.ndarray | None, objects: np.ndarray) -> np.ndarray:
    """(c,) bool: the corners of faces that belong to ``objects``."""
    if object_of_face is None or len(objects) == 0:
        return np.zeros(int(face_starts[-1]), bool)
    return np.repeat(np.isin(object_of_face, objects), np.diff(face_starts))


def _distinct_slots(patches: Patches) -> np.ndarray:
    """(p, 4) bool: the corner slots that are real corners (a triangle's repeat is not)."""
    slots = np.ones(patches.nodes.shape, bool)
    slots[patches.is_triangle, 3] = False
    return slots
