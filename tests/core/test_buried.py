"""Corners buried under another surface take no light, as Cycles bakes them."""

import numpy as np
import pytest

from goral.core import samples
from goral.core.bake import BakeSettings, bake
from goral.core.scene import Lamps, Scene

LAMP = (1.2, -1.5, 1.5)


def sunk_block(depth):
    """A floor, one-sided, and a 0.6 m block standing ``depth`` metres down into it, lit by a
    point lamp alone (no sky): under the floor nothing arrives."""
    floor = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], float)
    top = np.array([[-0.3, -0.3, 0.6], [0.3, -0.3, 0.6], [0.3, 0.3, 0.6], [-0.3, 0.3, 0.6]])
    block = [face - [0.0, 0.0, depth] for face in samples._block_faces(top)]
    lamps = Lamps.make([{"kind": "point", "position": LAMP, "power": (100.0,) * 3, "soft_falloff": False}])
    return Scene.from_polygons([floor, *block], rho=(0.6,) * 3, two_sided=False, lamps=lamps)


def test_block_corners_a_millimetre_under_the_floor_are_dark_and_those_above_it_lit():
    """Each side is one patch (0.6 m), its bottom corners 1 mm under the floor: the 2 % inset
    towards the patch's centre (1.5 mm up) took them above it, where the lamp and the lit
    floor reach (a Cycles vertex bake of two boxes sunk 1 mm: +6.6 % on the boxes). Cut
    where the floor meets them, the sides' open part keeps the lamp's light down to the
    floor line: what the render interpolates there is lit, not blended with the dark."""
    scene = sunk_block(0.001)
    result = bake(scene, BakeSettings(patch_size=0.6, method="sparse", gather_rays=64, tolerance=1e-9))
    starts, z = scene.face_starts, scene.vertices[scene.corner_vertices, 2]
    sides = np.arange(starts[2], starts[-1])                       # corners of the four sides
    under, over = sides[z[sides] < 0], sides[z[sides] > 0.5]
    assert len(under) == len(over) == 8
    assert np.all(result.corner_irradiance[under] == 0.0)
    # the top corners of the sides facing the lamp keep its light, I·cosθ / d² at least
    offset = np.asarray(LAMP) - scene.vertices[scene.corner_vertices[over]]
    normals = result.checked.normals[np.searchsorted(starts, over, side="right") - 1]
    cosine = np.einsum("kd,kd->k", offset, normals) / np.linalg.norm(offset, axis=1)
    facing = cosine > 0.1
    direct = 100.0 / (4 * np.pi) * cosine[facing] / np.einsum("kd,kd->k", offset, offset)[facing] / np.pi
    assert facing.sum() >= 4
    assert np.all(result.corner_irradiance[over[facing], 0] >= 0.9 * direct)
    p = result.patches
    side = (p.side > 0) & (p.face >= 2)
    for lit_face in np.searchsorted(starts, over[facing], side="right") - 1:
        line = np.unique(p.nodes[side & (p.face == lit_face)])
        line = line[np.abs(p.node_positions[line, 2]) < 1e-9]              # on the floor line
        offset = np.asarray(LAMP) - p.node_positions[line]
        cosine = offset @ result.checked.normals[lit_face] / np.linalg.norm(offset, axis=1)
        by_hand = 100.0 / (4 * np.pi) * cosine / np.einsum("kd,kd->k", offset, offset) / np.pi
        assert len(line) >= 2
        assert np.all(result.node_irradiance[line, 0] >= 0.9 * by_hand)


def test_a_block_standing_on_the_floor_keeps_its_foot_lit():
    """Corners on the contact line itself are not under the floor: they gather from just
    above it, as before."""
    scene = sunk_block(0.0)
    result = bake(scene, BakeSettings(patch_size=0.6, method="sparse", gather_rays=64, tolerance=1e-9))
    starts, z = scene.face_starts, scene.vertices[scene.corner_vertices, 2]
    sides = np.arange(starts[2], starts[-1])
    foot = sides[z[sides] < 0.1]
    assert len(foot) == 8
    assert np.all(result.corner_irradiance[foot].sum(axis=1) > 0.0)
