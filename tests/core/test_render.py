"""The ray-cast render shows what the bake computed, where the camera says it is."""

import numpy as np
import pytest

from goral.core import render
from goral.core.bake import BakeSettings, bake
from goral.core.camera import Camera
from goral.core.geometry import PatchGeometry
from goral.core.patches import subdivide
from goral.core.samples import furnace_box
from goral.core.scene import Scene, check

SQUARE = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]     # faces +z


def looking_down(height=5.0, **kw):
    """Orthographic camera above the unit square's centre, looking down -z, x right, y up."""
    matrix = np.eye(4)
    matrix[:3, 3] = (0.5, 0.5, height)
    kw.setdefault("projection", "orthographic")
    kw.setdefault("ortho_scale", 1.0)
    kw.setdefault("resolution_x", 8)
    kw.setdefault("resolution_y", 8)
    return Camera(matrix, **kw)


def geometry_of(polygons, size=1.0, two_sided=False):
    """White, non-emitting faces: the rendered radiance is then the node irradiance H/π."""
    scene = Scene.from_polygons(polygons, rho=1.0, emission=0.0, two_sided=two_sided,
                                sky=np.ones(3))
    return PatchGeometry(subdivide(check(scene), size))


def test_a_view_of_nothing_is_black():
    geometry = geometry_of([SQUARE])
    matrix = np.eye(4)
    matrix[:3, 3] = (0.5, 0.5, -5.0)
    matrix[:3, 2] = (0, 0, 1)        # looks down -z from below the square, at empty space
    matrix[:3, 1] = (0, 1, 0)
    matrix[:3, 0] = (-1, 0, 0)
    image = render.render(geometry, np.ones((len(geometry.patches.node_positions), 3)), np.zeros(3),
                          Camera(matrix, resolution_x=16, resolution_y=8))
    assert image.shape == (8, 16, 3) and image.dtype == np.float32
    assert np.all(image == 0)


def test_escaping_rays_show_the_sky():
    geometry = geometry_of([SQUARE])
    sky = np.array([0.1, 0.2, 0.3])
    image = render.render(geometry, np.zeros((len(geometry.patches.node_positions), 3)), sky,
                          looking_down(ortho_scale=4.0, resolution_x=16, resolution_y=16), aa=1)
    assert np.allclose(image[0, 0], sky) and np.allclose(image[8, 8], 0.0)


def test_inside_a_furnace_every_pixel_is_the_closed_form():
    result = bake(furnace_box(rho=0.5, emission=1.0), BakeSettings(patch_size=0.25))
    matrix = np.eye(4)
    matrix[:3, 3] = (0.5, 0.5, 0.5)
    camera = Camera(matrix, lens_mm=18, resolution_x=32, resolution_y=24)
    image = render.render(result.geometry, result.node_irradiance, np.zeros(3), camera, aa=2)
    assert np.allclose(image, 1.0 / (1 - 0.5), rtol=5e-3)


def test_radiance_is_interpolated_across_a_patch():
    geometry = geometry_of([SQUARE])
    node_radiance = np.repeat(geometry.patches.node_positions[:, :1], 3, axis=1)  # L = x
    image = render.render(geometry, node_radiance, np.zeros(3), looking_down(), aa=8)
    pixel_centres_x = (np.arange(8) + 0.5) / 8      # a linear L averages to its pixel-centre value
    assert np.allclose(image[:, :, 0], pixel_centres_x[None, :], atol=2e-3)


def test_the_back_of_a_one_sided_face_is_black_and_a_two_sided_one_is_lit():
    below = looking_down(height=-5.0)
    flip = np.diag([1.0, -1.0, -1.0, 1.0])         # turn the camera over to look up at the square
    camera = Camera(below.matrix_world @ flip, projection="orthographic", ortho_scale=1.0,
                    resolution_x=8, resolution_y=8)
    one = geometry_of([SQUARE])
    two = geometry_of([SQUARE], two_sided=True)
    sky = np.full(3, 0.5)
    lit_one = render.render(one, np.ones((len(one.patches.node_positions), 3)), sky, camera, aa=1)
    lit_two = render.render(two, np.ones((len(two.patches.node_positions), 3)), sky, camera, aa=1)
    assert np.all(lit_one == 0) and np.allclose(lit_two, 1.0)


