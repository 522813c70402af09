"""The specular share of direct light, traced where the layers' lobes send it."""

import numpy as np

from goral.core import glossy
from goral.core.geometry import PatchGeometry
from goral.core.layers import Layer
from goral.core.lighting import DirectLights, lamp_irradiance
from goral.core.patches import subdivide
from goral.core.scene import AreaEmitters, Lamps, Scene, check

SUN_FROM_MINUS_X = Lamps.make([{"kind": "sun", "direction": (1.0, 0.0, -1.0), "power": (1.0,) * 3}])


def facing(polygon, point):
    """The polygon wound so its right-hand normal faces ``point``."""
    polygon = np.asarray(polygon, float)
    normal = np.cross(polygon[1] - polygon[0], polygon[2] - polygon[0])
    return polygon if normal @ (np.asarray(point) - polygon.mean(axis=0)) > 0 else polygon[::-1]


def box(low, high):
    """The six inward faces of an axis-aligned box."""
    low, high = np.asarray(low, float), np.asarray(high, float)
    centre, faces = (low + high) / 2, []
    for axis in range(3):
        for side in (low, high):
            u, v = [a for a in range(3) if a != axis]
            corners = []
            for a, b in ((0, 0), (1, 0), (1, 1), (0, 1)):
                corner = side.copy()
                corner[u], corner[v] = (low, high)[a][u], (low, high)[b][v]
                corners.append(corner)
            faces.append(facing(corners, centre))
    return faces


def redirected(polygons, layer_of_face, layer, lamps, patch_size=0.5):
    scene = Scene.from_polygons(polygons, rho=0.5, two_sided=False, lamps=lamps,
                                face_layer=np.array(layer_of_face), layers=(layer,))
    patches = subdivide(check(scene), patch_size)
    geometry = PatchGeometry(patches)
    lights = DirectLights(lamps, AreaEmitters.none(), AreaEmitters.none(), np.zeros(3))
    direct = lamp_irradiance(lamps, patches.centres, patches.normals, geometry)
    return patches, glossy.redirect(geometry, lights, direct, seed=3)


def test_a_glossy_floor_sends_a_lamp_s_reflection_away_from_it_as_a_mirror_does():
    middle = (0.0, 0.0, 1.0)
    floor = facing([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], middle)
    near = facing([[-1.5, -1, 0], [-1.5, 1, 0], [-1.5, 1, 0.3], [-1.5, -1, 0.3]], middle)  # low: no shadow
    far = facing([[1.5, -1, 0], [1.5, 1, 0], [1.5, 1, 3], [1.5, -1, 3]], middle)
    patches, sent = redirected([floor, near, far], [0, -1, -1], Layer(roughness=0.2), SUN_FROM_MINUS_X)
    landed = sent.landed.sum(axis=1) * patches.areas
    on = lambda face: landed[patches.face == face].sum()
    assert on(2) > 0 and on(1) < 1e-3 * on(2)        # all on the far wall, none back towards the sun
    assert sent.taken[patches.face != 0].max() == 0  # Lambert walls keep their light


def test_in_a_closed_box_everything_taken_lands():
    """Energy: what the layers take from their patches arrives on others (nothing escapes)."""
    lamp = Lamps.make([{"kind": "point", "position": (0.3, -0.2, 1.5), "power": (50.0,) * 3}])
    patches, sent = redirected(box((-1, -1, 0), (1, 1, 2)), [0] * 6, Layer(roughness=0.5), lamp)
    assert sent.taken.max() > 0
    areas = patches.areas[:, None]
    np.testing.assert_allclose((sent.landed * areas).sum(axis=0), (sent.taken * areas).sum(axis=0), rtol=1e-9)
