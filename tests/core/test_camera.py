"""Camera projection against hand-computed Blender camera geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from goral.core.camera import Camera
from goral.core.errors import SceneError

IDENTITY = np.eye(4)


def project_one(cam: Camera, point) -> tuple[float, float, float]:
    xy, depth = cam.project(np.array([point], dtype=np.float64))
    return xy[0, 0], xy[0, 1], depth[0]


def test_centre_and_offsets_landscape_auto():
    cam = Camera(IDENTITY, resolution_x=1920, resolution_y=1080)
    assert project_one(cam, (0, 0, -10)) == pytest.approx((960, 540, 10))
    # 36 mm spans the 1920 px width: a point 1 m right at 10 m lands x/z * lens/sensor * width
    # pixels right of centre; +Y is up, and raster y grows downward.
    px_per_unit = 50 / 36 * 1920
    assert project_one(cam, (1, 0, -10)) == pytest.approx((960 + 0.1 * px_per_unit, 540, 10))
    assert project_one(cam, (0, 1, -10)) == pytest.approx((960, 540 - 0.1 * px_per_unit, 10))


def test_portrait_auto_fits_sensor_width_to_height():
    cam = Camera(IDENTITY, resolution_x=1080, resolution_y=1920)
    px_per_unit = 50 / 36 * 1920
    assert project_one(cam, (1, 2, -10)) == pytest.approx((540 + 0.1 * px_per_unit, 960 - 0.2 * px_per_unit, 10))


def test_horizontal_fit_on_portrait_uses_width():
    cam = Camera(IDENTITY, sensor_fit="HORIZONTAL", resolution_x=1080, resolution_y=1920)
    px_per_unit = 50 / 36 * 1080
    assert project_one(cam, (1, 1, -10)) == pytest.approx((540 + 0.1 * px_per_unit, 960 - 0.1 * px_per_unit, 10))


def test_vertical_fit_uses_sensor_height_over_image_height():
    cam = Camera(IDENTITY, sensor_fit="VERTICAL", resolution_x=1920, resolution_y=1080)
    px_per_unit = 50 / 24 * 1080
    assert project_one(cam, (1, 1, -10)) == pytest.approx((960 + 0.1 * px_per_unit, 540 - 0.1 * px_per_unit, 10))


def test_shift_is_a_fraction_of_the_fitted_dimension():
    landscape = Camera(IDENTITY, shift_x=0.1, shift_y=0.2, resolution_x=1920, resolution_y=1080)
    # Shifting the view right/up moves the image of the axis left/down; both shifts in widths.
    assert project_one(landscape, (0, 0, -10)) == pytest.approx((960 - 0.1 * 1920, 540 + 0.2 * 1920, 10))
    portrait = Camera(IDENTITY, shift_x=0.1, shift_y=0.2, resolution_x=1080, resolution_y=1920)
    assert project_one(portrait, (0, 0, -10)) == pytest.approx((540 - 0.1 * 1920, 960 + 0.2 * 1920, 10))


def test_wide_pixels():
    # 1000 x 1000 pixels twice as wide as tall: 2000 x 1000 on screen, so the width is fitted.
    cam = Camera(IDENTITY, resolution_x=1000, resolution_y=1000, pixel_aspect_x=2, pixel_aspect_y=1)
    assert cam.fit == "HORIZONTAL"
    px_per_unit = 50 / 36 * 1000
    # A pixel is half as tall as it is wide, so a metre covers twice as many rows.
    assert project_one(cam, (1, 1, -10)) == pytest.approx((500 + 0.1 * px_per_unit, 500 - 0.1 * 2 * px_per_unit, 10))


def test_tall_pixels_switch_auto_to_the_height():
    # 1000 x 1000 pixels twice as tall as wide: 1000 x 2000 on screen, so 36 mm spans the height,
    # which is 2000 pixel-widths; a row is two pixel-widths tall.
    cam = Camera(IDENTITY, resolution_x=1000, resolution_y=1000, pixel_aspect_x=1, pixel_aspect_y=2)
    assert cam.fit == "VERTICAL"
    cols_per_unit = 50 / 36 * 2000
    rows_per_unit = cols_per_unit / 2
    assert project_one(cam, (1, 1, -10)) == pytest.approx((500 + 0.1 * cols_per_unit, 500 - 0.1 * rows_per_unit, 10))


def test_orthographic_projection_and_rays():
    cam = Camera(IDENTITY, projection="orthographic", ortho_scale=6.0, resolution_x=1920, resolution_y=1080)
    # 6 m span the 1920 px width whatever the depth.
    for z in (-3.0, -30.0):
        assert project_one(cam, (1, 0.5, z)) == pytest.approx((960 + 1 / 6 * 1920, 540 - 0.5 / 6 * 1920, -z))
    origins, directions = cam.rays(np.array([[0.0, 0.0], [1920.0, 1080.0]]))
    half_height = 3.0 * 1080 / 1920
    np.testing.assert_allclose(origins, [[-3, half_height, 0], [3, -half_height, 0]])
    np.testing.assert_allclose(directions, [[0, 0, -1], [0, 0, -1]])


def test_rays_through_centre_and_corner():
    cam = Camera(IDENTITY, resolution_x=1920, resolution_y=1080)
    origins, directions = cam.rays(np.array([[960.0, 540.0], [0.0, 0.0]]))
    np.testing.assert_allclose(origins, 0.0)
    # Top-left corner: half the sensor left (18 mm), 36 * 1080/1920 / 2 = 10.125 mm up, 50 mm ahead.
    corner = np.array([-18.0, 10.125, -50.0]) / math.sqrt(18.0**2 + 10.125**2 + 50.0**2)
    np.testing.assert_allclose(directions, [[0, 0, -1], corner], atol=1e-12)
    t_near, t_far = cam.clip_distances(directions)
    cos = 50.0 / math.sqrt(18.0**2 + 10.125**2 + 50.0**2)
    np.testing.assert_allclose(t_near, [0.1, 0.1 / cos])
    np.testing.assert_allclose(t_far, [1000.0, 1000.0 / cos])


def looking_along_plus_x(scale=(1.0, 1.0, 1.0)) -> np.ndarray:
    # Camera at (1, 2, 3) with right = -Y, up = +Z, so its -Z (the view) is world +X.
    m = np.eye(4)
    m[:3, 0] = np.array([0.0, -1.0, 0.0]) * scale[0]
    m[:3, 1] = np.array([0.0, 0.0, 1.0]) * scale[1]
    m[:3, 2] = np.array([-1.0, 0.0, 0.0]) * scale[2]
    m[:3, 3] = (1.0, 2.0, 3.0)
    return m


@pytest.mark.parametrize("scale", [(1, 1, 1), (2, 3, 0.5)])
def test_rotated_translated_scaled_camera(scale):
    cam = Camera(looking_along_plus_x(scale), resolution_x=1920, resolution_y=1080)
    px_per_unit = 50 / 36 * 1920
    assert project_one(cam, (11, 2, 3)) == pytest.approx((960, 540, 10))
    assert project_one(cam, (11, 1, 3)) == pytest.approx((960 + 0.1 * px_per_unit, 540, 10))
    assert project_one(cam, (11, 2, 4)) == pytest.approx((960, 540 - 0.1 * px_per_unit, 10))
    origins, directions = cam.rays(np.array([[960.0, 540.0]]))
    np.testing.assert_allclose(origins, [[1, 2, 3]])
    np.testing.assert_allclose(directions, [[1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(cam.forward, [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(cam.position, [1, 2, 3])


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_rays_then_project_round_trip(projection):
    rng = np.random.default_rng(7)
    m = looking_along_plus_x((1.5, 1.0, 2.0))
    cam = Camera(m, projection=projection, sensor_fit="AUTO", shift_x=0.05, shift_y=-0.1,
                 resolution_x=640, resolution_y=480, pixel_aspect_x=1.2, pixel_aspect_y=1.0)
    pixels = rng.uniform((0, 0), (640, 480), size=(50, 2))
    origins, directions = cam.rays(pixels)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0)
    t = rng.uniform(1.0, 50.0, size=50)
    xy, depth = cam.project(origins + directions * t[:, None])
    np.testing.assert_allclose(xy, pixels, atol=1e-8)
    # Both kinds of ray start at depth 0, so depth grows as t times the view-axis cosine.
    np.testing.assert_allclose(depth, t * (directions @ cam.forward))


def test_from_fov_matches_blender_lens_formula():
    # fov = 2 atan(sensor / (2 lens)): 36 mm at 50 mm and 24 mm at 50 mm.
    cam = Camera.from_fov(IDENTITY, 2 * math.atan(18 / 50), 1920, 1080)
    assert cam.lens_mm == pytest.approx(50.0)
    vertical = Camera.from_fov(IDENTITY, 2 * math.atan(12 / 50), 1920, 1080, sensor_fit="VERTICAL")
    assert vertical.lens_mm == pytest.approx(50.0)


def test_stratified_samples_layout():
    cam = Camera(IDENTITY, resolution_x=4, resolution_y=3)
    samples = cam.stratified_samples(1, 2, 3, 3, 2)
    np.testing.assert_allclose(samples, [
        [1.25, 2.25], [1.75, 2.25], [1.25, 2.75], [1.75, 2.75],
        [2.25, 2.25], [2.75, 2.25], [2.25, 2.75], [2.75, 2.75],
    ])
    jittered = cam.stratified_samples(0, 0, 4, 3, 3, np.random.default_rng(0))
    assert jittered.shape == (12 * 9, 2)
    strata = np.floor(jittered * 3).astype(int).reshape(12, 9, 2)
    centred = np.floor(cam.stratified_samples(0, 0, 4, 3, 3) * 3).astype(int).reshape(12, 9, 2)
    np.testing.assert_array_equal(strata, centred)
    centres = cam.pixel_centres()
    assert centres.shape == (12, 2)
    np.testing.assert_allclose(centres[[0, 1, 4, -1]], [[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [3.5, 2.5]])


@pytest.mark.parametrize("kwargs", [
    dict(projection="panoramic"),
    dict(sensor_fit="FILL"),
    dict(lens_mm=0.0),
    dict(sensor_width_mm=-36.0),
    dict(ortho_scale=float("nan")),
    dict(resolution_x=0),
    dict(resolution_y=1.5),
    dict(pixel_aspect_y=0.0),
    dict(clip_start=10.0, clip_end=1.0),
    dict(clip_start=0.0),
    dict(matrix_world=np.full((4, 4), np.nan)),
    dict(matrix_world=np.eye(3)),
    dict(matrix_world=np.diag([1.0, 0.0, 1.0, 1.0])),
])
def test_bad_inputs_raise_scene_error(kwargs):
    args = dict(matrix_world=IDENTITY)
    args.update(kwargs)
    with pytest.raises(SceneError):
        Camera(**args)


def test_bad_call_arguments_raise_scene_error():
    cam = Camera(IDENTITY, resolution_x=4, resolution_y=3)
    with pytest.raises(SceneError, match=r"\(k, 2\)"):
        cam.rays(np.zeros((5, 3)))
    with pytest.raises(SceneError, match=r"\(k, 3\)"):
        cam.project(np.zeros(3))
    with pytest.raises(SceneError):
        cam.stratified_samples(0, 0, 5, 3, 2)
    with pytest.raises(SceneError):
        Camera.from_fov(IDENTITY, math.pi)
