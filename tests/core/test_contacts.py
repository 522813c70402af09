"""Contacts: faces cut along what rests on them or hangs just off them, and no light leaks."""

import numpy as np
import pytest

from goral.core import contacts
from goral.core.bake import BakeSettings, bake
from goral.core.patches import subdivide
from goral.core.scene import Scene, check


def quad(x0, x1, y0, y1, z, up=True):
    corners = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    return corners if up else corners[::-1]


def box_inside(size=2.0):
    """The six inward faces of a box [-s/2, s/2]² × [0, s]."""
    h = size / 2
    floor, ceiling = quad(-h, h, -h, h, 0.0), quad(-h, h, -h, h, size, up=False)
    walls = []
    for axis in range(2):
        for sign in (-1, 1):
            wall = np.array([[-h, 0, 0], [h, 0, 0], [h, 0, size], [-h, 0, size]], float)
            wall[:, 1] = sign * h
            if axis:
                wall = wall[:, [1, 0, 2]]
            inward = -sign * np.eye(3)[1 - axis]
            if np.cross(wall[1] - wall[0], wall[2] - wall[0]) @ inward < 0:
                wall = wall[::-1]
            walls.append(wall)
    return [floor, ceiling, *walls]


def panel_under_ceiling(gap=0.001, two_sided=True, size=2.0, half=0.3):
    """A closed box with an emissive panel ``gap`` under its ceiling, facing down."""
    panel = quad(-half + 0.07, half + 0.07, -half, half, size - gap, up=False)
    polygons = [*box_inside(size), panel]
    emission = np.zeros((7, 3))
    emission[6] = 10.0
    sided = [False] * 6 + [two_sided]
    return Scene.from_polygons(polygons, rho=(0.7,) * 3, emission=emission, two_sided=sided)


def test_ceiling_patches_are_cut_along_the_panels_outline():
    checked = check(panel_under_ceiling())
    patches = subdivide(checked, 0.25)
    ceiling = (patches.face == 1) & (patches.side > 0)
    assert patches.areas[ceiling].sum() == pytest.approx(4.0, rel=1e-12)         # nothing lost or doubled
    assert patches.areas[ceiling & patches.covered].sum() == pytest.approx(0.36, rel=1e-9)
    # every ceiling patch lies wholly on one side of the outline (corners on it allowed)
    x, y, e = patches.corners[ceiling, :, 0], patches.corners[ceiling, :, 1], 1e-9
    within = (x >= -0.23 - e) & (x <= 0.37 + e) & (y >= -0.3 - e) & (y <= 0.3 + e)
    strictly = (x > -0.23 + e) & (x < 0.37 - e) & (y > -0.3 + e) & (y < 0.3 - e)
    under = patches.covered[ceiling]
    assert within[under].all() and not strictly[~under].any()
    # covered and open pieces share no shading node
    assert not set(patches.nodes[ceiling][under].ravel()) & set(patches.nodes[ceiling][~under].ravel())


def test_a_box_standing_on_the_floor_covers_its_footprint_only():
    box = [quad(-0.2, 0.2, -0.2, 0.2, 0.0, up=False), quad(-0.2, 0.2, -0.2, 0.2, 0.4)]   # bottom and top
    floor = quad(-1, 1, -1, 1, 0.0)
    neighbour = quad(1, 2, -1, 1, 0.0)                  # coplanar, the same way: not a contact
    scene = Scene.from_polygons([floor, neighbour, *box], rho=(0.5,) * 3, sky=np.ones(3))
    patches = subdivide(check(scene), 0.3)
    front = patches.side > 0
    on_floor = front & (patches.face == 0)
    assert patches.areas[on_floor & patches.covered].sum() == pytest.approx(0.16, rel=1e-9)
    assert not patches.covered[front & (patches.face == 1)].any()
    assert patches.areas[front & (patches.face == 1)].sum() == pytest.approx(2.0)
    assert (patches.face[front] == 1).sum() == 4 * 7   # the neighbour is subdivided as before, uncut
    # a node belongs to one side and one kind of piece (two-sided faces: four kinds)
    kind = np.broadcast_to((2 * patches.side + patches.covered)[:, None], patches.nodes.shape)
    for node in np.unique(patches.nodes):
        assert len(np.unique(kind[patches.nodes == node])) == 1


def test_a_far_panel_cuts_nothing():
    far = subdivide(check(panel_under_ceiling(gap=0.2)), 0.25)
    assert not far.covered.any()


def floor_and_ceiling(scene):
    result = bake(scene, BakeSettings(patch_size=0.25, method="sparse", gather_rays=256, tolerance=1e-8))
    p = result.patches
    floor = (p.face == 0) & (p.side > 0)
    ceiling = (p.face == 1) & ~p.covered
    shown = result.node_radiance[p.nodes[ceiling]].mean(axis=1)       # each patch's corners
    return (np.average(result.solution.radiosity[floor], axis=0, weights=p.areas[floor]),
            np.average(shown, axis=0, weights=p.areas[ceiling]))


