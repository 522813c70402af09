"""Regenerate Goral's sample .blend files from code: Cornell box, furnace box, still life, furnished room, everyday room, painted low-poly, node room.

Run with the project's Python (bpy 5.0 as a module)::

    .venv/bin/python sample_scenes/make_scenes.py [--out sample_scenes] [--only NAME ...]

Every scene starts from Blender's factory settings, so the files depend only on this
script, ``goral.core.samples`` and the Blender version.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

import bpy  # first: bpy puts Blender's own modules (bmesh, mathutils) on the path
import bmesh
import numpy as np
from mathutils import Matrix

from goral.core import samples
from goral.core.camera import Camera

HERE = pathlib.Path(__file__).resolve().parent


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------

def new_scene() -> bpy.types.Scene:
    """An empty factory-settings file, metric units at scale 1, rendered by Cycles on the CPU."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.unit_settings.system = "METRIC"
    scene.unit_settings.scale_length = 1.0
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.render.resolution_percentage = 100
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    return scene


def link(scene: bpy.types.Scene, obj: bpy.types.Object,
         collection: bpy.types.Collection | None = None) -> bpy.types.Object:
    """Put obj in collection (the scene's master collection by default), enabled for render."""
    (collection or scene.collection).objects.link(obj)
    obj.hide_render = False
    return obj


def polygon_mesh(name: str, polygons, material: bpy.types.Material | None = None,
                 smooth: bool = False) -> bpy.types.Mesh:
    """A mesh from (k, 3) corner arrays, corners with identical coordinates welded into one vertex.

    Corner order is kept, so each face's normal is the one its polygon's winding gives.
    """
    corners = np.concatenate([np.asarray(p, float).reshape(-1, 3) for p in polygons])
    vertices, corner_vertex = np.unique(corners, axis=0, return_inverse=True)
    corner_vertex = corner_vertex.reshape(-1)
    starts = np.cumsum([0] + [len(p) for p in polygons])
    faces = [corner_vertex[a:b].tolist() for a, b in zip(starts[:-1], starts[1:])]
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices.tolist(), [], faces)
    mesh.validate()
    return finish_mesh(mesh, material, smooth)


def core_polygons(arrays) -> list[np.ndarray]:
    """The faces of a goral.core Scene as (k, 3) corner arrays, in face order."""
    corners = arrays.vertices[arrays.corner_vertices]
    return np.split(corners, arrays.face_starts[1:-1])


def bmesh_mesh(name: str, build, material: bpy.types.Material | None = None,
               smooth: bool = False) -> bpy.types.Mesh:
    """A mesh made by build(bm), a function that adds geometry to an empty BMesh."""
    bm = bmesh.new()
    build(bm)
    mesh = bpy.data.meshes.new(name)
    bm.to_mesh(mesh)
    bm.free()
    return finish_mesh(mesh, material, smooth)


def finish_mesh(mesh: bpy.types.Mesh, material: bpy.types.Material | None,
                smooth: bool) -> bpy.types.Mesh:
    """Give mesh its one material slot and smooth or flat shading."""
    if material is not None:
        mesh.materials.append(material)
    if smooth:
        mesh.shade_smooth()
    else:
        mesh.shade_flat()
    return mesh


def mesh_object(scene: bpy.types.Scene, name: str, mesh: bpy.types.Mesh,
                collection: bpy.types.Collection | None = None) -> bpy.types.Object:
    return link(scene, bpy.data.objects.new(name, mesh), collection)


def principled_material(name: str, base_color, roughness: float = 1.0, specular: float | None = 0.0,
                        emission_color=(0.0, 0.0, 0.0), emission_strength: float = 0.0
                        ) -> bpy.types.Material:
    """A Principled BSDF material; colours are linear RGB written straight to the sockets.

    ``specular`` is the "Specular IOR Level" (0 turns the dielectric highlight off, leaving a
    Lambertian diffuse lobe); None keeps Blender's default of 0.5.
    """
    material = bpy.data.materials.new(name)
    bsdf = material.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*base_color, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    if specular is not None:
        bsdf.inputs["Specular IOR Level"].default_value = specular
    bsdf.inputs["Emission Color"].default_value = (*emission_color, 1.0)
    bsdf.inputs["Emission Strength"].default_value = emission_strength
    material.diffuse_color = (*base_color, 1.0)   # the viewport's solid-mode colour
    return material


def emissive_material(name: str, base_color, radiance) -> bpy.types.Material:
    """Principled BSDF emitting ``radiance`` (W/(sr·m²) per band): colour = radiance / max, strength = max."""
    radiance = np.asarray(radiance, float)
    strength = float(radiance.max())
    return principled_material(name, base_color, emission_color=tuple(radiance / strength),
                               emission_strength=strength)


def one_sided(*materials: bpy.types.Material) -> None:
    """Backface Culling on: Goral then bakes only the front of these faces. Nothing lights
    the outside of a closed room or the inside of a block, so Cycles renders the same."""
    for material in materials:
        material.use_backface_culling = True


def set_world(scene: bpy.types.Scene, colour, strength: float) -> bpy.types.World:
    """A World whose Background node has the given colour and strength (sky radiance = their product)."""
    world = bpy.data.worlds.new("World")
    background = world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (*colour, 1.0)
    background.inputs["Strength"].default_value = strength
    world.color = colour
    scene.world = world
    return world


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) camera-to-world matrix at eye whose -Z looks at target, +Y as close to up as possible."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    matrix = np.eye(4)
    matrix[:3, 0], matrix[:3, 1], matrix[:3, 2], matrix[:3, 3] = right, np.cross(back, right), back, eye
    return matrix


