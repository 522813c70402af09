"""Goral's bake against Cycles' render of the same scene: materials, lights, the Cornell box, write-back.

Each scene is built in code (or loaded from sample_scenes), baked with ``python -m goral
bake`` as a user runs it, and rendered by Cycles through ``cycles_reference`` (no
denoiser, no clamping, enough diffuse bounces). Pixel statistics are compared over the
*same* pixels: the Cycles object-index mask, eroded by one pixel so no edge pixel mixes
two objects, selects pixels in both Cycles' image and Goral's own ``--render`` EXR.

Near-black channels: a channel is compared relative to the larger of its own value and a
tenth of the object's brightest channel (``FLOOR``), so a red wall's blue channel is held
to 5 % of a tenth of its red, not to 5 % of almost nothing.
"""

from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import bpy
import numpy as np
import OpenImageIO as oiio
import pytest
from mathutils import Vector

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: find the helpers
import blends  # noqa: E402
import cycles_reference as cr  # noqa: E402

FLOOR = 0.1            # near-black channels are compared relative to FLOOR × the brightest one
WIDTH, HEIGHT = 64, 48  # the room's view: ~300 block pixels, ~900 floor pixels after erosion
GORAL = ["--patch-size", "0.125", "--form-factors", "hemisphere", "--aa", "4"]  # 1472 patches


# --------------------------------------------------------------------------- helpers

def principled(name, base, emission=(1.0, 1.0, 1.0), strength=0.0):
    """Principled BSDF that Cycles renders as Lambert: roughness 1, specular IOR level 0."""
    mat = blends.material(name, base, emission, strength)
    node = mat.node_tree.nodes["Principled BSDF"]
    node.inputs["Roughness"].default_value = 1.0
    node.inputs["Specular IOR Level"].default_value = 0.0
    return mat


def shader_material(name, build):
    """A material whose output is fed by ``build(tree)`` (which returns the shader socket)."""
    mat = bpy.data.materials.new(name)
    tree = mat.node_tree
    tree.nodes.remove(tree.nodes["Principled BSDF"])
    tree.links.new(build(tree), tree.nodes["Material Output"].inputs["Surface"])
    return mat


def diffuse_node(tree, colour):
    node = tree.nodes.new("ShaderNodeBsdfDiffuse")
    node.inputs["Color"].default_value = (*colour, 1.0)
    node.inputs["Roughness"].default_value = 0.0          # Lambert, not Oren–Nayar
    return node.outputs["BSDF"]


def emission_node(tree, colour, strength):
    node = tree.nodes.new("ShaderNodeEmission")
    node.inputs["Color"].default_value = (*colour, 1.0)
    node.inputs["Strength"].default_value = strength
    return node.outputs["Emission"]


def aim(obj, eye, target):
    """Put ``obj`` at ``eye`` with its -Z towards ``target`` and +Y up (cameras, spots, areas, suns)."""
    eye = Vector(eye)
    obj.location = eye
    obj.rotation_euler = (Vector(target) - eye).to_track_quat("-Z", "Y").to_euler()


def lamp(scene, kind, energy, eye, target=(0.0, 0.0, 0.0), **settings):
    data = bpy.data.lights.new(kind.title(), kind)
    data.energy = energy
    for key, value in settings.items():
        setattr(data, key, value)
    obj = bpy.data.objects.new(kind.title(), data)
    obj.visible_camera = False           # Goral's render never shows lights; keep Cycles' the same
    scene.collection.objects.link(obj)
    aim(obj, eye, target)
    return obj


def read_exr(path) -> np.ndarray:
    image = oiio.ImageInput.open(str(path))
    spec = image.spec()
    pixels = np.asarray(image.read_image(format="float"), np.float32).reshape(spec.height, spec.width, -1)
    image.close()
    return pixels[..., :3]


def relative_error(goral, cycles) -> np.ndarray:
    """Per-channel |goral − cycles| relative to max(cycles, FLOOR × brightest channel)."""
    goral, cycles = np.asarray(goral, float), np.asarray(cycles, float)
    return np.abs(goral - cycles) / np.maximum(cycles, FLOOR * cycles.max())


def table(rows) -> str:
    """Goral vs Cycles per object, for failure messages and -s runs."""
    lines = [f"{'object':<12} {'Cycles':>26} {'Goral':>26} {'diff %':>20} {'report (area mean)':>26}"]
    for name, cycles, goral, extra in rows:
        diff = 100 * (np.asarray(goral) / np.maximum(np.asarray(cycles), 1e-12) - 1)
        fmt = lambda v: " ".join(f"{x:8.4f}" for x in v)  # noqa: E731
        lines.append(f"{name:<12} {fmt(cycles):>26} {fmt(goral):>26} "
                     f"{' '.join(f'{d:+6.2f}' for d in diff):>20} {fmt(extra) if extra else '':>26}")
    return "\n".join(lines)