def test_a_two_sided_panel_a_millimetre_under_the_ceiling_gives_the_room_its_front_light_only():
    """Through a 1 mm gap, the light of the panel's back stays between panel and ceiling
    but for what leaks out at the rim (~gap / side of it; Cycles: the image mean within
    3 %): the room sees about what a one-sided panel would give."""
    two_floor, two_ceiling = floor_and_ceiling(panel_under_ceiling(two_sided=True))
    one_floor, one_ceiling = floor_and_ceiling(panel_under_ceiling(two_sided=False))
    assert two_floor == pytest.approx(one_floor, rel=0.02)
    assert two_ceiling == pytest.approx(one_ceiling, rel=0.03)


@pytest.mark.parametrize("gap", [0.005, 0.01])
def test_a_two_sided_panel_some_millimetres_under_the_ceiling_leaks_at_most_its_rim_s_share(gap):
    """A bound, not a fit: what the panel's back adds to the room must leave through the
    slit around it, an opening of rim × gap whose radiance is at most the panel's L, so
    at most π·L·rim·gap beside the front's π·L·area (3.3 % at 5 mm; 6.7 % at 10 mm); the
    floor gets a share of that. Cut within 1 % of a patch only (2.5 mm here), the patch
    across the outline sent the lit ceiling's light out: +18 % and +20 %."""
    two_floor, _ = floor_and_ceiling(panel_under_ceiling(gap=gap, two_sided=True))
    one_floor, _ = floor_and_ceiling(panel_under_ceiling(gap=gap, two_sided=False))
    rim, area = 4 * 0.6, 0.6 * 0.6
    assert 1.0 <= two_floor[0] / one_floor[0] <= 1.0 + rim * gap / area


def test_without_the_cut_the_gap_would_leak(monkeypatch):
    monkeypatch.setattr(contacts, "GAP_SHARE", 0.0)
    monkeypatch.setattr(contacts, "EMITTER_GAP_SHARE", 0.0)
    two_floor, _ = floor_and_ceiling(panel_under_ceiling(two_sided=True))
    one_floor, _ = floor_and_ceiling(panel_under_ceiling(two_sided=False))
    assert two_floor[0] > 1.1 * one_floor[0]


def convex(rng, corners: int, centre, radius) -> np.ndarray:
    """A random convex polygon, counter-clockwise: corners at sorted angles on a circle."""
    angles = np.sort(rng.uniform(0, 2 * np.pi, corners))
    return np.column_stack([centre[0] + radius * np.cos(angles), centre[1] + radius * np.sin(angles)])


def test_a_piece_cut_by_outlines_is_tiled_by_convex_parts_each_inside_or_outside_every_outline():
    """The compiled cutting (core/clipping.py) on random convex pieces and outlines: the
    parts cover the piece (their areas sum to its area), each is convex, each lies wholly
    inside or wholly outside every outline, and the texture coordinates carried along stay
    the positions' own linear function."""
    from goral.core import clipping

    rng = np.random.default_rng(7)
    frame = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    cut_any = 0
    for _ in range(200):
        flat = convex(rng, int(rng.integers(3, 7)), rng.uniform(-0.2, 0.2, 2), rng.uniform(0.5, 1.0))
        piece = np.column_stack([flat, np.zeros(len(flat)), 2 * flat[:, 0] + 1, flat[:, 1] - flat[:, 0]])
        outlines = [convex(rng, int(rng.integers(3, 6)), rng.uniform(-1, 1, 2), rng.uniform(0.1, 0.6))
                    for _ in range(int(rng.integers(1, 4)))]
        parts = contacts._cut(piece, contacts._packed(outlines), frame)
        cut_any += len(parts) > 1
        total = sum(clipping.plane_area(part, frame) for part in parts)
        assert total == pytest.approx(clipping.plane_area(piece, frame), rel=1e-9)
        for part in parts:
            xy = part[:, :2]
            edges = np.roll(xy, -1, axis=0) - xy
            turns = edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1] - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
            assert np.all(turns >= -1e-12), "a part is not convex"
            np.testing.assert_allclose(part[:, 3], 2 * part[:, 0] + 1, atol=1e-12)
            np.testing.assert_allclose(part[:, 4], part[:, 1] - part[:, 0], atol=1e-12)
            area = clipping.plane_area(part, frame)
            for outline in outlines:                            # its overlap with the outline: none or all
                inner = part
                for a, b in zip(outline, np.roll(outline, -1, axis=0)):
                    if len(inner) >= 3:
                        inner = clipping.clip(inner, frame, a[1] - b[1], b[0] - a[0], (a[1] - b[1]) * a[0]
                                              + (b[0] - a[0]) * a[1])
                overlap = clipping.plane_area(inner, frame) if len(inner) >= 3 else 0.0
                slack = 4 * contacts.SLIVER * clipping.plane_area(piece, frame)     # slivers stay uncut
                assert overlap <= slack or overlap >= area - slack, (overlap, area)
    assert cut_any > 50                                          # the cases cut something