def camera_object(scene: bpy.types.Scene, name: str, camera: Camera) -> bpy.types.Object:
    """A Blender camera matching a Goral Camera; it becomes the scene camera and sets the resolution."""
    data = bpy.data.cameras.new(name)
    if camera.projection == "orthographic":
        data.type = "ORTHO"
        data.ortho_scale = camera.ortho_scale
    else:
        data.type = "PERSP"
    data.lens_unit = "MILLIMETERS"
    data.lens = camera.lens_mm
    data.sensor_width = camera.sensor_width_mm
    data.sensor_height = camera.sensor_height_mm
    data.sensor_fit = camera.sensor_fit
    data.shift_x, data.shift_y = camera.shift_x, camera.shift_y
    data.clip_start, data.clip_end = camera.clip_start, camera.clip_end
    obj = link(scene, bpy.data.objects.new(name, data))
    obj.matrix_world = Matrix(np.asarray(camera.matrix_world, float).tolist())
    scene.camera = obj
    render = scene.render
    render.resolution_x, render.resolution_y = camera.resolution_x, camera.resolution_y
    render.pixel_aspect_x, render.pixel_aspect_y = camera.pixel_aspect_x, camera.pixel_aspect_y
    return obj


def light_object(scene: bpy.types.Scene, name: str, kind: str, power_w: float,
                 matrix: np.ndarray, **settings) -> bpy.types.Object:
    """A lamp of kind POINT/SPOT/SUN/AREA; it shines along the -Z of ``matrix`` (see look_at)."""
    data = bpy.data.lights.new(name, kind)
    data.energy = power_w
    for key, value in settings.items():
        setattr(data, key, value)
    obj = link(scene, bpy.data.objects.new(name, data))
    obj.matrix_world = Matrix(np.asarray(matrix, float).tolist())
    return obj


def reference_render(scene: bpy.types.Scene, samples_per_pixel: int, bounces: int) -> None:
    """Cycles settings for a reference image: unclamped, undenoised, enough diffuse bounces."""
    cycles = scene.cycles
    cycles.samples = samples_per_pixel
    cycles.use_denoising = False
    cycles.max_bounces = bounces
    cycles.diffuse_bounces = bounces
    cycles.sample_clamp_direct = 0.0
    cycles.sample_clamp_indirect = 0.0