def bake_and_render(tmp_path, source: Path, resolution, flags, cache: Path):
    """Goral's bake and render of ``source``; returns (report, Goral image, baked .blend)."""
    baked, image, report = tmp_path / "baked.blend", tmp_path / "goral.exr", tmp_path / "report.json"
    done = blends.bake(source, "-o", baked, "--render", image, "--resolution", "x".join(map(str, resolution)),
                       "--report", report, "--cache", cache, "--quiet", *flags)
    assert done.returncode == 0, done.stderr
    return blends.report(report), read_exr(image), baked


def cycles_passes(source: Path, resolution, samples: int, bounces: int = cr.DEFAULT_BOUNCES) -> dict:
    bpy.ops.wm.open_mainfile(filepath=str(source), load_ui=False)
    scene = cr.configure_reference(bpy.context.scene, samples=samples, resolution=resolution, bounces=bounces)
    return cr.render_passes(scene)


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    """One form-factor cache for the module: most scenes share the room's geometry."""
    return tmp_path_factory.mktemp("form_factors")


# --------------------------------------------------------------- 1. materials and lights
# The room: a floor, a back wall and a red left wall around a 0.5 m block, seen from the
# front; open to the world on two sides, so Cycles' paths end quickly. Each material set-up
# is on the block (the texture on the floor) under the radius-0 point lamp; each light
# lights the room of Principled greys alone. Measured with bpy 5.0.1: Goral is 0–2.5 %
# below Cycles on every object (the spot's dim back wall +2.6 %), which is patch size: at
# 6.25 cm patches the point-lit block's −2.3 % becomes −0.5 % and the floor's −1 % −0.15 %.
# The report's area-weighted mean is printed beside the pixel means but not compared: it
# weights every front patch alike, seen or not (the block's bottom and back, the floor
# under it), where the pixels weight what the camera sees by its projected size; test 3
# compares it where the two weightings agree.

def room(subject=None, floor=None) -> bpy.types.Scene:
    """``subject`` and ``floor`` make the block's and the floor's materials (after the reset)."""
    scene = blends.empty_scene()
    grey = principled("Room", (0.7, 0.7, 0.7))
    floor = blends.mesh_object(scene, "Floor", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [(0, 1, 2, 3)],
                               floor() if floor else grey)
    floor.data.uv_layers.new(name="UVMap").uv.foreach_set("vector", np.float32([0, 0, 1, 0, 1, 1, 0, 1]))
    blends.mesh_object(scene, "Back Wall", [(-1, 1, 0), (1, 1, 0), (1, 1, 1.5), (-1, 1, 1.5)], [(0, 1, 2, 3)],
                       grey)
    blends.mesh_object(scene, "Left Wall", [(-1, -1, 0), (-1, 1, 0), (-1, 1, 1.5), (-1, -1, 1.5)],
                       [(0, 1, 2, 3)], principled("Red", (0.7, 0.15, 0.1)))
    h = 0.25
    corners = [(x, y, z) for z in (0, 2 * h) for y in (-h, h) for x in (-h, h)]
    blends.mesh_object(scene, "Block", [(0.25 + x, 0.2 + y, z) for x, y, z in corners],
                       [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)],
                       subject() if subject else principled("Blue", (0.2, 0.5, 0.8)))
    aim(blends.camera(scene), (0.6, -3.0, 1.6), (0.0, 0.1, 0.5))
    blends.world(scene)
    return scene


def point_lamp(scene, **settings):
    return lamp(scene, "POINT", 150.0, (-0.3, -0.4, 1.3), **settings)


def checker(size=64, tiles=8) -> bpy.types.Image:
    """An sRGB byte checker of two colours, packed into the file.

    Eight texels a tile: Cycles blends the texels at a tile's edge in sRGB and decodes after,
    which makes this checker's red 6 % darker than its texels' linear mean (Goral's lookup
    now does the same; converting first, it came out +4.8 % on the floor).
    """
    ij = np.indices((size, size)) // (size // tiles)
    odd = ((ij[0] + ij[1]) % 2).astype(bool)
    rgb = np.where(odd[..., None], np.float32([0.9, 0.8, 0.3]), np.float32([0.2, 0.35, 0.6]))
    image = bpy.data.images.new("Checker", size, size)
    image.colorspace_settings.name = "sRGB"
    image.pixels.foreach_set(np.concatenate([rgb, np.ones((size, size, 1), np.float32)], -1).ravel())
    image.pack()
    return image


