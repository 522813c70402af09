"""Direct light in Cycles' units: lamps, area emitters and the sky, against hand-computed values
and against Cycles' own renders of the same set-ups (measured in shared/CYCLES_UNITS.md)."""

import numpy as np
import pytest

from goral.core.bake import BakeSettings, bake
from goral.core.geometry import PatchGeometry
from goral.core.lighting import (DirectLights, direct_irradiance, footprint_lamps, lamp_irradiance,
                                 spot_falloff)
from goral.core.patches import subdivide
from goral.core.scene import AreaEmitters, Lamps, Scene, check

UP = np.array([0.0, 0.0, 1.0])
RHO = 0.8
HEIGHT = 2.0


def plane(half=0.1, z=0.0):
    return [[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]]


def centre_radiance(**lights):
    """Bake a small ρ = 0.8 plane at z = 0 and read the radiance at its centre corner."""
    # Four faces meeting at the origin, one smooth surface, so a scene corner sits there.
    quads = [[[0, 0, 0], [s * 0.1, 0, 0], [s * 0.1, t * 0.1, 0], [0, t * 0.1, 0]]
             for s, t in ((1, 1), (-1, -1))] + \
            [[[0, 0, 0], [0, t * 0.1, 0], [s * 0.1, t * 0.1, 0], [s * 0.1, 0, 0]]
             for s, t in ((1, -1), (-1, 1))]
    scene = Scene.from_polygons(quads, rho=RHO, surface=[0, 0, 0, 0], two_sided=False, **lights)
    result = bake(scene, BakeSettings(patch_size=0.05, light_samples=4))
    at_origin = np.all(scene.vertices[scene.corner_vertices] == 0, axis=1)
    values = result.corner_radiance[at_origin]
    assert np.allclose(values, values[0])  # one shared node
    return values[0]


# Measured Cycles pixels (direct light only, ρ = 0.8 plane, light 2 m up).
CYCLES_POINT_100W = 0.50659
CYCLES_SUN_STRENGTH_3 = 0.76395
CYCLES_AREA_1M_100W = 1.87113
CYCLES_WORLD_HALF = 0.40000


def test_point_lamp_matches_cycles():
    lamps = Lamps.make([{"kind": "point", "position": (0, 0, HEIGHT), "power": (100, 100, 100)}])
    value = centre_radiance(lamps=lamps)
    by_hand = RHO / np.pi * 100 / (4 * np.pi) / HEIGHT ** 2          # ρ/π · I/d², I = P/4π
    assert value == pytest.approx([by_hand] * 3, rel=1e-3)
    assert value == pytest.approx([CYCLES_POINT_100W] * 3, rel=2e-3)


def test_spot_lamp_has_the_intensity_of_a_point_lamp_inside_its_cone():
    lamps = Lamps.make([{"kind": "spot", "position": (0, 0, HEIGHT), "direction": (0, 0, -1),
                         "power": (100, 100, 100), "spot_size": np.radians(60), "spot_blend": 0.15}])
    assert centre_radiance(lamps=lamps) == pytest.approx([CYCLES_POINT_100W] * 3, rel=2e-3)


def test_sun_matches_cycles():
    lamps = Lamps.make([{"kind": "sun", "direction": (0, 0, -1), "power": (3, 3, 3)}])
    assert centre_radiance(lamps=lamps) == pytest.approx([CYCLES_SUN_STRENGTH_3] * 3, rel=1e-3)


def test_square_area_light_matches_cycles():
    # Cycles: one-sided radiance L = P / (π A) for a 1 × 1 m light of 100 W, facing down.
    square = np.array([plane(0.5, HEIGHT)])[:, ::-1]            # reversed: normal faces -z
    emitters = AreaEmitters(square, np.full((1, 3), 100 / np.pi))
    assert centre_radiance(area_emitters=emitters) == pytest.approx([CYCLES_AREA_1M_100W] * 3, rel=2e-3)


def test_area_light_is_dark_behind():
    square = np.array([plane(0.5, HEIGHT)])                      # normal faces +z, away
    emitters = AreaEmitters(square, np.full((1, 3), 100 / np.pi))
    lamps = Lamps.make([{"kind": "sun", "direction": (0, 0, -1), "power": (1e-9,) * 3}])
    assert centre_radiance(area_emitters=emitters, lamps=lamps) == pytest.approx([RHO * 1e-9 / np.pi] * 3)


