"""Adaptive elements: patches split where the light across them varies, up to a budget.

After a solve, the light at each patch's corners (the final gather's nodes) says where
constant patches are too coarse: across a shadow edge, by a contact, near an emitter the
corners disagree. Those patches split 2×2 (quads into quads, triangles into triangles),
down to a minimum size, most varying first, until the element budget; the bake then runs
again on the finer elements. Faces with even light keep their patches.
"""

from __future__ import annotations

import numpy as np

from .patches import Patches, _grid_weights, _triangle_weights, _with_back_sides
from .scene import CheckedScene

# Luminance weights of linear Rec. 709 RGB.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
# Corners darker than this share of the scene's mean irradiance count as this dark: noise
# in a black corner is no reason to refine.
DARK = 0.02


def variation(patches: Patches, node_irradiance: np.ndarray) -> np.ndarray:
    """How much the light varies across each patch: (max − min) / mean over its corners, (p,).

    Parameters
    ----------
    node_irradiance : (q, 3) float64, the light at the shading nodes (H/π)
    """
    light = node_irradiance @ LUMINANCE
    floor = DARK * max(float(light.mean()), 1e-300)
    corners = light[patches.nodes]                                       # (p, 4); a triangle repeats one
    mean = np.maximum(corners.mean(axis=1), floor)
    spread = (corners.max(axis=1) - corners.min(axis=1)) / mean
    twin = patches.twin
    both = np.where(twin >= 0, np.maximum(spread, spread[np.maximum(twin, 0)]), spread)
    return both


def refine(checked: CheckedScene, patches: Patches, node_irradiance: np.ndarray, threshold: float,
           min_size: float, budget: int) -> Patches | None:
    """The patches with the most varying ones split 2×2, or None when none may split.

    A patch splits when its light varies by more than ``threshold`` and its longest edge
    is at least twice ``min_size``; most varying first, while the elements (both sides
    counted) stay within ``budget``.
    """
    front = np.flatnonzero(patches.side > 0)
    edges = np.linalg.norm(patches.corners - np.roll(patches.corners, -1, axis=1), axis=2).max(axis=1)
    score = variation(patches, node_irradiance)
    wanted = front[(score[front] > threshold) & (edges[front] >= 2 * min_size)]
    wanted = wanted[np.argsort(-score[wanted], kind="stable")]
    sides = np.where(patches.twin[wanted] >= 0, 2, 1)
    room = budget - len(patches)
    chosen = wanted[np.cumsum(3 * sides) <= room]
    if len(chosen) == 0:
        return None
    return split(checked, patches, chosen)


def split(checked: CheckedScene, patches: Patches, chosen: np.ndarray) -> Patches:
    """The front patches again, those in ``chosen`` as four children each, with back twins."""
    front = np.flatnonzero(patches.side > 0)
    pieces = np.concatenate([patches.corners, patches.uv, patches.colours], axis=2)   # (p, 4, 8)
    pieces_width = pieces.shape[2]
    keep = np.setdiff1d(front, chosen)
    parts, faces, triangles = [pieces[keep]], [patches.face[keep]], [patches.is_triangle[keep]]
    covered = [patches.covered[keep]]
    quads = chosen[~patches.is_triangle[chosen]]
    if len(quads):
        children = np.einsum("gck,fkd->fgcd", _grid_weights(2, 2), pieces[quads]).reshape(-1, 4, pieces_width)
        parts.append(children)
        faces.append(np.repeat(patches.face[quads], 4))
        triangles.append(np.zeros(len(children), bool))
        covered.append(np.repeat(patches.covered[quads], 4))
    tris = chosen[patches.is_triangle[chosen]]
    if len(tris):
        children = np.einsum("gck,fkd->fgcd", _triangle_weights(2), pieces[tris][:, :3])
        children = np.concatenate([children, children[:, :, 2:3]], axis=2).reshape(-1, 4, pieces_width)
        parts.append(children)
        faces.append(np.repeat(patches.face[tris], 4))
        triangles.append(np.ones(len(children), bool))
        covered.append(np.repeat(patches.covered[tris], 4))
    face = np.concatenate(faces)
    order = np.argsort(face, kind="stable")     # patches of a face together, as subdivide makes them
    return _with_back_sides(checked, np.concatenate(parts)[order], face[order], np.concatenate(triangles)[order],
                            np.concatenate(covered)[order])