def checker_image(name: str, size: int, tiles: int, colour_a, colour_b) -> bpy.types.Image:
    """A size×size two-colour checker (sRGB bytes given as 0..1 floats), packed into the .blend."""
    cell = (np.arange(size) * tiles // size)
    odd = (cell[:, None] + cell[None, :]) % 2 == 1
    pixels = np.where(odd[..., None], np.asarray(colour_a, np.float32), np.asarray(colour_b, np.float32))
    rgba = np.concatenate([pixels, np.ones((size, size, 1), np.float32)], axis=-1)
    image = bpy.data.images.new(name, size, size, alpha=False, float_buffer=False)
    image.colorspace_settings.name = "sRGB"
    image.pixels.foreach_set(rgba.reshape(-1))
    image.pack()   # a generated image lives only in memory; packing stores it as a PNG in the file
    return image


def textured_material(name: str, image: bpy.types.Image, roughness: float) -> bpy.types.Material:
    """A Principled BSDF whose Base Color is an Image Texture read through the active UV map."""
    material = principled_material(name, (0.8, 0.8, 0.8), roughness=roughness, specular=None)
    nodes, links = material.node_tree.nodes, material.node_tree.links
    texture = nodes.new("ShaderNodeTexImage")
    texture.name = texture.label = "Tiles"
    texture.image = image
    texture.location = (-400, 300)
    links.new(texture.outputs["Color"], nodes["Principled BSDF"].inputs["Base Color"])
    return material


def set_uvs(mesh: bpy.types.Mesh, uv) -> None:
    """A UV map called "UVMap" with one (u, v) per face corner, in corner order."""
    layer = mesh.uv_layers.new(name="UVMap")
    layer.data.foreach_set("uv", np.asarray(uv, np.float32).reshape(-1))


def sit_on_floor(obj: bpy.types.Object) -> None:
    """Move obj vertically so its evaluated mesh (modifiers applied) touches z = 0."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    world = np.asarray(obj.matrix_world)
    lowest = (co @ world[:3, :3].T + world[:3, 3])[:, 2].min()
    evaluated.to_mesh_clear()
    obj.location.z -= lowest


def add_box(bm: bmesh.types.BMesh, size, centre, bevel: float = 0.0, segments: int = 1) -> None:
    """Add to bm an axis-aligned box of ``size`` (x, y, z) metres centred at ``centre``.

    With ``bevel`` > 0 every edge is rounded by a bevel of that width in ``segments``
    steps: a box then has 6 + 12·s + 6·s² faces (150 for s = 4, 486 for s = 8). A bevel
    cuts into the box, so its bounding box, and a bottom resting on z = 0, stay put.
    """
    matrix = Matrix.Translation(centre) @ Matrix.Diagonal((*size, 1.0))
    verts = bmesh.ops.create_cube(bm, size=1.0, matrix=matrix)["verts"]
    if bevel > 0.0:
        edges = list({edge for vert in verts for edge in vert.link_edges})
        bmesh.ops.bevel(bm, geom=verts + edges, offset=bevel, offset_type="OFFSET", segments=segments,
                        profile=0.5, affect="EDGES", clamp_overlap=True)


def boxes_mesh(name: str, boxes, material: bpy.types.Material, smooth: bool = False) -> bpy.types.Mesh:
    """One mesh of several boxes, each ``(size, centre[, bevel, segments])`` as add_box takes them."""
    def build(bm):
        for box in boxes:
            add_box(bm, *box)
    return bmesh_mesh(name, build, material, smooth)


# ---------------------------------------------------------------------------
# Scenes
# ---------------------------------------------------------------------------

def cornell_box() -> bpy.types.Scene:
    """Cornell's measured box with its two blocks and ceiling lamp, from goral.core.samples."""
    scene = new_scene()
    scene.name = "Cornell Box"
    white = principled_material("White", samples.WHITE)
    wall_materials = {"left": principled_material("Red", samples.RED),
                      "right": principled_material("Green", samples.GREEN)}
    light = emissive_material("Light", (0.78, 0.78, 0.78), samples.LIGHT_RADIANCE)
    names = {"floor": "Floor", "ceiling": "Ceiling", "back": "Back Wall",
             "left": "Left Wall", "right": "Right Wall", "light": "Ceiling Light"}
    # Faces as samples.cornell_box() builds and orients them: one per wall, in _CORNELL_MM's
    # order, then five per block (top and sides, as in _block_faces).
    arrays = samples.cornell_box()
    faces = core_polygons(arrays)
    walls = list(samples._CORNELL_MM)
    assert len(faces) == len(walls) + 2 * 5, f"unexpected Cornell face count {len(faces)}"
    assert np.allclose(arrays.emission[walls.index("light")], samples.LIGHT_RADIANCE)
    for key, face in zip(walls, faces):
        material = light if key == "light" else wall_materials.get(key, white)
        mesh_object(scene, names[key], polygon_mesh(names[key], [face], material))
    blocks = faces[len(walls):]
    mesh_object(scene, "Short Block", polygon_mesh("Short Block", blocks[:5], white))
    mesh_object(scene, "Tall Block", polygon_mesh("Tall Block", blocks[5:], white))
    one_sided(white, light, *wall_materials.values())
    camera_object(scene, "Camera", samples.cornell_camera(256, 256))
    set_world(scene, (0.0, 0.0, 0.0), 0.0)
    reference_render(scene, samples_per_pixel=256, bounces=32)
    return scene


FURNACE_RHO = 0.5
FURNACE_EMISSION = 1.0


def furnace_box() -> bpy.types.Scene:
    """A closed 1 m cube, normals inwards, that reflects ρ = 0.5 and emits L_e = 1 everywhere.

    Radiance is then L = L_e / (1 − ρ) = 2 at every point and in every direction.
    """
    scene = new_scene()
    scene.name = "Furnace Box"
    # The same cube as samples.furnace_box(): corners (0, 0, 0)–(1, 1, 1), faces wound inwards.
    polygons = core_polygons(samples.furnace_box(rho=FURNACE_RHO, emission=FURNACE_EMISSION, size=1.0))
    grey = (FURNACE_RHO,) * 3
    material = principled_material("Furnace Grey", grey, emission_color=(1.0, 1.0, 1.0),
                                   emission_strength=FURNACE_EMISSION)
    mesh_object(scene, "Furnace", polygon_mesh("Furnace", polygons, material))
    one_sided(material)
    camera = Camera(look_at((0.5, 0.5, 0.5), (0.5, 1.0, 0.5)), lens_mm=35.0, sensor_width_mm=36.0,
                    resolution_x=64, resolution_y=64, clip_start=0.01)
    camera_object(scene, "Camera", camera)
    set_world(scene, (0.0, 0.0, 0.0), 0.0)
    # 0.5^129 of the answer is lost after 128 bounces: nothing, in float32.
    reference_render(scene, samples_per_pixel=64, bounces=128)
    scene["goral_expected_radiance"] = FURNACE_EMISSION / (1.0 - FURNACE_RHO)
    return scene


def still_life() -> bpy.types.Scene:
    """An artist-style set: a textured floor, a subdivided Suzanne, instanced and linked props, lamps."""
    scene = new_scene()
    scene.name = "Still Life"

    tiles = checker_image("Checker Tiles", size=256, tiles=8,
                          colour_a=(0.75, 0.70, 0.62), colour_b=(0.25, 0.22, 0.20))
    floor_mesh = polygon_mesh("Floor", [[(-2, -2, 0), (2, -2, 0), (2, 2, 0), (-2, 2, 0)]],
                              textured_material("Floor Tiles", tiles, roughness=0.6))
    set_uvs(floor_mesh, [(0, 0), (2, 0), (2, 2), (0, 2)])   # the texture repeats 2×2: 16 tiles a side
    mesh_object(scene, "Floor", floor_mesh)

    plaster = principled_material("Plaster", (0.6, 0.62, 0.65), roughness=0.9, specular=None)
    wall = [(-2, 2, 0), (2, 2, 0), (2, 2, 2.5), (-2, 2, 2.5)]
    mesh_object(scene, "Back Wall", polygon_mesh("Back Wall", [wall], plaster))

    blue = principled_material("Glazed Blue", (0.05, 0.18, 0.6), roughness=0.35, specular=None)
    suzanne = mesh_object(scene, "Suzanne", bmesh_mesh(
        "Suzanne", lambda bm: bmesh.ops.create_monkey(bm), blue, smooth=True))
    suzanne.scale = (0.5, 0.5, 0.5)
    suzanne.rotation_euler = (math.radians(-10), 0.0, math.radians(-20))
    subsurf = suzanne.modifiers.new("Subdivision", "SUBSURF")
    subsurf.levels, subsurf.render_levels = 1, 2   # Goral bakes the viewport level
    sit_on_floor(suzanne)

    # A prop collection kept out of the scene tree and shown only through two instances.
    props = bpy.data.collections.new("Props")
    orange = principled_material("Painted Orange", (0.8, 0.25, 0.04), roughness=0.5, specular=None)
    crate = mesh_object(scene, "Crate", bmesh_mesh(
        "Crate", lambda bm: bmesh.ops.create_cube(bm, size=0.3), orange), collection=props)
    crate.location = (0.0, 0.0, 0.15)
    for name, location, turn, scale in (("Props A", (-1.0, -0.2, 0.0), 20.0, 1.0),
                                        ("Props B", (1.1, 0.4, 0.0), -35.0, 1.5)):
        empty = link(scene, bpy.data.objects.new(name, None))
        empty.instance_type = "COLLECTION"
        empty.instance_collection = props
        empty.location = location
        empty.rotation_euler = (0.0, 0.0, math.radians(turn))
        empty.scale = (scale,) * 3

    # Linked duplicates: two objects, one mesh datablock (and so one material slot).
    stone = principled_material("Stone", (0.45, 0.42, 0.38), roughness=0.8, specular=None)
    column_mesh = bmesh_mesh("Column", lambda bm: bmesh.ops.create_cone(
        bm, cap_ends=True, segments=12, radius1=0.15, radius2=0.15, depth=1.4), stone)
    for name, x, turn in (("Column Left", -1.6, 0.0), ("Column Right", 1.6, 15.0)):
        column = mesh_object(scene, name, column_mesh)
        column.location = (x, 1.5, 0.7)
        column.rotation_euler.z = math.radians(turn)

    light_object(scene, "Area Light", "AREA", 200.0, look_at((1.5, -1.5, 3.2), (0.0, 0.0, 0.4)),
                 shape="SQUARE", size=1.0)
    light_object(scene, "Point Light", "POINT", 100.0, look_at((-1.6, -0.8, 1.6), (0.0, 0.0, 0.0)),
                 shadow_soft_size=0.1)
    set_world(scene, (0.05, 0.05, 0.05), 1.0)

    camera = Camera(look_at((0.0, -5.0, 1.4), (0.0, 0.0, 0.6)), lens_mm=42.0, sensor_width_mm=36.0,
                    resolution_x=320, resolution_y=240)
    camera_object(scene, "Camera", camera)
    scene.cycles.samples = 128
    return scene


ROOM_SIZE = (5.0, 4.0, 2.7)   # metres: x (left to right), y (front to back), z (up)


def furnished_room() -> bpy.types.Scene:
    """A closed living room, 5 × 4 × 2.7 m, with bevelled furniture, a ceiling light,
    a table lamp and a window, all diffuse: about 17 000 faces."""
    scene = new_scene()
    scene.name = "Furnished Room"
    width, depth, height = ROOM_SIZE
    x0, x1, y0, y1 = -width / 2, width / 2, -depth / 2, depth / 2

    # Diffuse-like Principled BSDFs throughout (roughness 1, specular 0), linear colours.
    paint = principled_material("Wall Paint", (0.70, 0.66, 0.58))
    ceiling_white = principled_material("Ceiling White", (0.80, 0.80, 0.78))
    oak = principled_material("Oak Floor", (0.40, 0.24, 0.12))
    table_wood = principled_material("Table Wood", (0.50, 0.33, 0.18))
    walnut = principled_material("Walnut", (0.16, 0.08, 0.04))
    sofa_fabric = principled_material("Sofa Fabric", (0.08, 0.18, 0.32))
    cushion_fabric = principled_material("Cushion Fabric", (0.55, 0.45, 0.30))
    shelf_white = principled_material("Shelf White", (0.65, 0.65, 0.62))
    cabinet_red = principled_material("Cabinet Red", (0.45, 0.08, 0.05))
    lamp_grey = principled_material("Lamp Grey", (0.30, 0.30, 0.30))
    box_colours = {"Red": (0.60, 0.10, 0.06), "Yellow": (0.70, 0.50, 0.08),
                   "Green": (0.12, 0.40, 0.10), "Blue": (0.08, 0.15, 0.50)}
    box_materials = {name: principled_material(f"Box {name}", colour) for name, colour in box_colours.items()}
    window_glow = emissive_material("Window Glow", (0.8, 0.8, 0.8), (4.0, 4.6, 5.5))   # a bluish sky

    # The shell: six quads facing into the room, the window a quad 1 cm in front of the back wall.
    def quad(origin, u, v) -> list[tuple]:
        """Corners origin, +u, +u+v, +v: the face's normal is u × v."""
        o, u, v = (np.asarray(a, float) for a in (origin, u, v))
        return [tuple(o), tuple(o + u), tuple(o + u + v), tuple(o + v)]

    shell = {
        "Floor": (quad((x0, y0, 0), (width, 0, 0), (0, depth, 0)), oak),
        "Ceiling": (quad((x0, y0, height), (0, depth, 0), (width, 0, 0)), ceiling_white),
        "Back Wall": (quad((x0, y1, 0), (width, 0, 0), (0, 0, height)), paint),
        "Front Wall": (quad((x1, y0, 0), (-width, 0, 0), (0, 0, height)), paint),
        "Left Wall": (quad((x0, y0, 0), (0, depth, 0), (0, 0, height)), paint),
        "Right Wall": (quad((x1, y1, 0), (0, -depth, 0), (0, 0, height)), paint),
        "Window": (quad((0.3, y1 - 0.01, 0.9), (1.4, 0, 0), (0, 0, 1.2)), window_glow),
    }
    for name, (corners, material) in shell.items():
        mesh_object(scene, name, polygon_mesh(name, [corners], material))

    def furniture(name, boxes, material, location, turn_degrees=0.0, smooth=False, on_floor=True):
        """An object of bevelled boxes placed at ``location`` (its local origin: the floor below
        its middle), turned about z; with ``on_floor`` its lowest point is put on z = 0."""
        obj = mesh_object(scene, name, boxes_mesh(name, boxes, material, smooth))
        obj.location = location
        obj.rotation_euler.z = math.radians(turn_degrees)
        if on_floor:
            sit_on_floor(obj)
        return obj

    # Sofa against the left wall, facing +x: frame, arms and back, then soft cushions on it.
    sofa_at = (x0 + 0.50, -0.2, 0.0)
    furniture("Sofa", [((0.90, 2.00, 0.40), (0.00, 0.0, 0.200), 0.03, 10),      # base
                       ((0.20, 2.00, 0.45), (-0.35, 0.0, 0.625), 0.03, 10),     # back
                       ((0.70, 0.18, 0.22), (0.10, -0.91, 0.510), 0.03, 10),    # arms
                       ((0.70, 0.18, 0.22), (0.10, 0.91, 0.510), 0.03, 10)],
              sofa_fabric, sofa_at)
    seat, back = (0.68, 0.80, 0.14), (0.16, 0.80, 0.38)
    furniture("Sofa Cushions", [(seat, (0.10, -0.41, 0.47), 0.04, 14), (seat, (0.10, 0.41, 0.47), 0.04, 14),
                                (back, (-0.17, -0.41, 0.73), 0.05, 14), (back, (-0.17, 0.41, 0.73), 0.05, 14)],
              cushion_fabric, sofa_at, smooth=True, on_floor=False)   # resting on the sofa's base (z = 0.40)

    # Dining table, 1.4 × 0.8 m, top 75 cm up, legs set 6 cm in from the edges.
    legs = [((0.05, 0.05, 0.71), (sx * 0.615, sy * 0.315, 0.355), 0.005, 2) for sx in (-1, 1) for sy in (-1, 1)]
    furniture("Table", [((1.40, 0.80, 0.04), (0.0, 0.0, 0.73), 0.01, 14), *legs], table_wood, (0.7, 0.2, 0.0))

    # Four chairs (seat 47 cm up, front along local +y, back posts and a rail behind).
    chair = [((0.44, 0.42, 0.04), (0.0, 0.0, 0.45), 0.008, 8),                                       # seat
             *[((0.035, 0.035, 0.43), (sx * 0.1925, sy * 0.1925, 0.215), 0.004, 2)
               for sx in (-1, 1) for sy in (-1, 1)],                                                 # legs
             *[((0.035, 0.035, 0.45), (sx * 0.1925, -0.1925, 0.695), 0.004, 2) for sx in (-1, 1)],   # posts
             ((0.42, 0.025, 0.16), (0.0, -0.1925, 0.84), 0.006, 8)]                                   # rail
    # The rail runs into the posts, as modelled parts often do: its big faces' corners are inside them.
    for name, location, turn in (("Chair Left", (-0.20, 0.20, 0.0), -90.0),
                                 ("Chair Right", (1.60, 0.20, 0.0), 90.0),
                                 ("Chair Back", (0.70, 0.75, 0.0), 180.0),
                                 ("Chair Front", (0.45, -0.50, 0.0), 20.0)):
        furniture(name, chair, walnut, location, turn)

    # Shelf unit against the back wall: sides, five boards, a back panel; boxes on the boards.
    shelf_at = np.array([-1.0, y1 - 0.05 - 0.175, 0.0])
    board_tops = (0.08, 0.50, 0.92, 1.34, 1.80)
    boards = [((0.96, 0.34, 0.02), (0.0, -0.005, top - 0.01), 0.003, 2) for top in board_tops]
    furniture("Shelf", [((0.02, 0.35, 1.80), (sx * 0.49, 0.0, 0.90), 0.003, 2) for sx in (-1, 1)]
              + boards + [((0.96, 0.01, 1.80), (0.0, 0.17, 0.90), 0.0, 1)], shelf_white, tuple(shelf_at))
    # (colour, size, x on the board, bottom z): each box rests on a board or on another box.
    boxes = (("Red", (0.40, 0.30, 0.30), -0.20, board_tops[0]),
             ("Yellow", (0.30, 0.28, 0.25), 0.20, board_tops[1]),
             ("Green", (0.20, 0.25, 0.30), -0.25, board_tops[1]),
             ("Red", (0.35, 0.30, 0.20), 0.10, board_tops[2]),
             ("Yellow", (0.15, 0.15, 0.15), 0.12, board_tops[2] + 0.20),
             ("Blue", (0.50, 0.30, 0.25), -0.10, board_tops[3]))
    for k, (colour, size, x, bottom) in enumerate(boxes, start=1):
        furniture(f"Box {k}", [(size, (0.0, 0.0, size[2] / 2), 0.01, 3)], box_materials[colour],
                  tuple(shelf_at + (x, -0.01, bottom)), on_floor=False)

    # Cabinet against the right wall: plinth, body and two doors facing the room (-x).
    cabinet_at = (x1 - 0.05 - 0.225, 1.0, 0.0)
    doors = [((0.02, 0.57, 0.64), (-0.235, sy * 0.29, 0.44), 0.004, 6) for sy in (-1, 1)]
    furniture("Cabinet", [((0.41, 1.16, 0.08), (0.0, 0.0, 0.04), 0.0, 1),
                          ((0.45, 1.20, 0.72), (0.0, 0.0, 0.44), 0.01, 6), *doors], cabinet_red, cabinet_at)

    # A table lamp on the cabinet (base and stem); its bulb is the point light above the stem.
    lamp_at = np.array([cabinet_at[0], cabinet_at[1] + 0.35, 0.80])

    def lamp(bm):
        for radius, z, length in ((0.08, 0.0, 0.02), (0.012, 0.02, 0.35)):
            bmesh.ops.create_cone(bm, cap_ends=True, segments=24, radius1=radius, radius2=radius, depth=length,
                                  matrix=Matrix.Translation((0.0, 0.0, z + length / 2)))
    lamp_object = mesh_object(scene, "Lamp", bmesh_mesh("Lamp", lamp, lamp_grey, smooth=False))
    lamp_object.location = tuple(lamp_at)

    # Everything is closed or faces into the room: nothing sees the faces' backs.
    one_sided(*bpy.data.materials)

    light_object(scene, "Ceiling Light", "AREA", 200.0,
                 look_at((0.7, 0.2, height - 0.02), (0.7, 0.2, 0.0), up=(0.0, 1.0, 0.0)), shape="SQUARE", size=1.0)
    bulb = np.eye(4)
    bulb[:3, 3] = lamp_at + (0.0, 0.0, 0.44)   # 7 cm above the stem; a point light shines every way
    light_object(scene, "Lamp Bulb", "POINT", 40.0, bulb, shadow_soft_size=0.05)
    set_world(scene, (0.0, 0.0, 0.0), 0.0)   # closed room: no ray reaches the world

    camera = Camera(look_at((2.20, -1.85, 1.60), (-0.3, 1.2, 0.6)), lens_mm=22.0, sensor_width_mm=36.0,
                    resolution_x=640, resolution_y=480, clip_start=0.05)
    camera_object(scene, "Camera", camera)
    # Lit surfaces reach radiance 1-4 (the table top about 3), past Standard's white; AgX,
    # Blender's default view, keeps them apart.
    scene.view_settings.view_transform = "AgX"
    reference_render(scene, samples_per_pixel=128, bounces=32)
    return scene


def standard_view(scene: bpy.types.Scene, eye, target, lens_mm: float) -> bpy.types.Scene:
    """A 640 × 480 camera at eye looking at target, the Standard view transform and a
    128-sample reference render set up; returns the scene."""
    camera_object(scene, "Camera", Camera(matrix_world=look_at(eye, target), lens_mm=lens_mm,
                                          resolution_x=640, resolution_y=480))
    scene.view_settings.view_transform = "Standard"
    reference_render(scene, samples_per_pixel=128, bounces=32)
    return scene


def everyday_room() -> bpy.types.Scene:
    """A room made the way artists make one: Blender's default Principled BSDF on every
    surface, a light panel hanging 1 mm under the ceiling, a fine checker floor, shelves
    standing against the back wall and boxes resting on the floor.

    4 × 3 × 2.5 m, closed; the camera stands inside by the front wall. The panel is an
    emissive plane (two-sided, as Cycles' emission is) of 0.6 × 0.6 m, strength 20.
    """
    scene = new_scene()
    W, D, H = 2.0, 1.5, 2.5
    wall = principled_material("Wall", (0.7, 0.7, 0.7), roughness=0.5, specular=None)
    red = principled_material("Red Paint", (0.7, 0.2, 0.15), roughness=0.5, specular=None)
    wood = principled_material("Shelf Wood", (0.45, 0.3, 0.18), roughness=0.5, specular=None)
    blue = principled_material("Blue Box", (0.2, 0.4, 0.7), roughness=0.5, specular=None)
    floor_material = textured_material("Floor Tiles", checker_image("Fine Tiles", 256, 32, (0.85, 0.82, 0.75),
                                                                    (0.25, 0.22, 0.2)), roughness=0.5)
    corner = [(-W, -D, 0), (W, -D, 0), (W, D, 0), (-W, D, 0), (-W, -D, H), (W, -D, H), (W, D, H), (-W, D, H)]
    floor = polygon_mesh("Floor", [np.array([corner[i] for i in (0, 1, 2, 3)], float)], floor_material)
    set_uvs(floor, [(0, 0), (2, 0), (2, 1.5), (0, 1.5)])       # 64 × 48 tiles of 6.25 cm
    mesh_object(scene, "Floor", floor)
    mesh_object(scene, "Ceiling", polygon_mesh("Ceiling", [np.array([corner[i] for i in (4, 7, 6, 5)], float)], wall))
    walls = [np.array([corner[i] for i in face], float) for face in ((0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3))]
    mesh_object(scene, "Walls", polygon_mesh("Walls", walls, wall))
    mesh_object(scene, "Red Wall", polygon_mesh("Red Wall", [np.array([corner[i] for i in (3, 7, 4, 0)], float)], red))
    half, z = 0.3, H - 0.001
    panel = np.array([(-half, -half, z), (-half, half, z), (half, half, z), (half, -half, z)], float)
    mesh_object(scene, "Light Panel", polygon_mesh("Light Panel", [panel], principled_material(
        "Panel", (0.8, 0.8, 0.8), roughness=0.5, specular=None, emission_color=(1.0, 1.0, 1.0),
        emission_strength=20.0)))
    # Shelves: two uprights and three boards, their backs against the back wall (y = D).
    depth, x0 = 0.3, -1.2
    shelves = [((0.02, depth, 1.6), (x0 + dx, D - depth / 2, 0.8)) for dx in (0.0, 0.9)]
    shelves += [((0.88, depth, 0.02), (x0 + 0.45, D - depth / 2, height)) for height in (0.3, 0.9, 1.5)]
    mesh_object(scene, "Shelves", boxes_mesh("Shelves", shelves, wood))
    boxes = [((0.6, 0.5, 0.45), (0.8, 0.2, 0.225)), ((0.3, 0.3, 0.3), (0.55, -0.5, 0.15))]
    mesh_object(scene, "Boxes", boxes_mesh("Boxes", boxes, blue))
    set_world(scene, (0.0, 0.0, 0.0), 0.0)
    return standard_view(scene, (0.0, -1.45, 1.2), (0.0, 1.0, 1.4), lens_mm=16.0)


def painted_lowpoly() -> bpy.types.Scene:
    """Low-poly, vertex-painted: every colour is a Color Attribute read by the default
    Principled BSDF (how low-poly artists colour), under a sun and a pale sky.

    A 2 × 2 m ground of 8 × 8 faces painted per corner (a smooth green-to-sand blend), a
    low-poly rock (icosphere, one subdivision) painted per face, and a cone tree.
    """
    scene = new_scene()

    def painted(name: str) -> bpy.types.Material:
        material = principled_material(name, (0.8, 0.8, 0.8), roughness=0.5, specular=None)
        nodes, links = material.node_tree.nodes, material.node_tree.links
        attribute = nodes.new("ShaderNodeVertexColor")
        attribute.layer_name = "Paint"
        links.new(attribute.outputs["Color"], nodes["Principled BSDF"].inputs["Base Color"])
        return material

    def paint(mesh: bpy.types.Mesh, colour_of) -> None:
        """A CORNER-domain Color Attribute "Paint": colour_of(corner position, face centre)."""
        layer = mesh.color_attributes.new("Paint", "FLOAT_COLOR", "CORNER")
        colours = []
        for polygon in mesh.polygons:
            for loop in polygon.loop_indices:
                vertex = mesh.vertices[mesh.loops[loop].vertex_index].co
                colours.append((*colour_of(np.array(vertex), np.array(polygon.center)), 1.0))
        layer.data.foreach_set("color", np.asarray(colours, np.float32).ravel())
        mesh.color_attributes.render_color_index = mesh.color_attributes.active_color_index = 0

    ground = bmesh_mesh("Ground", lambda bm: bmesh.ops.create_grid(bm, x_segments=8, y_segments=8, size=1.0),
                        painted("Ground Paint"))
    grass, sand = np.array([0.15, 0.45, 0.1]), np.array([0.75, 0.6, 0.35])
    paint(ground, lambda p, c: tuple(grass + (sand - grass) * (p[0] + 1.0) / 2.0))
    mesh_object(scene, "Ground", ground)
    rock = bmesh_mesh("Rock", lambda bm: bmesh.ops.create_icosphere(bm, subdivisions=1, radius=0.35),
                      painted("Rock Paint"))
    paint(rock, lambda p, c: (0.35 + 0.25 * (c[2] > 0), 0.33 + 0.2 * (c[0] > 0), 0.3))
    obj = mesh_object(scene, "Rock", rock)
    obj.location = (-0.4, 0.2, 0.0)
    sit_on_floor(obj)
    tree = bmesh_mesh("Tree", lambda bm: bmesh.ops.create_cone(bm, cap_ends=True, segments=6, radius1=0.3,
                                                               radius2=0.0, depth=1.0), painted("Tree Paint"))
    paint(tree, lambda p, c: (0.1, 0.3 + 0.2 * (p[2] + 0.5), 0.12))
    obj = mesh_object(scene, "Tree", tree)
    obj.location = (0.45, 0.1, 0.0)
    sit_on_floor(obj)
    light_object(scene, "Sun", "SUN", 3.0, look_at((2.0, -1.5, 3.0), (0.0, 0.0, 0.0)), angle=0.0)
    set_world(scene, (0.6, 0.75, 1.0), 0.5)
    return standard_view(scene, (0.0, -2.6, 1.6), (0.0, 0.0, 0.25), lens_mm=35.0)


def node_room() -> bpy.types.Scene:
    """Colours only Cycles' nodes know: a room whose every colour comes from a node set-up
    an artist builds, none of which Goral reads itself (Cycles evaluates them for it).

    3 × 3 × 2.5 m, closed, default Principled everywhere. The floor is an image checker
    tiled by a Mapping node (× 3 on the UV map); the walls a Noise Texture through a Color
    Ramp (Object coordinates); a box on the floor a Brick Texture (Generated); a ball a Mix
    Shader of two Principled BSDFs by a Wave Texture; the light panel under the ceiling
    emits through a Blackbody node (4500 K).
    """
    scene = new_scene()
    W, H = 1.5, 2.5

    def driven(name: str, build) -> bpy.types.Material:
        material = principled_material(name, (0.8, 0.8, 0.8), roughness=0.5, specular=None)
        tree = material.node_tree
        tree.links.new(build(tree.nodes, tree.links), tree.nodes["Principled BSDF"].inputs["Base Color"])
        return material

    def tiled_image(nodes, links):
        texture = nodes.new("ShaderNodeTexImage")
        texture.image = checker_image("Floor Checker", 256, 16, (0.85, 0.8, 0.7), (0.2, 0.2, 0.22))
        mapping = nodes.new("ShaderNodeMapping")
        mapping.inputs["Scale"].default_value = (3.0, 3.0, 1.0)
        links.new(nodes.new("ShaderNodeTexCoord").outputs["UV"], mapping.inputs["Vector"])
        links.new(mapping.outputs["Vector"], texture.inputs["Vector"])
        return texture.outputs["Color"]

    def noise_ramp(nodes, links):
        noise = nodes.new("ShaderNodeTexNoise")
        noise.inputs["Scale"].default_value = 2.0
        links.new(nodes.new("ShaderNodeTexCoord").outputs["Object"], noise.inputs["Vector"])
        ramp = nodes.new("ShaderNodeValToRGB")
        ramp.color_ramp.elements[0].color = (0.75, 0.7, 0.6, 1.0)
        ramp.color_ramp.elements[1].color = (0.35, 0.45, 0.55, 1.0)
        links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
        return ramp.outputs["Color"]

    def bricks(nodes, links):
        brick = nodes.new("ShaderNodeTexBrick")
        brick.inputs["Color1"].default_value = (0.6, 0.2, 0.12, 1.0)
        brick.inputs["Color2"].default_value = (0.45, 0.15, 0.1, 1.0)
        brick.inputs["Mortar"].default_value = (0.7, 0.7, 0.65, 1.0)
        brick.inputs["Scale"].default_value = 4.0
        return brick.outputs["Color"]

    floor = polygon_mesh("Floor", [np.array([(-W, -W, 0), (W, -W, 0), (W, W, 0), (-W, W, 0)], float)],
                         driven("Tiled Floor", tiled_image))
    set_uvs(floor, [(0, 0), (1, 0), (1, 1), (0, 1)])          # 48 × 48 tiles of 6.25 cm
    mesh_object(scene, "Floor", floor)
    corner = [(-W, -W, 0), (W, -W, 0), (W, W, 0), (-W, W, 0), (-W, -W, H), (W, -W, H), (W, W, H), (-W, W, H)]
    plain = principled_material("Ceiling", (0.75, 0.75, 0.75), roughness=0.5, specular=None)
    mesh_object(scene, "Ceiling", polygon_mesh("Ceiling", [np.array([corner[i] for i in (4, 7, 6, 5)], float)],
                                               plain))
    walls = [np.array([corner[i] for i in face], float)
             for face in ((0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0))]
    mesh_object(scene, "Walls", polygon_mesh("Walls", walls, driven("Noisy Plaster", noise_ramp)))
    box = mesh_object(scene, "Brick Box", boxes_mesh("Brick Box", [((0.6, 0.5, 0.5), (0.5, 0.4, 0.25))],
                                                     driven("Bricks", bricks)))
    box.rotation_euler.z = 0.3
    ball_material = bpy.data.materials.new("Striped Ball")
    tree = ball_material.node_tree
    nodes, links = tree.nodes, tree.links
    first = nodes["Principled BSDF"]
    first.inputs["Base Color"].default_value = (0.1, 0.35, 0.6, 1.0)
    second = nodes.new("ShaderNodeBsdfPrincipled")
    second.inputs["Base Color"].default_value = (0.85, 0.8, 0.3, 1.0)
    wave = nodes.new("ShaderNodeTexWave")
    wave.inputs["Scale"].default_value = 3.0
    mix = nodes.new("ShaderNodeMixShader")
    links.new(wave.outputs["Fac"], mix.inputs["Fac"])
    links.new(first.outputs["BSDF"], mix.inputs[1])
    links.new(second.outputs["BSDF"], mix.inputs[2])
    links.new(mix.outputs["Shader"], nodes["Material Output"].inputs["Surface"])
    ball_material.diffuse_color = (0.5, 0.55, 0.45, 1.0)
    ball = mesh_object(scene, "Ball", bmesh_mesh("Ball", lambda bm: bmesh.ops.create_uvsphere(
        bm, u_segments=32, v_segments=16, radius=0.3), ball_material, smooth=True))
    ball.location = (-0.5, -0.2, 0.3)
    lamp = principled_material("Warm Panel", (0.8, 0.8, 0.8), roughness=0.5, specular=None,
                               emission_strength=15.0)
    blackbody = lamp.node_tree.nodes.new("ShaderNodeBlackbody")
    blackbody.inputs["Temperature"].default_value = 4500.0
    lamp.node_tree.links.new(blackbody.outputs["Color"],
                             lamp.node_tree.nodes["Principled BSDF"].inputs["Emission Color"])
    half, z = 0.35, H - 0.001
    panel = np.array([(-half, -half, z), (-half, half, z), (half, half, z), (half, -half, z)], float)
    mesh_object(scene, "Light Panel", polygon_mesh("Light Panel", [panel], lamp))
    set_world(scene, (0.0, 0.0, 0.0), 0.0)
    return standard_view(scene, (0.3, -1.4, 1.3), (0.0, 0.6, 0.6), lens_mm=18.0)


SCENES = {"cornell_box": cornell_box, "furnace_box": furnace_box, "still_life": still_life,
          "furnished_room": furnished_room, "everyday_room": everyday_room,
          "painted_lowpoly": painted_lowpoly, "node_room": node_room}


def save(path: pathlib.Path) -> None:
    """Write path zstd-compressed, without keeping the previous file as a .blend1 backup."""
    bpy.context.preferences.filepaths.save_version = 0
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=True, check_existing=False)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=HERE,
                        help="directory for the .blend files (default: next to this script)")
    parser.add_argument("--only", nargs="+", choices=sorted(SCENES), metavar="NAME",
                        help=f"build only these scenes ({', '.join(SCENES)})")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.only or SCENES:
        SCENES[name]()
        path = args.out / f"{name}.blend"
        save(path)
        print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