def test_projected_points_land_on_their_pixels():
    # A tiny emissive square at a known point shows up at the pixel computed by hand.
    centre = np.array([0.3, 2.0, 0.4])
    offsets = ([-0.01, 0, -0.01], [0.01, 0, -0.01], [0.01, 0, 0.01], [-0.01, 0, 0.01])  # faces -y
    geometry = geometry_of([[list(centre + d) for d in offsets]])
    matrix = np.eye(4)
    matrix[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]   # at the origin, looking along +y, z up
    camera = Camera(matrix, lens_mm=50, resolution_x=64, resolution_y=48)
    image = render.render(geometry, np.ones((len(geometry.patches.node_positions), 3)), np.zeros(3),
                          camera, aa=4)
    # 36 mm sensor over 64 px at 50 mm: 1 m at 2 m depth spans 0.5 · 50/36 · 64 = 44.4 px.
    column = 32 + 0.3 / 2 * 50 / 36 * 64      # 45.3
    row = 24 - 0.4 / 2 * 50 / 36 * 64         # 6.2 (rows count down from the top)
    assert np.unravel_index(np.argmax(image[:, :, 0]), image.shape[:2]) == (int(row), int(column))
    side = 0.02 / 2 * 50 / 36 * 64            # the square's size in pixels, 0.89
    assert image[:, :, 0].sum() == pytest.approx(side ** 2, rel=0.25)


def test_near_clip_hides_what_is_closer():
    geometry = geometry_of([SQUARE])
    ones = np.ones((len(geometry.patches.node_positions), 3))
    seen = render.render(geometry, ones, np.zeros(3), looking_down(height=0.5, clip_start=0.1), aa=1)
    hidden = render.render(geometry, ones, np.zeros(3), looking_down(height=0.5, clip_start=0.6), aa=1)
    assert np.all(seen == 1) and np.all(hidden == 0)


def test_tiles_cover_the_image_once_and_renders_repeat_exactly():
    camera = looking_down(resolution_x=300, resolution_y=140)
    tiles = render.tiles(camera)
    covered = np.zeros((140, 300), int)
    for x0, y0, x1, y1 in tiles:
        covered[y0:y1, x0:x1] += 1
    assert np.all(covered == 1) and len(tiles) == 3 * 2   # 128-pixel tiles
    geometry = geometry_of([SQUARE])
    values = np.repeat(geometry.patches.node_positions[:, :1], 3, axis=1)
    first = render.render(geometry, values, np.zeros(3), camera, aa=3, seed=4)
    again = render.render(geometry, values, np.zeros(3), camera, aa=3, seed=4)
    assert np.array_equal(first, again)


def test_image_textures_stay_sharp_while_light_is_smooth():
    # A 2 × 2 checker of black and white over one patch: the patch's reflectance is the
    # texture's mean (0.5), but the image shows the checker at full contrast.
    checker = np.zeros((16, 16, 3), np.float32)
    checker[:8, :8] = checker[8:, 8:] = 1.0
    scene = Scene.from_polygons([SQUARE], rho=0.5, emission=0.0, two_sided=False, sky=np.ones(3),
                                uv=np.array(SQUARE, float)[:, :2], face_texture=np.array([0]),
                                textures=(checker,))
    geometry = PatchGeometry(subdivide(check(scene), 1.0))
    assert np.allclose(geometry.patches.rho, 0.5, atol=1e-9)
    image = render.render(geometry, np.ones((len(geometry.patches.node_positions), 3)), np.zeros(3),
                          looking_down(resolution_x=8, resolution_y=8), aa=1)
    # v = 1 is the texture's top row: the square's top-left quarter is the texture's, white.
    # (the outermost pixels blend with the far side: the texture repeats, as in Blender)
    assert np.all(image[1:3, 1:3] > 0.99) and np.all(image[1:3, 5:7] < 0.01)
    assert np.all(image[5:7, 5:7] > 0.99) and np.all(image[5:7, 1:3] < 0.01)