def test_world_light_matches_cycles():
    assert centre_radiance(sky=np.full(3, 0.5)) == pytest.approx([CYCLES_WORLD_HALF] * 3, rel=1e-6)


def test_point_lamp_irradiance_is_inverse_square_and_cosine():
    power = 4 * np.pi * 10.0                       # intensity 10 W/sr
    lamps = Lamps.make([{"kind": "point", "position": (0, 0, 2), "power": (power,) * 3}])
    points = np.array([[0, 0, 0], [2, 0, 0], [0, -3, 0], [1, 1, 0], [0, 0, 1]], float)
    normals = np.tile(UP, (5, 1))
    # I cos θ / d²: straight below (d=2); d²=8, cos=2/√8; d²=13, cos=2/√13; d²=6, cos=2/√6; d=1
    by_hand = 10 * np.array([1 / 4, (2 / 8 ** 0.5) / 8, (2 / 13 ** 0.5) / 13, (2 / 6 ** 0.5) / 6, 1.0])
    assert lamp_irradiance(lamps, points, normals)[:, 0] == pytest.approx(by_hand, rel=1e-12)
    facing_away = lamp_irradiance(lamps, points, -normals)
    assert np.all(facing_away == 0)


def test_lamp_shadows_come_from_occluders():
    blocker = Scene.from_polygons([plane(0.5, 1.0)], rho=0.5, emission=1.0, two_sided=True)
    geometry = PatchGeometry(subdivide(check(blocker), 1.0))
    lamps = Lamps.make([{"kind": "point", "position": (0, 0, 2), "power": (100,) * 3},
                        {"kind": "sun", "direction": (0, 0, -1), "power": (1,) * 3}])
    points = np.array([[0, 0, 0], [3, 0, 0]], float)
    lit = lamp_irradiance(lamps, points, np.tile(UP, (2, 1)), geometry)
    assert np.all(lit[0] == 0)                      # under the blocker: both lamps shadowed
    assert np.all(lit[1] > 1.0)                     # beside it: sun (1) plus some point light


def disk_share_beyond(offset: np.ndarray) -> np.ndarray:
    """Share of a uniform unit disk on the far side of a line at ``offset`` from its centre."""
    c = np.clip(offset, -1.0, 1.0)
    return (np.arccos(c) - c * np.sqrt(1 - c * c)) / np.pi


@pytest.mark.parametrize("kind", ["sun", "point"])
def test_a_lamp_with_a_size_casts_the_penumbra_of_its_disk(kind):
    """Under the straight edge of a wide plank, a sun of angle 2α (or a sphere lamp of
    radius r high above) is seen through a segment of its disk: across the penumbra the
    light falls as the share of a disk beyond a line, as in Cycles."""
    plank = Scene.from_polygons([[[-20, -20, 1], [0, -20, 1], [0, 20, 1], [-20, 20, 1]]], rho=0.5,
                                emission=1.0, two_sided=True)          # lit, so the scene checks
    geometry = PatchGeometry(subdivide(check(plank), 40.0))
    if kind == "sun":
        half = 0.1
        lamps = Lamps.make([{"kind": "sun", "direction": (0, 0, -1), "power": (1,) * 3, "angle": 2 * half}])
        reach = np.tan(half)                           # the penumbra's half width at height 1
    else:
        height, radius = 100.0, 5.0
        lamps = Lamps.make([{"kind": "point", "position": (0, 0, height), "power": (1,) * 3,
                             "radius": radius, "soft_falloff": False}])
        reach = radius / (height - 1)
    x = np.linspace(-1.2, 1.2, 13) * reach
    points = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1).repeat(400, axis=0)
    normals = np.tile(UP, (len(x), 1))
    unshadowed = lamp_irradiance(lamps, points[::400], normals)[:, 0]
    soft = lamp_irradiance(lamps, points, np.tile(UP, (len(points), 1)), geometry,
                           rng=np.random.default_rng(1), shadow_rays=64)[:, 0]
    seen = soft.reshape(len(x), -1).mean(axis=1) / unshadowed
    np.testing.assert_allclose(seen, disk_share_beyond(-x / reach), atol=0.01)
    hard = lamp_irradiance(lamps, points[::400], normals, geometry)[:, 0] / unshadowed
    np.testing.assert_array_equal(hard, x > 0)          # no rng: one ray to the centre, as before


