"""The Cycles reference harness, checked against closed forms and measured Cycles values.

Each test builds a tiny scene in code (from Blender's empty factory settings), renders
it with ``cycles_reference`` and compares pixels with what the physics says. The last
section pins the Cycles light conventions Goral's exporter relies on (bpy 5.0.1), so a
Blender upgrade that changes them fails here first.

Renders are 4 to 64 pixels a side at 4 to 256 samples: the file runs in about 3 s on 2 cores.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

# --import-mode=importlib leaves sys.path alone: put this folder on it for the helper.
sys.path.insert(0, str(Path(__file__).resolve().parent))
import cycles_reference as cr  # noqa: E402

RHO = 0.8
HEIGHT = 2.0
POWER = 100.0
CYCLES_POINT_100W = 0.50659      # CYCLES_UNITS.md: ρ = 0.8, 100 W point light 2 m up


# --------------------------------------------------------------------------- scenes

@pytest.fixture
def scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene


def principled(rho, emission=0.0, emission_color=(1, 1, 1), name="Principled"):
    """Near-Lambertian Principled BSDF: roughness 1, specular IOR level 0, metallic 0."""
    material = bpy.data.materials.new(name)
    bsdf = material.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*np.broadcast_to(rho, 3), 1.0)
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    bsdf.inputs["Metallic"].default_value = 0.0
    bsdf.inputs["Emission Color"].default_value = (*emission_color, 1.0)
    bsdf.inputs["Emission Strength"].default_value = emission
    return material


def diffuse(rho, name="Diffuse"):
    """Diffuse BSDF (roughness 0: Lambert) in place of the default Principled BSDF."""
    material = bpy.data.materials.new(name)
    tree = material.node_tree
    tree.nodes.remove(tree.nodes["Principled BSDF"])
    node = tree.nodes.new("ShaderNodeBsdfDiffuse")
    node.inputs["Color"].default_value = (*np.broadcast_to(rho, 3), 1.0)
    node.inputs["Roughness"].default_value = 0.0
    tree.links.new(node.outputs["BSDF"], tree.nodes["Material Output"].inputs["Surface"])
    return material


def emitter(color, strength=1.0, name="Emitter"):
    return principled(0.0, emission=strength, emission_color=color, name=name)


def plane(scene, size, material=None, location=(0, 0, 0), name="Plane", cuts=1):
    """A square in z = 0 (normal +z) of ``cuts``×``cuts`` quads, centred on ``location``."""
    ticks = np.linspace(-size / 2, size / 2, cuts + 1)
    vertices = [(x, y, 0.0) for y in ticks for x in ticks]
    faces = [(j * (cuts + 1) + i, j * (cuts + 1) + i + 1, (j + 1) * (cuts + 1) + i + 1, (j + 1) * (cuts + 1) + i)
             for j in range(cuts) for i in range(cuts)]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices, [], faces)
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    obj.location = location
    if material is not None:
        mesh.materials.append(material)
    return obj


def camera_down(scene, ortho_scale, height=1.0, xy=(0.0, 0.0)):
    """Orthographic camera looking straight down -z: image x = world x, image up = world y."""
    data = bpy.data.cameras.new("Camera")
    data.type = "ORTHO"
    data.ortho_scale = ortho_scale
    data.clip_start, data.clip_end = 0.001, 100.0
    obj = bpy.data.objects.new("Camera", data)
    scene.collection.objects.link(obj)
    obj.location = (*xy, height)
    scene.camera = obj
    return obj


def light(scene, kind, energy, location=(0, 0, HEIGHT), **settings):
    """A light pointing down -z (the default orientation of spot, area and sun lights)."""
    data = bpy.data.lights.new(kind.title(), kind)
    data.energy = energy
    for key, value in settings.items():
        setattr(data, key, value)
    obj = bpy.data.objects.new(kind.title(), data)
    scene.collection.objects.link(obj)
    obj.location = location
    return obj


def lit_floor(scene, material=None, ortho_scale=0.05, xy=(0.0, 0.0)):
    """A large ρ = 0.8 floor seen from above around ``xy`` over a tiny footprint."""
    plane(scene, 200.0, material if material is not None else diffuse(RHO), name="Floor")
    camera_down(scene, ortho_scale, xy=xy)


def irradiance_under(scene, samples, resolution=8):
    """Direct irradiance E = π·pixel/ρ, averaged over the (tiny) view of the floor."""
    cr.configure_reference(scene, samples=samples, resolution=resolution, bounces=0)
    return float(cr.render_passes(scene)["radiance"][..., 0].mean()) * math.pi / RHO


def point_irradiance(distance=HEIGHT):
    return POWER / (4 * math.pi) / distance**2


def furnace(scene, rho, emission=1.0):
    """A camera inside a closed 2 m cube whose faces reflect ρ and emit ``emission``."""
    bpy.ops.mesh.primitive_cube_add(size=2.0)
    bpy.context.object.data.materials.append(principled(rho, emission=emission, name="Furnace"))
    data = bpy.data.cameras.new("Camera")
    camera = bpy.data.objects.new("Camera", data)
    scene.collection.objects.link(camera)
    camera.rotation_euler = (1.0, 0.2, 0.3)     # any view: every direction sees the same
    scene.camera = camera


def render_mean(scene):
    return float(cr.render_passes(scene)["radiance"].mean())


# --------------------------------------------------------------------------- harness

def test_configure_reference_sets_an_unbiased_deterministic_render(scene):
    cr.configure_reference(scene, samples=32, resolution=(48, 24), bounces=20)
    c = scene.cycles
    assert scene.render.engine == "CYCLES" and c.device == "CPU"
    assert (c.samples, c.use_adaptive_sampling, c.use_denoising, c.use_animated_seed) == (32, False, False, False)
    assert (c.pixel_filter_type, c.filter_width) == ("BOX", 1.0)
    assert (c.max_bounces, c.diffuse_bounces, c.glossy_bounces, c.transmission_bounces) == (20, 20, 0, 0)
    assert (c.sample_clamp_direct, c.sample_clamp_indirect) == (0.0, 0.0)
    assert c.film_exposure == 1.0 and scene.view_settings.view_transform == "Standard"
    assert not scene.render.use_persistent_data
    assert (scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage) == (48, 24, 100)


def test_a_lone_emitter_renders_its_strength_times_its_colour(scene, tmp_path):
    strength, color = 3.0, np.array([0.2, 0.5, 1.0])
    # 0.6 m square in a 2 m view over 32 px: its edges cross pixels (at 11.36, 20.96 px, ...).
    plane(scene, 0.6, emitter(color, strength), location=(0.01, -0.02, 0), name="Lamp shade")
    camera_down(scene, 2.0)
    cr.configure_reference(scene, samples=16, resolution=32, bounces=0)
    out = cr.render_passes(scene, path=tmp_path / "emitter")

    assert out["names"] == {1: "Lamp shade"}
    assert out["radiance"].shape == (32, 32, 3) and out["radiance"].dtype == np.float32
    assert out["object_index"].shape == (32, 32) and out["object_index"].dtype.kind == "i"
    assert Path(out["path"]).is_file() and out["path"].endswith(".exr")
    inside = cr.interior_mask(out["object_index"], 1, erode=1)
    assert 40 < inside.sum() < out["object_index"].astype(bool).sum()     # ~9.6² px, eroded
    np.testing.assert_allclose(out["radiance"][inside], np.broadcast_to(strength * color, (inside.sum(), 3)), atol=1e-4)
    mean = cr.per_object_mean(out["radiance"], out["object_index"], out["names"])
    np.testing.assert_allclose(mean["Lamp shade"], strength * color, atol=1e-4)
    # Background: index 0, no world → black; coverage where the index says so.
    assert np.all(out["radiance"][out["object_index"] == 0][:, 0] < strength * color[0])
    assert np.all(out["radiance"][cr.interior_mask(out["object_index"], 0)] == 0)
    # Row 0 is the top: the square sits 0.02 m below the centre, so more empty rows on top.
    rows = np.flatnonzero(out["object_index"].any(axis=1))
    assert rows[0] > 31 - rows[-1]
    # The scene's own pass indices come back after the render.
    assert scene.objects["Lamp shade"].pass_index == 0


def test_edge_pixels_mix_objects_and_erosion_drops_them(scene):
    # Two touching emitters, red and green; their shared edge crosses a pixel at 30 %.
    plane(scene, 1.0, emitter((1, 0, 0), name="Red"), location=(-0.47, 0, 0), name="Red")
    plane(scene, 1.0, emitter((0, 1, 0), name="Green"), location=(0.53, 0, 0), name="Green")
    camera_down(scene, 1.0)
    cr.configure_reference(scene, samples=64, resolution=10, bounces=0)
    out = cr.render_passes(scene)
    edge = out["radiance"][5, 5]
    assert 0.2 < edge[0] < 0.4 and abs(edge[0] + edge[1] - 1) < 1e-5     # a box-filtered mix
    assert out["object_index"][5, 5] in (1, 2)                             # labelled with one of them
    raw = cr.per_object_mean(out["radiance"], out["object_index"], out["names"], erode=0)
    eroded = cr.per_object_mean(out["radiance"], out["object_index"], out["names"], erode=1)
    assert max(abs(raw["Red"][1]), abs(raw["Green"][0])) > 0.01
    np.testing.assert_allclose(eroded["Red"], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(eroded["Green"], [0, 1, 0], atol=1e-6)


def test_renders_repeat_bit_for_bit(scene):
    furnace(scene, 0.5)
    cr.configure_reference(scene, samples=4, resolution=16, bounces=8)
    first = cr.render_passes(scene)["radiance"]
    second = cr.render_passes(scene)["radiance"]
    assert first.std() > 0.01                 # noisy, so equality means the same samples
    assert np.array_equal(first, second)


def test_collection_instances_report_the_instanced_objects_index(scene):
    source = bpy.data.collections.new("Source")            # not linked to the scene
    tile = plane(scene, 0.4, emitter((1, 1, 1)), name="Tile")
    scene.collection.objects.unlink(tile)
    source.objects.link(tile)
    plane(scene, 0.4, emitter((0, 0, 1), name="Blue"), location=(0, 0.6, 0), name="Solo")
    for k, x in enumerate((-0.5, 0.5)):
        empty = bpy.data.objects.new(f"Instancer {k}", None)
        empty.instance_type, empty.instance_collection = "COLLECTION", source
        empty.location = (x, 0, 0)
        empty.pass_index = 7 + k
        scene.collection.objects.link(empty)
    camera_down(scene, 2.0)
    cr.configure_reference(scene, samples=4, resolution=16, bounces=0)
    out = cr.render_passes(scene)
    assert out["names"] == {1: "Solo", 2: "Tile"}
    left, right = out["object_index"][8, 2:6], out["object_index"][8, 10:14]
    assert np.all(left == 2) and np.all(right == 2)       # both instances: Tile's index
    assert set(np.unique(out["object_index"])) == {0, 1, 2}
    assert bpy.data.objects["Instancer 0"].pass_index == 7  # restored afterwards


def test_any_scene_and_view_layer_renders(scene):
    other = bpy.data.scenes.new("Other")                   # not the context's scene
    plane(other, 1.0, emitter((0.3, 0.6, 0.9)), name="Card")
    camera_down(other, 2.0)
    other.view_layers.new("Second")                        # never evaluated: no depsgraph yet
    cr.configure_reference(other, samples=4, resolution=16, bounces=0)
    for layer in ("ViewLayer", "Second"):
        out = cr.render_passes(other, view_layer=layer)
        assert out["names"] == {1: "Card"}
        np.testing.assert_allclose(out["radiance"][8, 8], (0.3, 0.6, 0.9), atol=1e-6)
    assert all(layer.use for layer in other.view_layers)
    with pytest.raises(ValueError):
        cr.configure_reference(other, resolution=(32, 2))  # Blender would clamp to 4 rows


def test_point_light_gives_the_measured_centre_pixel(scene):
    lit_floor(scene)
    light(scene, "POINT", POWER, shadow_soft_size=0.0, use_soft_falloff=False)
    cr.configure_reference(scene, samples=4, resolution=8, bounces=0)
    pixel = cr.render_passes(scene)["radiance"]
    assert pixel[3:5, 3:5].mean() == pytest.approx(CYCLES_POINT_100W, rel=1e-3)
    assert pixel[3:5, 3:5].mean() == pytest.approx(RHO / math.pi * point_irradiance(), rel=1e-3)


@pytest.mark.parametrize("rho", [0.5, 0.9])
def test_furnace_converges_to_the_geometric_series(scene, rho):
    # B = E + ρB → 1/(1 − ρ). 0.9 needs ~40 bounces for 1 %: the default 64 has room.
    furnace(scene, rho)
    cr.configure_reference(scene, samples=32, resolution=16)
    assert render_mean(scene) == pytest.approx(1 / (1 - rho), rel=0.02)


@pytest.mark.parametrize("bounces", [0, 1, 3])
def test_diffuse_bounces_b_gather_b_plus_2_path_vertices(scene, bounces):
    furnace(scene, 0.5)
    cr.configure_reference(scene, samples=32, resolution=16, bounces=bounces)
    assert render_mean(scene) == pytest.approx(2 * (1 - 0.5 ** (bounces + 2)), rel=0.01)


def test_a_bright_furnace_needs_clamping_off(scene):
    # Radiance is linear in emission: 200 → 400. Cycles' default indirect clamp (10)
    # cuts the bright bounces (to 84 % here; 61 % in a room lit by a 1000 W lamp 0.1 m
    # from a wall); the reference does not clamp.
    furnace(scene, 0.5, emission=200.0)
    cr.configure_reference(scene, samples=32, resolution=16, bounces=16)
    assert render_mean(scene) == pytest.approx(400.0, rel=0.005)
    scene.cycles.sample_clamp_indirect = 10.0
    assert render_mean(scene) < 0.9 * 400.0


def test_cycles_defaults_are_biased_for_bright_interiors(scene):
    # What configure_reference guards against: 4 diffuse bounces reach
    # 1 − 0.9⁶ = 47 % of a ρ = 0.9 furnace (ρ = 0.5 still gets 98.4 %).
    furnace(scene, 0.9)
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 32
    scene.cycles.use_denoising = scene.cycles.use_adaptive_sampling = False
    scene.render.resolution_x = scene.render.resolution_y = 16
    scene.render.resolution_percentage = 100
    assert scene.cycles.diffuse_bounces == 4 and scene.cycles.sample_clamp_indirect == 10
    assert render_mean(scene) == pytest.approx(10 * (1 - 0.9**6), rel=0.02)


def test_emission_override_renders_the_colour_attribute(scene):
    # Corner attribute: a different colour per face of a 2×2 quad plane;
    # point attribute on a second plane: red ramps linearly along x, interpolated.
    quads = plane(scene, 1.0, principled(0.5, name="Own"), location=(-0.55, 0, 0), name="Quads", cuts=2)
    colours = np.array([[0.1, 0.2, 0.3], [0.9, 0.0, 0.0], [0.0, 0.7, 0.0], [0.25, 0.5, 4.0]])
    attribute = quads.data.color_attributes.new("Goral", "FLOAT_COLOR", "CORNER")
    for polygon, colour in zip(quads.data.polygons, colours):
        for corner in polygon.loop_indices:
            attribute.data[corner].color = (*colour, 1.0)
    ramp = plane(scene, 1.0, None, location=(0.55, 0, 0), name="Ramp")
    ramp_attribute = ramp.data.color_attributes.new("Goral", "FLOAT_COLOR", "POINT")
    for vertex, value in zip(ramp.data.vertices, ramp_attribute.data):
        value.color = (vertex.co.x + 0.5, 0.5, 0.0, 1.0)
    plane(scene, 0.4, principled(0.5), location=(0, 0.8, 0), name="Bare")   # no attribute
    light(scene, "SUN", 5.0)
    camera_down(scene, 2.2)
    cr.configure_reference(scene, samples=64, resolution=44, bounces=4)

    with cr.emission_override(scene) as material:
        assert all(layer.material_override == material for layer in scene.view_layers)
        out = cr.render_passes(scene)
    assert scene.view_layers[0].material_override is None
    assert quads.data.materials[0].name == "Own" and "Goral emission override" not in bpy.data.materials

    ids = {name: index for index, name in out["names"].items()}
    # Quads: faces in from_pydata order: (−x,−y), (+x,−y), (−x,+y), (+x,+y); row 0 is +y.
    face_pixels = {0: (27, 7), 1: (27, 15), 2: (16, 7), 3: (16, 15)}  # inside each face, ≥ 2 px from edges
    for face, (row, col) in face_pixels.items():
        assert out["object_index"][row, col] == ids["Quads"]
        np.testing.assert_allclose(out["radiance"][row, col], colours[face], atol=1e-5)
    # Ramp: pixel centres at x = −1.1 + (col + 0.5)·0.05, red = x − 0.55 + 0.5. A pixel
    # averages 64 random points of its 0.05 m square: ±0.05/√(12·64) = ±0.0018 around that.
    ramp_mask = cr.interior_mask(out["object_index"], ids["Ramp"], erode=1)
    rows, cols = np.nonzero(ramp_mask)
    error = out["radiance"][rows, cols, 0] - (-1.1 + (cols + 0.5) * 0.05 - 0.05)
    assert np.abs(error).max() < 0.008 and abs(error.mean()) < 5e-4
    np.testing.assert_allclose(out["radiance"][rows, cols, 1], 0.5, atol=1e-5)
    bare = cr.interior_mask(out["object_index"], ids["Bare"], erode=1)
    assert bare.any() and np.all(out["radiance"][bare] == 0)


def test_per_object_mean_and_block_means_on_arrays():
    index = np.zeros((6, 8), int)
    index[1:5, 1:4] = 1
    index[:, 5:] = 2
    image = np.zeros((6, 8, 3))
    image[index == 1] = (1, 2, 3)
    image[index == 2] = (4, 5, 6)
    image[1, 1] = (100, 100, 100)            # an edge pixel of object 1
    means = cr.per_object_mean(image, index, {1: "one", 2: "two", 3: "absent"}, erode=1)
    assert means == {"one": [1.0, 2.0, 3.0], "two": [4.0, 5.0, 6.0]}
    # Object 1 is 4×3: one erosion step leaves its two middle pixels; the image border
    # is not an object border, so object 2 keeps its right column.
    assert cr.interior_mask(index, 1).sum() == 2 and cr.interior_mask(index, 2)[:, 7].all()

    ramp = np.arange(16 * 24, dtype=float).reshape(16, 24)
    blocks = cr.block_means(np.stack([ramp, -ramp, 0 * ramp], -1), block=8)
    assert blocks.shape == (2, 3, 3)
    assert blocks[1, 2, 0] == ramp[8:, 16:].mean() and blocks[0, 0, 1] == -ramp[:8, :8].mean()
    with pytest.raises(ValueError):
        cr.block_means(ramp[:, :20])


# --------------------------------------------------------------- Cycles conventions
# Measured facts the exporter relies on; see the findings in the test docstrings.

def test_principled_roughness_1_specular_0_is_lambertian(scene):
    """Principled (roughness 1, specular IOR level 0, metallic 0) renders the Diffuse BSDF's
    pixels, for light at 0°–63° from the normal, seen at 0° and 60°; and Lambert's law."""
    n, width = 32, 4.0                          # floor x from 0 to 4 m, 0.125 m pixels

    def strip(material, tilt):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        s = bpy.context.scene
        lit_floor(s, material(), ortho_scale=width, xy=(width / 2, 0.0))
        light(s, "POINT", POWER, shadow_soft_size=0.0, use_soft_falloff=False)
        t = math.radians(tilt)                  # same floor footprint along x, seen from the side
        s.camera.location = (width / 2 + 3 * math.sin(t), 0, 3 * math.cos(t))
        s.camera.rotation_euler = (0, t, 0)
        s.camera.data.ortho_scale = width * math.cos(t)
        cr.configure_reference(s, samples=16, resolution=(n, 4), bounces=0)
        return cr.render_passes(s)["radiance"][..., 0]

    for tilt in (0, 60):
        np.testing.assert_allclose(strip(lambda: principled(RHO), tilt), strip(lambda: diffuse(RHO), tilt), rtol=1e-5)
    # Lambert: ρ/π · I·cos θ/d², averaged over each pixel's 0.125 m square.
    sub = (np.arange(16) + 0.5) / 16
    x = ((np.arange(n)[:, None] + sub) * width / n)[None, :, None, :]
    y = ((np.arange(4)[:, None] + sub) * width / n - 2 * width / n)[:, None, :, None]
    lambert = (RHO / math.pi * POWER / (4 * math.pi) * HEIGHT / (x**2 + y**2 + HEIGHT**2) ** 1.5).mean(axis=(2, 3))
    np.testing.assert_allclose(strip(lambda: diffuse(RHO), 0), lambert, rtol=5e-3)


