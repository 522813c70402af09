"""Where direct light comes from, as the specular layers split it between lights: each light's
share is its irradiance, in one unit for lamps and area lights alike."""

import numpy as np
import pytest

from goral.core.lighting import DirectLights, arrivals, lamp_irradiance
from goral.core.scene import AreaEmitters, Lamps


def test_a_point_lamp_and_a_small_far_area_light_weigh_by_their_irradiance():
    """A point lamp of power P gives E = P/(4π)·cosθ/d²; a square of side a, radiance L, far
    away gives E ≈ L·a²·cosθ·cosθ'/d². The weights, which split a patch's direct light
    between the lights' directions, are those irradiances: a point lamp's were 4π times
    too heavy beside an area light's (a room of default Principled lit by both: the
    wall across from the point lamp +1.9 % above the sum of the two lit alone)."""
    point = (1.0, -2.0, 3.0)
    lamps = Lamps.make([{"kind": "point", "position": point, "power": (40.0, 60.0, 50.0), "soft_falloff": False}])
    side, centre = 0.05, np.array([-2.0, 1.0, 4.0])
    square = centre + side * np.array([[-0.5, -0.5, 0], [-0.5, 0.5, 0], [0.5, 0.5, 0], [0.5, -0.5, 0]])  # lit side down
    area = AreaEmitters(square[None], np.array([[3.0, 7.0, 5.0]]), np.array([np.pi]))
    lights = DirectLights(lamps, area, AreaEmitters.none(), np.zeros(3))
    points = np.array([[0.0, 0.0, 0.0], [0.5, 0.3, 0.0], [-1.0, 0.5, 0.2]])
    normals = np.tile([0.0, 0.0, 1.0], (3, 1))
    weights, _ = arrivals(lights, points, normals)
    lamp = lamp_irradiance(lamps, points, normals).max(axis=1)
    offset = centre - points
    distance = np.linalg.norm(offset, axis=1)
    far = 7.0 * side ** 2 * (offset[:, 2] / distance) ** 2 / distance ** 2
    assert weights[:, 0] == pytest.approx(lamp, rel=1e-9)
    assert weights[:, 1] == pytest.approx(far, rel=1e-3)