def test_a_shadow_edge_is_sharp_in_the_render_where_a_patch_straddles_it():
    """A plate 1 m over a floor casts the point lamp's shadow across big floor patches; the
    render lights those patches per sample, so pixels either side of the edge follow the
    lamp law (I·cosθ/d² · ρ/π outside, nothing but the bounce inside), not a blur."""
    from goral.core.formfactors import FormFactorSettings
    from goral.core.scene import Lamps

    floor = [[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]]
    plate = [[-0.3, -0.3, 1.0], [-0.3, 0.3, 1.0], [0.3, 0.3, 1.0], [0.3, -0.3, 1.0]]     # faces down
    lamp = Lamps.make([{"kind": "point", "position": (0, 0, 2.0), "power": (400.0,) * 3, "soft_falloff": False}])
    scene = Scene.from_polygons([np.array(floor, float), np.array(plate, float)], rho=(0.5,) * 3,
                                two_sided=False, lamps=lamp)
    result = bake(scene, BakeSettings(patch_size=1.0, method="sparse", gather_rays=16,
                                      form_factors=FormFactorSettings(rays=16)))
    matrix = np.eye(4)
    matrix[:3, 3] = (0.0, 0.0, 0.5)                  # under the plate, looking down at the floor
    camera = Camera(matrix, projection="orthographic", ortho_scale=2.4, resolution_x=48, resolution_y=48)
    image = render.render(result.geometry, result.node_irradiance, np.zeros(3), camera, aa=1,
                          direct=result.pixel_direct())
    blurred = render.render(result.geometry, result.node_irradiance, np.zeros(3), camera, aa=1)
    x = (np.arange(48) + 0.5) / 48 * 2.4 - 1.2       # pixel centres along the middle row, metres
    row, plain = image[24, :, 0], blurred[24, :, 0]
    lit = np.abs(x) > 0.65                            # the shadow's half-width is 0.6 m
    by_hand = 400 / (4 * np.pi) * 2.0 / (x ** 2 + 4.0) ** 1.5 * 0.5 / np.pi
    bounce = row[np.abs(x) < 0.55].max()              # inside: the light the plate's underside... none
    assert row[lit] == pytest.approx(by_hand[lit] + bounce, rel=0.05, abs=0.002)
    assert row[np.abs(x) < 0.55].max() < 0.1 * by_hand[lit].min()
    assert np.abs(plain - np.where(lit, by_hand, 0)).mean() > 3 * np.abs(row - np.where(lit, by_hand, 0)).mean()


def _parallel_rectangle(x: np.ndarray, y: np.ndarray, height: float, x_range, y_range) -> np.ndarray:
    """Form factor from points (x, y) facing a parallel rectangle ``height`` away, the
    classic closed form for a corner rectangle, summed with signs over the four corners."""
    def corner(dx, dy):
        a, b = np.abs(dx) / height, np.abs(dy) / height
        f = (a / np.sqrt(1 + a * a) * np.arctan(b / np.sqrt(1 + a * a))
             + b / np.sqrt(1 + b * b) * np.arctan(a / np.sqrt(1 + b * b))) / (2 * np.pi)
        return np.sign(dx) * np.sign(dy) * f
    (x1, x2), (y1, y2) = x_range, y_range
    return corner(x2 - x, y2 - y) - corner(x1 - x, y2 - y) - corner(x2 - x, y1 - y) + corner(x1 - x, y1 - y)


def test_a_ceiling_over_a_two_sided_lamp_just_under_it_shows_the_lamp_s_closed_form_light():
    """A two-sided Emission quad 20 mm under a ceiling lights it with its back: the light
    falls from L·F over the lamp to half at its outline and to little 20 mm out. The
    ceiling's nodes over the lamp see backs with most of their rays and gather from half
    way in, so the patches along the outline looked evenly lit. Lit per sample there, the
    ceiling follows ρ·L·F across the outline; left to the nodes' light it was +45 % 5 mm
    inside the outline and +25 % 10 mm inside."""
    from goral.core.formfactors import FormFactorSettings

    ceiling = [[-1, -1, 0], [-1, 1, 0], [1, 1, 0], [1, -1, 0]]                           # faces down
    lamp = [[-0.3, -0.3, -0.02], [-0.3, 0.3, -0.02], [0.3, 0.3, -0.02], [0.3, -0.3, -0.02]]      # faces down
    scene = Scene.from_polygons([np.array(ceiling, float), np.array(lamp, float)], rho=[(0.5,) * 3, (0.0,) * 3],
                                emission=[(0.0,) * 3, (1.0,) * 3], two_sided=True)
    result = bake(scene, BakeSettings(patch_size=0.2, method="sparse", gather_rays=64, pixel_emitters=True,
                                      form_factors=FormFactorSettings(rays=16)))
    x, y = (grid.ravel() for grid in np.meshgrid(np.linspace(-0.29, 0.29, 30), np.linspace(0.22, 0.34, 25)))
    points = np.column_stack([x, y, np.zeros_like(y)])      # across the lamp's outline at y = 0.3
    origins = points - [0.0, 0.0, 0.001]              # from inside the gap, straight up
    directions = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    hits = result.geometry.tracer.intersect(origins, directions)
    shown = render.shade_hits(result.geometry, result.node_irradiance, directions, hits, np.zeros(3), origins,
                              result.pixel_direct(), np.random.default_rng(0))[:, 0]
    by_hand = 0.5 * 1.0 * _parallel_rectangle(x, y, 0.02, (-0.3, 0.3), (-0.3, 0.3))
    error = shown / by_hand - 1
    assert np.abs(error).max() < 0.03, np.round(100 * error.reshape(25, 30).max(axis=1), 1)