def test_spot_cone_and_blend():
    size = np.radians(60)
    cos_half = np.cos(size / 2)
    inside, edge, outside = np.cos(np.radians([0, 30, 31]))
    assert spot_falloff(np.array([inside, edge, outside]), size, 0.0).tolist() == [1.0, 0.0, 0.0]
    # Blend 0.5: smoothstep across the outer half of (1 − cos(size/2)) of cosine
    mid = cos_half + 0.25 * (1 - cos_half)
    assert spot_falloff(np.array([mid]), size, 0.5)[0] == pytest.approx(0.5)


def test_point_lamp_over_a_large_plane_through_the_bake():
    # One midpoint per patch (light_samples=1), so each patch's direct irradiance is
    # the irradiance at its centre: I cos θ / d² with I = P / 4π, checked at several patches.
    lamps = Lamps.make([{"kind": "point", "position": (0, 0, 2), "power": (100, 100, 100)}])
    scene = Scene.from_polygons([plane(4.0)], rho=RHO, two_sided=False, lamps=lamps)
    result = bake(scene, BakeSettings(patch_size=0.5, light_samples=1))
    centres = result.patches.centres
    for x, y in ((0.25, 0.25), (1.75, 0.25), (-3.75, 3.75), (0.75, -2.25)):
        patch = np.flatnonzero(np.all(np.isclose(centres[:, :2], (x, y)), axis=1))
        assert len(patch) == 1
        squared = x * x + y * y + 4.0
        by_hand = 100 / (4 * np.pi) * (2.0 / np.sqrt(squared)) / squared
        assert result.direct[patch[0]] == pytest.approx([by_hand] * 3, rel=1e-9)
        # a single plane sees nothing of itself: its radiosity is its reflected direct light
        assert result.solution.radiosity[patch[0]] == pytest.approx(RHO * result.direct[patch[0]])


# Measured with Cycles (bpy 5.0.1, same set-up): a 1 m square area light of 100 W at 2 m with
# spread 90° gives E = 27.800 under its centre; a 100 W point light of radius 0.5 with soft
# falloff gives ×0.94118 of the radius-0 value.
CYCLES_SQUARE_SPREAD_90_E = 27.800
CYCLES_SOFT_FALLOFF_R05 = 0.94118


def test_narrow_area_light_matches_cycles():
    square = np.array([plane(0.5, HEIGHT)])[:, ::-1]
    emitters = AreaEmitters(square, np.full((1, 3), 100 / np.pi), np.array([np.radians(90)]))
    expected = RHO * CYCLES_SQUARE_SPREAD_90_E / np.pi
    assert centre_radiance(area_emitters=emitters) == pytest.approx([expected] * 3, rel=1e-2)


def test_soft_falloff_of_a_point_light_with_radius_matches_cycles():
    soft = Lamps.make([{"kind": "point", "position": (0, 0, HEIGHT), "power": (100,) * 3, "radius": 0.5}])
    hard = Lamps.make([{"kind": "point", "position": (0, 0, HEIGHT), "power": (100,) * 3, "radius": 0.5,
                        "soft_falloff": False}])
    assert centre_radiance(lamps=soft) == pytest.approx([CYCLES_POINT_100W * CYCLES_SOFT_FALLOFF_R05] * 3,
                                                        rel=2e-3)
    assert centre_radiance(lamps=hard) == pytest.approx([CYCLES_POINT_100W] * 3, rel=2e-3)


# Narrow and near lamps over coarse patches: a patch's direct light is its area average,
# so the light a floor receives is the lamp's flux onto it, however few its sample points.

