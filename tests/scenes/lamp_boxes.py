"""Lambert Cornell boxes lit by an Emission-only quad just under the ceiling, built with bpy
as an artist builds them: the scenes of tests/scenes/test_blotches.py and bench/blotches.py.

Cornell's measured box scaled to ``scale`` metres, every surface a Diffuse BSDF (roughness
0: Lambert) with no backface culling, lit only by its lamp: a quad with an Emission shader
alone (no BSDF, so black, and two-sided) ``gap`` metres under the ceiling, 105×130 mm per
0.56 m of box, radiance (17, 12, 4)·(0.56 / scale)² so the room's light is the same at
every scale. Such a lamp lights the ceiling right above it with nearly its own radiance:
a small, very bright surface that passes its light on through a few rays.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from goral.core import samples

CORNELL = 0.5592                                   # the measured box's depth, metres
LAMP = (17.0, 12.0, 4.0)


def lambert(name: str, colour) -> bpy.types.Material:
    """A Diffuse BSDF of roughness 0 (Lambert), as an artist picks it from the Add menu."""
    material = bpy.data.materials.new(name)
    tree = material.node_tree
    tree.nodes.remove(tree.nodes["Principled BSDF"])
    node = tree.nodes.new("ShaderNodeBsdfDiffuse")
    node.inputs["Color"].default_value = (*colour, 1.0)
    node.inputs["Roughness"].default_value = 0.0
    tree.links.new(node.outputs["BSDF"], tree.nodes["Material Output"].inputs["Surface"])
    material.diffuse_color = (*colour, 1.0)
    return material


def emission(name: str, radiance) -> bpy.types.Material:
    """An Emission shader alone: black and two-sided in Cycles."""
    radiance = np.asarray(radiance, float)
    material = bpy.data.materials.new(name)
    tree = material.node_tree
    tree.nodes.remove(tree.nodes["Principled BSDF"])
    node = tree.nodes.new("ShaderNodeEmission")
    node.inputs["Color"].default_value = (*(radiance / radiance.max()), 1.0)
    node.inputs["Strength"].default_value = float(radiance.max())
    tree.links.new(node.outputs["Emission"], tree.nodes["Material Output"].inputs["Surface"])
    return material


def mesh(scene, name: str, polygons, material) -> bpy.types.Object:
    vertices = np.concatenate(polygons)
    faces, start = [], 0
    for polygon in polygons:
        faces.append(tuple(range(start, start + len(polygon))))
        start += len(polygon)
    data = bpy.data.meshes.new(name)
    data.from_pydata(vertices.tolist(), [], faces)
    data.materials.append(material)
    data.update()
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    return obj


def lamp_box(scale: float, gap: float, resolution: int) -> bpy.types.Scene:
    """The scene of the module docstring, from factory settings: a ``scale``-metre Lambert
    Cornell box, its Emission-only lamp ``gap`` metres under the ceiling; Cornell's camera
    sees it square at ``resolution`` pixels. Returns the scene."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    factor = scale / CORNELL
    arrays = samples.cornell_box()
    polygons = [np.asarray(p, float) * factor for p in face_polygons(arrays)]
    names = list(samples._CORNELL_MM)
    white = lambert("White", samples.WHITE)
    colours = {"left": lambert("Red", samples.RED), "right": lambert("Green", samples.GREEN)}
    titles = {"floor": "Floor", "ceiling": "Ceiling", "back": "Back Wall", "left": "Left Wall",
              "right": "Right Wall"}
    ceiling = polygons[names.index("ceiling")][0][2]
    for key, polygon in zip(names, polygons):
        if key == "light":
            quad = polygon.copy()
            quad[:, 2] = ceiling - gap
            radiance = np.asarray(LAMP) / factor ** 2
            mesh(scene, "Lamp", [quad], emission("Lamp", radiance))
        else:
            mesh(scene, titles[key], [polygon], colours.get(key, white))
    blocks = polygons[len(names):]
    mesh(scene, "Short Block", blocks[:5], white)
    mesh(scene, "Tall Block", blocks[5:], white)
    camera = samples.cornell_camera(resolution, resolution)
    matrix = np.asarray(camera.matrix_world, float).copy()
    matrix[:3, 3] *= factor
    data = bpy.data.cameras.new("Camera")
    data.lens, data.sensor_width, data.sensor_height = camera.lens_mm, camera.sensor_width_mm, camera.sensor_height_mm
    data.sensor_fit = camera.sensor_fit
    data.clip_start, data.clip_end = 0.01 * factor, 100 * factor
    obj = bpy.data.objects.new("Camera", data)
    obj.matrix_world = Matrix(matrix.tolist())
    scene.collection.objects.link(obj)
    scene.camera = obj
    scene.render.resolution_x = scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.world = bpy.data.worlds.new("World")
    scene.world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.0
    return scene


def face_polygons(arrays) -> list[np.ndarray]:
    """The faces of a core scene as (k, 3) corner arrays."""
    starts = arrays.face_starts
    return [arrays.vertices[arrays.corner_vertices[a:b]] for a, b in zip(starts[:-1], starts[1:])]
