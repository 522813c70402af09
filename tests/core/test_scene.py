"""Bad scenes get one clear error that names the problem and the fix."""

import numpy as np
import pytest

from goral.core.bake import BakeSettings, bake
from goral.core.errors import GoralError, SceneError
from goral.core.scene import Lamps, Scene, check

SQUARE = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]


def squares(count=3, **kw):
    polygons = [np.array(SQUARE, float) + [0, 0, k] for k in range(count)]
    kw.setdefault("emission", 1.0)
    return Scene.from_polygons(polygons, rho=kw.pop("rho", 0.5), **kw)


def test_nan_coordinates_are_named():
    scene = squares()
    scene.vertices[5, 1] = np.nan
    scene.vertices[6, 2] = np.inf
    with pytest.raises(SceneError, match=r"vertices 5\.\.6 have NaN or infinite coordinates"):
        check(scene)


def test_reflectance_out_of_range_names_the_faces():
    rho = np.full((3, 3), 0.5)
    rho[1, 0] = 1.2
    rho[2, 2] = -0.1
    with pytest.raises(SceneError, match=r"reflectance.*faces 1\.\.2 \(2 faces.*between 0 and 1"):
        check(squares(rho=rho))


def test_negative_emission_is_refused():
    with pytest.raises(SceneError, match="emission"):
        check(squares(emission=-1.0))


def test_nothing_lights_the_scene():
    with pytest.raises(SceneError, match="nothing lights the scene: give a material emission, "
                                         "add a light, or set a world colour"):
        check(squares(emission=0.0))


@pytest.mark.parametrize("lights", [
    {"lamps": Lamps.make([{"kind": "point", "position": (0, 0, 5), "power": (10, 10, 10)}])},
    {"sky": np.array([0.05, 0.05, 0.05])},
])
def test_a_lamp_or_the_sky_is_enough_light(lights):
    check(squares(emission=0.0, **lights))


def test_degenerate_faces_are_skipped_and_counted():
    polygons = [SQUARE,
                [[0, 0, 1], [1, 0, 1], [2, 0, 1]],              # collinear: zero area
                [[0, 0, 2], [0, 0, 2], [0, 0, 2], [0, 0, 2]],   # a point
                [[0, 0, 3], [1, 0, 3]]]                          # two corners
    scene = Scene.from_polygons(polygons, rho=0.5, emission=1.0)
    checked = check(scene)
    assert checked.skipped_faces == 3
    result = bake(scene, BakeSettings(patch_size=0.5))
    assert set(result.patches.face.tolist()) == {0}
    skipped_corners = np.repeat(np.arange(4), np.diff(scene.face_starts)) > 0
    assert np.all(result.corner_radiance[skipped_corners] == 0)


def test_only_degenerate_faces_is_an_error():
    scene = Scene.from_polygons([[[0, 0, 0], [1, 0, 0], [2, 0, 0]]], rho=0.5, emission=1.0)
    with pytest.raises(SceneError, match="zero area"):
        check(scene)


def test_unknown_lamp_kind_lists_the_valid_ones():
    with pytest.raises(SceneError, match="point, spot, sun"):
        Lamps.make([{"kind": "laser"}])


def test_shapes_are_checked_at_the_entry_point():
    scene = squares()
    bad = Scene(scene.vertices, scene.face_starts, scene.corner_vertices, scene.rho[:2],
                scene.emission, scene.surface, scene.two_sided)
    with pytest.raises(SceneError, match=r"rho must be \(3, 3\), got \(2, 3\)"):
        check(bad)


def test_bad_patch_size_is_refused():
    with pytest.raises(SceneError, match="patch size"):
        bake(squares(), BakeSettings(patch_size=0.0))


def test_scene_errors_are_goral_errors():
    assert issubclass(SceneError, GoralError)