def textured_floor() -> bpy.types.Material:
    mat = principled("Tiles", (0.8, 0.8, 0.8))
    texture = mat.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = checker()
    mat.node_tree.links.new(texture.outputs["Color"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    return mat


MATERIALS = {
    "principled base colour": lambda: room(lambda: principled("Blue", (0.2, 0.5, 0.8))),
    "diffuse bsdf": lambda: room(lambda: shader_material("Diffuse", lambda t: diffuse_node(t, (0.8, 0.45, 0.2)))),
    "emission shader": lambda: room(lambda: shader_material("Glow", lambda t: emission_node(t, (1, 0.6, 0.2), 2.0))),
    "mix shader": lambda: room(lambda: shader_material("Mix", _mix)),
    "principled emission": lambda: room(lambda: principled("Glowing", (0.5, 0.5, 0.5), (1.0, 0.5, 0.25), 1.5)),
    "image texture": lambda: room(floor=textured_floor),
}


def _mix(tree):
    mix = tree.nodes.new("ShaderNodeMixShader")
    mix.inputs["Fac"].default_value = 0.3
    tree.links.new(diffuse_node(tree, (0.2, 0.5, 0.8)), mix.inputs[1])
    tree.links.new(emission_node(tree, (1.0, 0.7, 0.3), 2.0), mix.inputs[2])
    return mix.outputs["Shader"]


LIGHTS = {
    "point": lambda s: point_lamp(s, shadow_soft_size=0.0, use_soft_falloff=False),
    "point radius soft falloff": lambda s: point_lamp(s, shadow_soft_size=0.25, use_soft_falloff=True),
    "spot cone blend": lambda s: lamp(s, "SPOT", 300.0, (-0.4, -0.6, 1.6), (0.1, 0.2, 0.0), spot_size=math.radians(50),
                                      spot_blend=0.4, shadow_soft_size=0.0),
    "sun": lambda s: lamp(s, "SUN", 2.5, (-1.0, -0.6, 1.2)),
    "area square": lambda s: lamp(s, "AREA", 120.0, (-0.2, -0.3, 1.4), (0.1, 0.3, 0.0), shape="SQUARE", size=0.7),
    "area disk": lambda s: lamp(s, "AREA", 120.0, (-0.2, -0.3, 1.4), (0.1, 0.3, 0.0), shape="DISK", size=0.7),
    "area rectangle": lambda s: lamp(s, "AREA", 120.0, (-0.2, -0.3, 1.4), (0.1, 0.3, 0.0), shape="RECTANGLE",
                                     size=1.0, size_y=0.3),
    "area spread 60": lambda s: lamp(s, "AREA", 120.0, (-0.2, -0.3, 1.4), (0.1, 0.3, 0.0), shape="SQUARE", size=0.7,
                                     spread=math.radians(60)),
    "area unnormalized exposure": lambda s: lamp(s, "AREA", 100.0, (-0.2, -0.3, 1.4), (0.1, 0.3, 0.0),
                                                 shape="RECTANGLE", size=1.0, size_y=0.5, normalize=False,
                                                 exposure=1.0),
    "world": lambda s: blends.world(s, (0.5, 0.7, 1.0), 1.2),
}

SETUPS = {**{f"material: {k}": (v, LIGHTS["point"]) for k, v in MATERIALS.items()},
          **{f"light: {k}": (room, v) for k, v in LIGHTS.items()}}


@pytest.mark.parametrize("setup", SETUPS)
def test_each_material_and_light_matches_cycles_per_object(tmp_path, cache, setup):
    build, light = SETUPS[setup]
    scene = build()
    light(scene)
    source = blends.save(tmp_path / "scene.blend")
    report, goral, _ = bake_and_render(tmp_path, source, (WIDTH, HEIGHT), GORAL, cache)
    passes = cycles_passes(source, (WIDTH, HEIGHT), samples=128)
    index, names = passes["object_index"], passes["names"]
    cycles = cr.per_object_mean(passes["radiance"], index, names)
    ours = cr.per_object_mean(goral, index, names)
    assert set(cycles) == {"Floor", "Back Wall", "Left Wall", "Block"}       # the camera sees everything
    rows = [(name, cycles[name], ours[name], report["objects"][name]["mean_radiance"]) for name in cycles]
    errors = {name: relative_error(ours[name], cycles[name]).max() for name in cycles}
    assert max(errors.values()) < 0.05, f"{setup}\n{table(rows)}"
    print(f"\n{setup}\n{table(rows)}")


# --------------------------------------------------------------------- 2. the Cornell box
# 64×64, Goral at 1.75 cm patches (6528) by the default method (sparse, 256 rays per patch,
# final gather of 256 rays per node), Cycles at 2048 spp (at 1024 its noise alone moves the
# median block error from 1.3 % to 2 %). Measured with bpy 5.0.1 over the 60 blocks without
# the light: median error 0.72 %, 57 of 60 within 5 %, the worst 6.2 %, the image mean
# −0.7 %. (Nodal averages of dense hemisphere form factors gave 1.4 %, 51, 9.9 %, −0.9 %:
# the gather removed the flattened corner creases and most of the shadow error.)
# Blocks beyond 5 % are in the short block's deep shadow on the floor (radiance ~0.01, by
# the floor's open front edge) and the gather's noise. So the test holds the statistics,
# not every block.
#
# The four blocks holding the light's outline are left out. A block mean there is a
# sub-pixel measurement of an edge between radiance 11 and 0.05 (0.02 px of edge moves it
# 3 %), and Cycles sees more there than the geometry: the light's material is backface
# culled, so Goral emits from its lower side only, but Cycles emits from both and, through
# the 0.1 mm gap between the light and the ceiling, the camera sees the lit ceiling above
# the light's near edge (Cycles: 6.9 % of the edge's pixel row lit, geometry 4.7 %;
# rendering the light alone gives the geometric 5 %).
# Image-border blocks stay in: the box's open front is geometry both renderers draw alike.

CORNELL = ["--patch-size", "0.0175", "--aa", "16"]


def test_the_cornell_box_agrees_with_cycles_on_8x8_block_means(tmp_path, cache):
    source = tmp_path / "cornell_box.blend"
    shutil.copy(blends.SAMPLES / "cornell_box.blend", source)
    report, goral, _ = bake_and_render(tmp_path, source, (64, 64), CORNELL, cache)
    passes = cycles_passes(source, (64, 64), samples=2048)
    cycles = passes["radiance"]
    light = {name: index for index, name in passes["names"].items()}["Ceiling Light"]
    away = cr.interior_mask(passes["object_index"] != light, True, erode=1)   # no light pixel within 1 px
    keep = cr.block_means(away.astype(float), 8) == 1
    ours, theirs = cr.block_means(goral, 8), cr.block_means(cycles, 8)
    grid = np.array([[relative_error(a, b).max() for a, b in zip(*rows)] for rows in zip(ours, theirs)])
    error = grid[keep]
    image = 100 * (goral.mean((0, 1)) / cycles.mean((0, 1)) - 1)
    summary = (f"{keep.sum()} blocks; median {100 * np.median(error):.2f} %, {np.sum(error < 0.05)} within 5 %, "
               f"worst {100 * error.max():.1f} %; image mean {np.round(image, 2)} %\n"
               f"block errors % (the light's four blocks are not held to them):\n{np.round(100 * grid, 1)}")
    print(f"\nCornell box, {report['patches']} patches: {summary}")
    assert keep.sum() == 60                                  # the light's outline spans 4 blocks
    np.testing.assert_allclose(goral.mean((0, 1)), cycles.mean((0, 1)), rtol=0.02, err_msg=summary)
    assert np.median(error) < 0.015, summary
    assert np.mean(error < 0.05) >= 0.9, summary             # 54 of 60
    assert error.max() < 0.10, summary


# ------------------------------------------------------------ 3. the baked colours in Cycles
# The attribute lives on the user's mesh corners, so a quad floor would carry only 4 values:
# here every face is one patch (faces of 10 cm, patches of at most 10.1 cm). The floor and
# wall are flat shaded, so each face is its own surface and its corners carry its patch's
# radiance; the sphere is smooth, so its corners carry node averages that Cycles, like
# Goral's render, interpolates across each triangle. An orthographic camera 45° above the
# floor sees floor and wall face-on but foreshortened alike, each pixel covering the same
# area: summed over an object rendered alone, the pixels give its area-weighted mean, the
# report's number. That holds for the flat objects; for all three the Cycles pixels are
# also compared with Goral's own render over the same (eroded) pixels.

EDGE = 0.1
VIEW = (0.0, math.cos(math.pi / 4), -math.sin(math.pi / 4))   # the camera's forward direction
ORTHO_SCALE, SIDE = 1.8, 64


def grid(scene, name, origin, along, up, cuts, mat):
    """A flat-shaded grid of cuts[0] × cuts[1] square faces of EDGE metres from ``origin``."""
    origin, along, up = (np.asarray(v, float) for v in (origin, along, up))
    i, j = np.meshgrid(np.arange(cuts[0] + 1), np.arange(cuts[1] + 1), indexing="xy")
    vertices = origin + EDGE * (i.reshape(-1, 1) * along + j.reshape(-1, 1) * up)
    row = cuts[0] + 1
    faces = [(b * row + a, b * row + a + 1, (b + 1) * row + a + 1, (b + 1) * row + a)
             for b in range(cuts[1]) for a in range(cuts[0])]
    return blends.mesh_object(scene, name, vertices, faces, mat)


def baked_scene(tmp_path) -> Path:
    scene = blends.empty_scene()
    grey, blue = principled("Grey", (0.7, 0.7, 0.7)), principled("Blue", (0.2, 0.4, 0.8))
    grid(scene, "Floor", (-0.8, -0.8, 0.0), (1, 0, 0), (0, 1, 0), (16, 16), grey)       # normal +z
    grid(scene, "Wall", (-0.8, 0.8, 0.0), (1, 0, 0), (0, 0, 1), (16, 8), principled("Red", (0.7, 0.2, 0.1)))
    bpy.ops.mesh.primitive_uv_sphere_add(segments=16, ring_count=8, radius=0.25, location=(0.2, 0.0, 0.25))
    sphere = bpy.context.object
    sphere.name = "Sphere"
    sphere.data.materials.append(blue)
    sphere.data.shade_smooth()
    lamp(scene, "POINT", 80.0, (-0.4, -0.5, 1.0), shadow_soft_size=0.0, use_soft_falloff=False)
    lamp(scene, "AREA", 60.0, (0.5, -0.3, 1.2), (0.0, 0.3, 0.0), shape="SQUARE", size=0.5)
    target = np.array([0.0, 0.2, 0.2])                              # floor and wall 2 px inside the frame
    camera = blends.camera(scene, ortho_scale=ORTHO_SCALE)
    aim(camera, target - 3 * np.array(VIEW), target)
    scene.render.resolution_x = scene.render.resolution_y = SIDE
    blends.world(scene)
    return blends.save(tmp_path / "baked_scene.blend")


def test_the_baked_colours_rendered_as_emission_reproduce_the_report(tmp_path, cache):
    source = baked_scene(tmp_path)
    report, goral, baked = bake_and_render(tmp_path, source, (SIDE, SIDE), [
        "--patch-size", "0.101", "--refine", "0", "--aa", "4"], cache)
    assert report["patches"] == 2 * (16 * 16 + 16 * 8 + 16 * 8)     # one patch per face and side
    bpy.ops.wm.open_mainfile(filepath=str(baked), load_ui=False)
    scene = cr.configure_reference(bpy.context.scene, samples=64, resolution=SIDE, bounces=0)
    with cr.emission_override(scene):
        passes = cr.render_passes(scene)
        alone = {}
        for name in ("Floor", "Wall"):
            for obj in scene.objects:
                obj.hide_render = obj.type == "MESH" and obj.name != name
            alone[name] = cr.render_passes(scene)["radiance"]
    cycles = cr.per_object_mean(passes["radiance"], passes["object_index"], passes["names"])
    ours = cr.per_object_mean(goral, passes["object_index"], passes["names"])
    rows = [(name, cycles[name], ours[name], report["objects"][name]["mean_radiance"]) for name in cycles]
    print(f"\nbaked colours in Cycles (pixel means) vs Goral's render\n{table(rows)}")
    for name in ("Floor", "Wall", "Sphere"):
        np.testing.assert_allclose(cycles[name], ours[name], rtol=0.02, err_msg=table(rows))

    pixel_area = (ORTHO_SCALE / SIDE) ** 2
    for name, area, normal in (("Floor", 1.6 * 1.6, (0, 0, 1)), ("Wall", 1.6 * 0.8, (0, -1, 0))):
        assert report["objects"][name]["area_m2"] == pytest.approx(area, rel=1e-6)
        projected = area * abs(np.dot(normal, VIEW))
        border = np.concatenate([alone[name][[0, -1]].reshape(-1, 3), alone[name][:, [0, -1]].reshape(-1, 3)])
        assert not border.any(), f"{name} reaches the edge of the frame"   # all of it is in the sum
        mean = alone[name].sum(axis=(0, 1), dtype=np.float64) * pixel_area / projected
        print(f"{name}: area mean from the Cycles pixels {np.round(mean, 4)}, report "
              f"{np.round(report['objects'][name]['mean_radiance'], 4)}")
        np.testing.assert_allclose(mean, report["objects"][name]["mean_radiance"], rtol=0.02)


# ------------------------------------------------------- 4. everyday materials and contacts
# Blender's default Principled BSDF (roughness 0.5, Specular IOR Level 0.5) lays a GGX
# dielectric layer over the diffuse base. Goral computes that layer's albedo E(μ); Cycles
# shows it directly on a sphere of black base under a uniform white world (each pixel at a
# known μ). Measured with bpy 5.0.1: Goral's E is 1–4 % below Cycles' (Cycles adds multiple
# scattering on the microfacets), 0.003 at most in absolute terms.

def test_the_default_principled_layer_reflects_what_cycles_shows(tmp_path):
    from goral.core import layers

    scene = blends.empty_scene()
    mat = blends.material("Default", (0.0, 0.0, 0.0), specular=0.5)   # roughness 0.5, IOR 1.5
    bpy.ops.mesh.primitive_uv_sphere_add(segments=128, ring_count=64, radius=1.0)
    bpy.ops.object.shade_smooth()
    bpy.context.object.data.materials.append(mat)
    blends.camera(scene, location=(0, 0, 5), ortho_scale=2.0)
    blends.world(scene, (1.0, 1.0, 1.0), 1.0)
    cr.configure_reference(scene, samples=128, resolution=96, bounces=8, glossy_bounces=8)
    shown = cr.render_passes(scene)["radiance"].mean(axis=-1)
    centre = (np.arange(96) + 0.5) / 96 * 2 - 1
    x, y = np.meshgrid(centre, -centre)
    mu = np.sqrt(np.clip(1 - x * x - y * y, 0, 1))
    for low in np.arange(0.2, 1.0, 0.1):
        ring = (mu >= low) & (mu < low + 0.1) & (x * x + y * y < 0.95)
        ours = layers.albedo(0.5, layers.effective_eta(1.5, 0.5), mu[ring]).mean()
        assert ours == pytest.approx(shown[ring].mean(), rel=0.05, abs=0.002), low


# sample_scenes/everyday_room.blend: default Principled on every surface, a two-sided
# emissive panel 1 mm under the ceiling, a fine checker floor, shelves against the back
# wall and boxes on the floor. Against the diffuse part of Cycles' render (glossy bounces
# on, so the layers' reflections light the room as they do in Cycles), measured with bpy
# 5.0.1 at medium: objects −1.0 … +2.3 %. Before the panel's outline was cut into the
# ceiling, the gap's light leaked into the room: +24 % on the image mean in a room of
# Lambert greys. Before the specular share of the panel's light was traced where the
# layers send it (core/glossy.py), the ceiling was +2.7 … +4.1 %: spread as if diffuse,
# the walls' glancing reflections, which go down to the floor, reached the ceiling.

def against_diffuse_part(tmp_path, sample: str, samples: int, cache):
    """A sample scene baked at medium and rendered 96×72, and Cycles' diffuse part of it:
    (Goral's image, Cycles' passes, table rows of per-object means)."""
    source = tmp_path / sample
    shutil.copy(blends.SAMPLES / sample, source)
    return diffuse_means(tmp_path, source, samples, cache)


def diffuse_means(tmp_path, source: Path, samples: int, cache, flags=()):
    """``against_diffuse_part`` for any .blend (``flags`` added to the bake's)."""
    _, goral, _ = bake_and_render(tmp_path, source, (96, 72), ["--quality", "medium", *flags], cache)
    bpy.ops.wm.open_mainfile(filepath=str(source), load_ui=False)
    scene = cr.configure_reference(bpy.context.scene, samples=samples, resolution=(96, 72), glossy_bounces=64)
    passes = cr.diffuse_part(scene)
    cycles = cr.per_object_mean(passes["radiance"], passes["object_index"], passes["names"])
    ours = cr.per_object_mean(goral, passes["object_index"], passes["names"])
    return goral, passes, [(name, cycles[name], ours[name], None) for name in cycles]


def test_an_everyday_room_matches_the_diffuse_part_of_cycles(tmp_path, cache):
    goral, passes, rows = against_diffuse_part(tmp_path, "everyday_room.blend", 512, cache)
    index, names = passes["object_index"], passes["names"]
    rows = [row for row in rows if row[0] != "Light Panel"]
    print(f"\neveryday room\n{table(rows)}")
    for name, theirs, mine, _ in rows:
        assert relative_error(mine, theirs).max() < 0.03, f"{name}\n{table(rows)}"
    panel = {name: key for key, name in names.items()}["Light Panel"]
    keep = cr.interior_mask(index != panel, True, erode=1)          # no panel pixel within 1 px
    np.testing.assert_allclose(goral[keep].mean(axis=0), passes["radiance"][keep].mean(axis=0), rtol=0.03)


# sample_scenes/painted_lowpoly.blend: every base colour a Color Attribute (per corner on
# the ground, per face on the rock), default Principled, a sun and a sky. Measured with
# bpy 5.0.1 at medium: objects −0.4 … −0.1 % against Cycles' diffuse part.

def test_a_vertex_painted_scene_matches_the_diffuse_part_of_cycles(tmp_path, cache):
    goral, passes, rows = against_diffuse_part(tmp_path, "painted_lowpoly.blend", 256, cache)
    index, names = passes["object_index"], passes["names"]
    print(f"\npainted low-poly\n{table(rows)}")
    assert {row[0] for row in rows} == {"Ground", "Rock", "Tree"}
    for name, theirs, mine, _ in rows:
        assert relative_error(mine, theirs).max() < 0.03, f"{name}\n{table(rows)}"
    # the ground's blend from grass to sand, half by half of its pixels
    ground = cr.interior_mask(index, {n: k for k, n in names.items()}["Ground"], erode=1)
    columns = np.flatnonzero(ground.any(axis=0))
    middle = columns[len(columns) // 2]
    for half in (ground & (np.arange(96) < middle)[None, :], ground & (np.arange(96) >= middle)[None, :]):
        assert relative_error(goral[half].mean(axis=0), passes["radiance"][half].mean(axis=0)).max() < 0.03


# sample_scenes/node_room.blend: every colour from nodes Goral does not read itself (a
# Mapping-tiled image floor, Noise → Color Ramp walls, a Brick box, a ball mixing two
# Principled BSDFs by a Wave Texture, a panel emitting through a Blackbody node), which
# Cycles evaluates into light maps for it (addon/cycles_colours.py).

def test_colours_from_node_set_ups_match_the_diffuse_part_of_cycles(tmp_path, cache):
    goral, passes, rows = against_diffuse_part(tmp_path, "node_room.blend", 512, cache)
    index, names = passes["object_index"], passes["names"]
    rows = [row for row in rows if row[0] != "Light Panel"]
    print(f"\nnode room\n{table(rows)}")
    assert {row[0] for row in rows} == {"Floor", "Walls", "Brick Box", "Ball"}   # the ceiling is out of view
    for name, theirs, mine, _ in rows:
        assert np.mean(mine) == pytest.approx(np.mean(theirs), rel=0.03), f"{name}\n{table(rows)}"


# Contacts at an angle, made as artists make them (Blender's primitives, default
# Principled): a cube sunk 15 cm into a floor, a box without a bottom standing on it and a
# cylinder pushed through it, under a sun of angle 0.05 rad (soft shadows) and a sky.
# Nothing is cut where faces meet at an angle; the patches that straddle such a line see
# both sides of it, yet measured with bpy 5.0.1 at medium: objects −0.8 … +0.2 %.

def test_objects_sunk_into_standing_on_and_through_a_floor_match_cycles(tmp_path, cache):
    import bmesh

    scene = blends.empty_scene()
    scene.render.resolution_x, scene.render.resolution_y = 96, 72
    bpy.ops.mesh.primitive_plane_add(size=4.0)
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(-0.7, 0.2, 0.15))          # half buried
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(0.6, 0.3, 0.3))
    open_box = bpy.context.object
    mesh = bmesh.new()
    mesh.from_mesh(open_box.data)
    bmesh.ops.delete(mesh, geom=[f for f in mesh.faces if f.normal.z < -0.9], context="FACES_ONLY")
    mesh.to_mesh(open_box.data)
    mesh.free()
    bpy.ops.mesh.primitive_cylinder_add(radius=0.12, depth=1.2, location=(0.0, -0.6, 0.4))   # through
    for obj, name, colour in zip(bpy.context.scene.objects, ("Floor", "Sunk Cube", "Open Box", "Post"),
                                 ((0.7, 0.7, 0.7), (0.7, 0.2, 0.1), (0.2, 0.3, 0.7), (0.7, 0.7, 0.7))):
        obj.name = name
        obj.data.materials.append(blends.material(name, colour, specular=0.5))
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy, sun.data.angle = 3.0, 0.05
    sun.rotation_euler = (0.7, 0.0, 0.9)
    scene.collection.objects.link(sun)
    blends.world(scene, (0.6, 0.75, 1.0), 0.5)
    blends.aim(blends.camera(scene, location=(0.0, -3.2, 2.2)), (0.0, 0.0, 0.2)).data.lens = 30.0
    _, _, rows = diffuse_means(tmp_path, blends.save(tmp_path / "contacts.blend"), 256, cache)
    print(f"\ncontacts at an angle\n{table(rows)}")
    assert {row[0] for row in rows} == {"Floor", "Sunk Cube", "Open Box", "Post"}
    for name, theirs, mine, _ in rows:
        assert relative_error(mine, theirs).max() < 0.03, f"{name}\n{table(rows)}"


# A living room made with operators, as artists make one: a cube flipped inside out for
# the room, Blender's default material (Principled, roughness 0.5, Specular IOR Level 0.5)
# everywhere, a sofa built of boxes in a collection instanced twice, a table on legs made
# by two Array modifiers, a generated colour-grid texture on a rug lying just over the
# floor, a smooth ball resting on it; an area light 1 mm under the ceiling, a point lamp
# in a corner and a spot at a wall. Measured with bpy 5.3.1 at medium: objects −0.3 …
# +2.1 % by band against Cycles' diffuse part (512 samples). (Sofa arms whose outer faces lay in the
# seat's end faces, coplanar and facing the same way, came out black in Cycles.)

def _default(name, colour, **inputs):
    material = bpy.data.materials.new(name)                  # as Material > New makes it
    node = material.node_tree.nodes["Principled BSDF"]
    node.inputs["Base Color"].default_value = (*colour, 1.0)
    for key, value in inputs.items():
        node.inputs[key].default_value = value
    return material


def _box(size, location, material, collection=None):
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=location)
    obj = bpy.context.object
    obj.scale = size
    bpy.ops.object.transform_apply(scale=True)
    obj.data.materials.append(material)
    if collection is not None:
        bpy.context.scene.collection.objects.unlink(obj)
        collection.objects.link(obj)
    return obj


