"""Small .blend files built in code, and the bake command run on them as a user runs it."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import bpy
import numpy as np

SAMPLES = Path(__file__).resolve().parents[2] / "sample_scenes"


def bake(*args, cwd: Path | None = None, timeout: int = 600) -> subprocess.CompletedProcess:
    """``python -m goral bake …`` in a child process, as from a shell."""
    return subprocess.run([sys.executable, "-m", "goral", "bake", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=timeout)


def last_line(done: subprocess.CompletedProcess) -> str:
    lines = done.stderr.strip().splitlines()
    return lines[-1] if lines else ""


def digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def report(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def empty_scene() -> bpy.types.Scene:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = 32, 24
    return scene


def material(name: str, base=(0.8, 0.8, 0.8), emission=(0.0, 0.0, 0.0), strength=0.0, specular=0.0):
    """A Principled BSDF material; diffuse (Specular IOR Level 0) unless ``specular`` is
    given (Blender's default is 0.5)."""
    mat = new_material(name)
    node = mat.node_tree.nodes["Principled BSDF"]
    node.inputs["Specular IOR Level"].default_value = specular
    node.inputs["Base Color"].default_value = (*base, 1.0)
    node.inputs["Emission Color"].default_value = (*emission, 1.0)
    node.inputs["Emission Strength"].default_value = strength
    return mat


def new_material(name: str) -> bpy.types.Material:
    """A material with its node tree (Blender 4.x makes one only with Use Nodes on)."""
    material = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0) and not material.use_nodes:      # 5.x: always, and deprecated
        material.use_nodes = True
    return material


def mesh_object(scene, name: str, vertices, faces, mat=None) -> bpy.types.Object:
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(v) for v in vertices], [], [tuple(f) for f in faces])
    mesh.update()
    if mat is not None:
        mesh.materials.append(mat)
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    return obj


def plane(scene, name: str, size=1.0, z=0.0, mat=None) -> bpy.types.Object:
    h = size / 2
    return mesh_object(scene, name, [(-h, -h, z), (h, -h, z), (h, h, z), (-h, h, z)], [(0, 1, 2, 3)], mat)


def camera(scene, location=(0.0, 0.0, 5.0), rotation=(0.0, 0.0, 0.0), ortho_scale=None):
    data = bpy.data.cameras.new("Camera")
    if ortho_scale is not None:
        data.type, data.ortho_scale = "ORTHO", ortho_scale
    obj = bpy.data.objects.new("Camera", data)
    obj.location, obj.rotation_euler = location, rotation
    scene.collection.objects.link(obj)
    scene.camera = obj
    return obj


def aim(obj, target):
    """Turns a camera (or light) so its −Z looks at ``target``, +Y up; returns it."""
    from mathutils import Vector

    obj.rotation_euler = (Vector(target) - obj.location).to_track_quat("-Z", "Y").to_euler()
    return obj


def world(scene, colour=(0.0, 0.0, 0.0), strength=0.0):
    scene.world = bpy.data.worlds.new("World")
    background = scene.world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (*colour, 1.0)
    background.inputs["Strength"].default_value = strength


def save(path: Path) -> Path:
    bpy.context.preferences.filepaths.save_version = 0
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=True)
    return path


def corner_colours(path: Path, name: str, attribute: str = "Goral") -> np.ndarray:
    """The baked colour attribute of one object in a .blend, (loops, 3)."""
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    data = bpy.data.objects[name].data.color_attributes[attribute].data
    values = np.empty(len(data) * 4, np.float32)
    data.foreach_get("color", values)
    return values.reshape(-1, 4)[:, :3]