@pytest.mark.parametrize("radius", [0.1, 0.5])
def test_point_radius_and_soft_falloff(scene, radius):
    # A sphere light (soft falloff off) lights a facing point like a point light;
    # soft falloff scales irradiance by d²/(d² + r²) (the pre-4.0 disk impostor).
    lit_floor(scene)
    lamp = light(scene, "POINT", POWER, shadow_soft_size=radius, use_soft_falloff=False)
    assert irradiance_under(scene, 64) == pytest.approx(point_irradiance(), rel=1e-3)
    lamp.data.use_soft_falloff = True
    factor = HEIGHT**2 / (HEIGHT**2 + radius**2)
    assert irradiance_under(scene, 64) == pytest.approx(point_irradiance() * factor, rel=1e-3)


def test_spot_cone_edge_is_a_smoothstep_in_cosine(scene):
    # Goral's core.lighting.spot_falloff: smoothstep((cos θ − cos(size/2)) / (blend·(1 − cos(size/2)))).
    size, blend = math.radians(60), 0.15
    lo, hi, n = 0.95, 1.2, 50                  # ground x across the edge (27.6°–30°: x 1.046–1.155)
    lit_floor(scene, ortho_scale=hi - lo, xy=((lo + hi) / 2, 0.0))
    light(scene, "SPOT", POWER, shadow_soft_size=0.0, use_soft_falloff=False, spot_size=size, spot_blend=blend)
    cr.configure_reference(scene, samples=16, resolution=(n, 4), bounces=0)
    pixels = cr.render_passes(scene)["radiance"][..., 0].mean(0)
    x = lo + (np.arange(n) + 0.5) / n * (hi - lo)
    distance = np.hypot(x, HEIGHT)
    cos_axis = HEIGHT / distance
    point = RHO / math.pi * POWER / (4 * math.pi) * cos_axis / distance**2
    t = np.clip((cos_axis - math.cos(size / 2)) / (blend * (1 - math.cos(size / 2))), 0, 1)
    np.testing.assert_allclose(pixels / point, t * t * (3 - 2 * t), atol=2e-3)