def living_room() -> bpy.types.Scene:
    """A room of default materials built with operators: instanced sofas, arrayed legs, a textured rug."""
    scene = blends.empty_scene()
    scene.render.resolution_x, scene.render.resolution_y = 96, 72
    room = _box((5.0, 4.0, 2.6), (0.0, 0.0, 1.3), _default("Wall Paint", (0.75, 0.72, 0.68)))
    room.name = "Room"
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.flip_normals()
    bpy.ops.object.mode_set(mode="OBJECT")
    bpy.ops.mesh.primitive_plane_add(size=1.0, location=(0.0, 0.0, 0.0005))
    rug = bpy.context.object
    rug.name, rug.scale = "Rug", (2.0, 1.4, 1.0)
    grid = _default("Rug", (0.8, 0.8, 0.8))
    texture = grid.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = bpy.data.images.new("Grid", 512, 512)
    texture.image.generated_type = "COLOR_GRID"
    grid.node_tree.links.new(texture.outputs["Color"], grid.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    rug.data.materials.append(grid)
    sofa = bpy.data.collections.new("Sofa")
    scene.collection.children.link(sofa)
    fabric = _default("Sofa Fabric", (0.15, 0.3, 0.55), Roughness=0.8)
    for size, location in (((1.5, 0.65, 0.45), (0.0, -0.125, 0.225)), ((2.0, 0.25, 0.9), (0.0, 0.325, 0.45)),
                           ((0.25, 0.65, 0.65), (-0.875, -0.125, 0.325)), ((0.25, 0.65, 0.65), (0.875, -0.125, 0.325))):
        _box(size, location, fabric, sofa)
    bpy.context.view_layer.layer_collection.children["Sofa"].exclude = True    # the source stays out
    for name, (x, y, turn) in (("Sofa A", (0.0, 1.4, 0.0)), ("Sofa B", (-1.9, -0.2, -math.pi / 2))):
        empty = bpy.data.objects.new(name, None)
        empty.instance_type, empty.instance_collection = "COLLECTION", sofa
        empty.location, empty.rotation_euler = (x, y, 0.0), (0.0, 0.0, turn)
        scene.collection.objects.link(empty)
    oak = _default("Oak", (0.5, 0.32, 0.18), Roughness=0.4)
    _box((1.2, 0.6, 0.04), (0.3, -0.2, 0.42), oak).name = "Table"
    bpy.ops.mesh.primitive_cylinder_add(radius=0.03, depth=0.4, location=(-0.25, -0.45, 0.2))
    legs = bpy.context.object
    legs.name = "Legs"
    for offset in ((1.1, 0.0, 0.0), (0.0, 0.5, 0.0)):
        array = legs.modifiers.new("Array", "ARRAY")
        array.use_relative_offset, array.use_constant_offset, array.constant_offset_displace = False, True, offset
    legs.data.materials.append(oak)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.25, location=(1.5, -1.2, 0.25))
    bpy.context.object.name = "Ball"
    bpy.ops.object.shade_smooth()
    bpy.context.object.data.materials.append(_default("Orange", (0.8, 0.3, 0.05)))
    lamp(scene, "AREA", 150.0, (0.0, 0.0, 2.599), (0.0, 0.0, 0.0), size=1.0)
    lamp(scene, "POINT", 60.0, (2.1, 1.6, 1.6), shadow_soft_size=0.1)
    lamp(scene, "SPOT", 80.0, (-2.0, -1.6, 2.2), (-0.8, -0.4, 0.9), spot_size=math.radians(60))
    blends.world(scene)
    blends.aim(blends.camera(scene, location=(2.3, -1.8, 1.5)), (-0.5, 0.6, 0.6)).data.lens = 18.0
    return scene