def cone_flux(power: float, size: float, blend: float) -> float:
    """A spot's flux, W: I = P/4π times its falloff integrated over the cone's solid angle,
    dω = 2π d(cos θ), by the trapezoidal rule on 200 001 cosines (blend's smoothstep in)."""
    cosine = np.linspace(np.cos(size / 2), 1.0, 200_001)
    return power / (4 * np.pi) * 2 * np.pi * np.trapezoid(spot_falloff(cosine, size, blend), cosine)


def floor_flux(result) -> float:
    """Σ A·H over the floor's front patches: the power its direct light brings, W (one band)."""
    front = result.patches.side > 0
    return float(result.patches.areas[front] @ result.direct[front, 0])


def spot_over_floor(degrees, half, patch_size, height=1.0, blend=0.15, **extra):
    floor = [[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]]
    lamps = Lamps.make([{"kind": "spot", "position": (0.013, -0.021, height), "direction": (0, 0, -1),
                         "power": (1000.0,) * 3, "spot_size": np.radians(degrees), "spot_blend": blend,
                         "radius": 0.0}])
    scene = Scene.from_polygons([floor] + extra.pop("more", []), rho=RHO, two_sided=True, lamps=lamps)
    return bake(scene, BakeSettings(patch_size=patch_size, light_samples=2, **extra))


@pytest.mark.parametrize("degrees", [1, 2])
def test_a_narrow_spot_brings_its_flux_to_coarse_patches(degrees):
    # 1 m patches (0.5 m between sample points) under a cone 17-35 mm wide at the floor:
    # every sample point misses it, yet the floor receives all of the cone's flux.
    result = spot_over_floor(degrees, 2.0, 1.0)
    expected = cone_flux(1000.0, np.radians(degrees), 0.15)
    assert floor_flux(result) == pytest.approx(expected, rel=0.02)
    lit = result.direct[:, 0] > 0
    assert 1 <= lit.sum() <= 4                                 # the patches under the cone
    assert result.solution.radiosity[lit, 0] == pytest.approx(RHO * result.direct[lit, 0])
    shown = result.patch_radiance[result.patches.side > 0, 0]
    assert result.patches.areas[result.patches.side > 0] @ shown == pytest.approx(RHO * expected / np.pi,
                                                                                   rel=0.02)


@pytest.mark.parametrize("degrees", [1, 2])
def test_a_narrow_spot_over_fine_patches_gives_the_same_flux(degrees):
    # 5 mm patches (2.5 mm between sample points) resolve the cone: their sample points
    # integrate it, as they always did (no bake: 1600 patches' form factors are not needed).
    floor = [[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0]]
    lamps = Lamps.make([{"kind": "spot", "position": (0.013, -0.021, 1.0), "direction": (0, 0, -1),
                         "power": (1000.0,) * 3, "spot_size": np.radians(degrees), "spot_blend": 0.15,
                         "radius": 0.0}])
    patches = subdivide(check(Scene.from_polygons([floor], rho=RHO, two_sided=False, lamps=lamps)), 0.005)
    assert footprint_lamps(lamps, patches, 2) == []
    lights = DirectLights(lamps, AreaEmitters.none(), AreaEmitters.none(), np.zeros(3))
    direct = direct_irradiance(PatchGeometry(patches), lights, np.zeros(len(patches)), 0, len(patches))
    expected = cone_flux(1000.0, np.radians(degrees), 0.15)
    assert patches.areas @ direct[:, 0] == pytest.approx(expected, rel=0.02)
    coarse = floor_flux(spot_over_floor(degrees, 2.0, 1.0))
    assert coarse == pytest.approx(patches.areas @ direct[:, 0], rel=0.03)


def test_a_narrow_spot_lights_what_it_meets_first():
    # A 20 cm plate halfway down takes the whole cone; the floor under it gets nothing.
    plate = [[-0.1, -0.1, 0.5], [0.1, -0.1, 0.5], [0.1, 0.1, 0.5], [-0.1, 0.1, 0.5]]
    result = spot_over_floor(2, 2.0, 1.0, more=[plate])
    expected = cone_flux(1000.0, np.radians(2), 0.15)
    on_plate = (result.patches.face == 1) & (result.patches.normals[:, 2] > 0)
    assert result.patches.areas[on_plate] @ result.direct[on_plate, 0] == pytest.approx(expected, rel=0.02)
    on_floor = result.patches.face == 0
    assert np.all(result.direct[on_floor] == 0)