@pytest.mark.parametrize("tilt, angle, expected", [
    (0, 10, 3.0), (0, 180, 3.0),          # whole disc above the horizon: E = strength·cos
    (60, 30, 1.5),
    (60, 90, 1.5433),                     # disc crosses the horizon: uniform cap, L = S/(π sin²(α/2))
])
def test_sun_angle_matters_only_across_the_horizon(scene, tilt, angle, expected):
    lit_floor(scene)
    sun = light(scene, "SUN", 3.0, angle=math.radians(angle))
    sun.rotation_euler = (math.radians(tilt), 0, 0)
    assert irradiance_under(scene, 128) == pytest.approx(expected, rel=2e-3)


def _area_irradiance(shape, size_x, size_y, spread=math.pi, normalize=True, n=600):
    """E under the centre of a downward area light, by quadrature: L·f(a)·cos²/r² over the light.

    L = P/(π·A) (normalize on) or P/π (off: power per square metre); the spread
    factor is Cycles' soft-box f(a) = max(tan h − tan a, 0)/(tan h − h), h = spread/2.
    """
    u = (np.arange(n) + 0.5) / n - 0.5
    x, y = np.meshgrid(u * size_x, u * size_y)
    inside = np.ones_like(x, bool) if shape in ("SQUARE", "RECTANGLE") else (2 * x / size_x) ** 2 + (2 * y / size_y) ** 2 <= 1
    area = size_x * size_y * (1 if shape in ("SQUARE", "RECTANGLE") else math.pi / 4)
    radiance = POWER / (math.pi * (area if normalize else 1.0))
    r2 = x**2 + y**2 + HEIGHT**2
    h = spread / 2
    f = 1.0 if spread >= math.pi else np.maximum(math.tan(h) - np.sqrt(x**2 + y**2) / HEIGHT, 0) / (math.tan(h) - h)
    return float((radiance * f * HEIGHT**2 / r2**2 * inside).sum() * size_x * size_y / n**2)