def test_a_living_room_made_with_operators_matches_the_diffuse_part_of_cycles(tmp_path, cache):
    living_room()
    # The rug's colour grid (letters, lines) seen at a grazing angle puts hundreds of texels
    # in each of its ~115 pixels: at medium's 2 × 2 samples a pixel their mean over the rug
    # came out 6–9 % off in green, the same way in every run (the camera's samples are
    # seeded), which once hid a +5 % error of its light (the table legs' shadows blurred
    # across patches, which per-sample emitters mend). At 8 × 8 (1.3 s more) the rug measured
    # green +2.5 … +2.9 % in four runs, +6.1 % with the emitters' light interpolated. Cycles'
    # own rug moves too: this reference (512 samples, seed 0) and one of 1024 samples at seed 1
    # differ by 1.1 % in green, so the rug's bound is the others' 3 % and that 1 %.
    _, _, rows = diffuse_means(tmp_path, blends.save(tmp_path / "living_room.blend"), 512, cache, ["--aa", "8"])
    print(f"\nliving room\n{table(rows)}")
    assert {"Room", "Rug", "Table", "Ball"} <= {row[0] for row in rows}
    bounds = {"Rug": 0.04}
    for name, theirs, mine, _ in rows:
        assert relative_error(mine, theirs).max() < bounds.get(name, 0.03), f"{name}\n{table(rows)}"