def test_a_lamp_near_a_coarse_patch_brings_it_its_flux():
    # A point lamp 5 cm over a 6 m floor cut into 2 m patches: its light peaks within 5 cm
    # of the point under it, far from every sample point. The floor's flux is I·Ω, Ω the
    # solid angle the floor fills seen from the lamp (Van Oosterom & Strackee, per triangle).
    floor = np.array([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], float)
    lamp = np.array([0.1, 0.2, 0.05])
    scene = Scene.from_polygons([floor], rho=RHO, two_sided=False, lamps=Lamps.make(
        [{"kind": "point", "position": lamp, "power": (1000.0,) * 3, "radius": 0.0}]))
    result = bake(scene, BakeSettings(patch_size=2.0, light_samples=2))
    a, b, c, d = floor - lamp
    omega = sum(2 * np.arctan2(abs(np.dot(p, np.cross(q, r))),
                               np.linalg.norm(p) * np.linalg.norm(q) * np.linalg.norm(r) + np.dot(p, q)
                               * np.linalg.norm(r) + np.dot(p, r) * np.linalg.norm(q) + np.dot(q, r) * np.linalg.norm(p))
                for p, q, r in ((a, b, c), (a, c, d)))
    assert floor_flux(result) == pytest.approx(1000.0 / (4 * np.pi) * omega, rel=0.01)


@pytest.mark.parametrize("lamp", [
    {"kind": "spot", "position": (0.1, 0.2, 3.0), "spot_size": np.radians(60)},
    {"kind": "point", "position": (0.1, 0.2, 3.0)},
])
def test_wide_lamps_are_integrated_at_the_sample_points_as_before(lamp):
    # A 60° spot or a point lamp 3 m up lights the floor's 0.7 m patches over many sample
    # points: no ray from the lamp, the patches' direct light is the mean at their midpoints.
    floor = [[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]]
    lamps = Lamps.make([{**lamp, "direction": (0, 0, -1), "power": (1000.0,) * 3, "radius": 0.0}])
    scene = Scene.from_polygons([floor], rho=RHO, two_sided=False, lamps=lamps)
    result = bake(scene, BakeSettings(patch_size=0.7, light_samples=2))
    assert footprint_lamps(lamps, result.patches, 2) == []
    points = result.patches.stratum_points(np.arange(len(result.patches)), 2)
    normals = np.tile(UP, (points.shape[0] * points.shape[1], 1))
    at_points = lamp_irradiance(lamps, points.reshape(-1, 3), normals).reshape(points.shape)
    np.testing.assert_allclose(result.direct, at_points.mean(axis=1), rtol=1e-12)


@pytest.mark.parametrize("theta", [0.3, 1.2, 1.5, np.pi / 2, 1.7, 1.9, 2.2])
@pytest.mark.parametrize("sigma", [0.2, 0.6])
def test_a_sphere_lamp_across_the_horizon_gives_the_cosine_integral_over_its_visible_part(theta, sigma):
    """E·4πd²/P for a sphere of angular radius σ whose centre is θ from the normal, against
    a Monte Carlo integral of max(cos, 0) over its cap of directions, normalised so a
    sphere above the horizon gives cos θ (the point's law): the part above lights a face
    that the centre's cosine, 0 past 90°, leaves dark."""
    from goral.core.lighting import sphere_cosine

    rng = np.random.default_rng(7)
    u, v = rng.random((2, 400_000))
    ct = 1 - u * (1 - np.cos(sigma))
    st = np.sqrt(1 - ct * ct)
    z = -np.sin(theta) * st * np.cos(2 * np.pi * v) + np.cos(theta) * ct      # the cap turned by θ
    cap = 2 * np.pi * (1 - np.cos(sigma))
    expected = np.maximum(z, 0).mean() * cap / (np.pi * np.sin(sigma) ** 2)
    found = sphere_cosine(np.array([np.cos(theta)]), np.array([np.sin(sigma)]))[0]
    assert found == pytest.approx(expected, abs=1.5e-3)
    if theta + sigma < np.pi / 2:
        assert found == pytest.approx(np.cos(theta), rel=1e-12)