@pytest.mark.parametrize("settings, expected", [
    (dict(shape="DISK", size=1.0), POWER * 0.25 / 4.25 / (math.pi * 0.25)),       # π·L·F, F = R²/(h²+R²): 7.4896
    (dict(shape="ELLIPSE", size=1.0, size_y=0.5), _area_irradiance("ELLIPSE", 1.0, 0.5)),
    (dict(shape="SQUARE", size=1.0, spread=math.radians(90)), _area_irradiance("SQUARE", 1, 1, math.radians(90))),
    (dict(shape="DISK", size=1.0, spread=math.radians(10)), POWER / (math.pi * 0.25)),   # collimated: P/A
    (dict(shape="SQUARE", size=2.0, normalize=False), _area_irradiance("SQUARE", 2, 2, normalize=False)),
    (dict(shape="SQUARE", size=1.0, exposure=1.5), _area_irradiance("SQUARE", 1, 1) * 2**1.5),
], ids=["disk", "ellipse", "spread90", "spread10", "normalize_off", "exposure"])
def test_area_light_shapes_spread_normalize_and_exposure(scene, settings, expected):
    lit_floor(scene)
    light(scene, "AREA", POWER, **settings)
    assert irradiance_under(scene, 256) == pytest.approx(expected, rel=2e-3)


def test_light_exposure_doubles_per_stop(scene):
    lit_floor(scene)
    light(scene, "POINT", POWER, shadow_soft_size=0.0, use_soft_falloff=False, exposure=-2.0)
    assert irradiance_under(scene, 4) == pytest.approx(point_irradiance() / 4, rel=1e-3)