# A glossy floor of black base (default Principled, roughness 0.5) under a spot that lights
# only the floor; a white Lambert wall beside it gets no light but what the floor's specular
# layer reflects. Measured with bpy 5.0.1 at medium: the wall +6.9 % against Cycles with
# that reflection traced where the lobe sends it (core/glossy.py), +55 % when it was
# spread as if diffuse.

def test_a_wall_lit_only_by_a_glossy_floor_s_reflection_matches_cycles(tmp_path, cache):
    scene = blends.empty_scene()
    floor = blends.plane(scene, "Floor", size=4.0, mat=blends.material("Glossy Black", (0.0, 0.0, 0.0),
                                                                       specular=0.5))
    wall = blends.mesh_object(scene, "Wall", [(1.5, -2, 0), (1.5, -2, 2), (1.5, 2, 2), (1.5, 2, 0)],
                              [(0, 1, 2, 3)], blends.material("White", (0.8, 0.8, 0.8)))
    assert floor and wall.data.polygons[0].normal.x < 0               # facing the floor's middle
    spot = bpy.data.objects.new("Spot", bpy.data.lights.new("Spot", "SPOT"))
    spot.data.energy, spot.data.spot_size, spot.data.spot_blend = 200.0, 0.7, 0.0
    spot.location = (0.0, 0.0, 2.0)                                   # straight down: the floor alone
    scene.collection.objects.link(spot)
    blends.aim(blends.camera(scene, location=(-1.5, 0.0, 1.2)), (1.5, 0.0, 0.8)).data.lens = 20.0
    blends.world(scene)
    _, _, rows = diffuse_means(tmp_path, blends.save(tmp_path / "glossy_floor.blend"), 512, cache)
    (_, cycles, ours, _), = [row for row in rows if row[0] == "Wall"]
    print(f"\nwall lit by a glossy floor: Cycles {np.round(cycles, 5)}, Goral {np.round(ours, 5)}")
    assert relative_error(ours, cycles).max() < 0.15
