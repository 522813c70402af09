"""What the Radiosity panel says before a bake: an estimate of patches and memory, and the
scene's problems, each named with what to do. Cheap enough to redraw with: it reads
object sizes, flags and face areas in bulk, and is kept until something changes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import methods
from ..core.errors import SceneError
from ..core.formfactors import FormFactorSettings
from .headless import QUALITY

GEOMETRY = {"MESH", "CURVE", "SURFACE", "FONT", "META"}
# Rays a second the ray stages cast per core (bench/methods.py --scenes, 2026-12-17: 5.4 M
# rays/s for form-factor rows and 6.1 M for the gather's, on 2 cores), and what a bake
# costs besides its rays (export, solve, write-back), for the estimate before a bake.
RAYS_PER_CORE_SECOND = 2.7e6
FIXED_SECONDS = 1.0


@dataclass(frozen=True)
class Preflight:
    """patches : about how many (both sides of two-sided faces); memory : bytes the bake
    would take by the method it would use; method : that method; seconds : about how long
    it would take in Blender; problems : (level, message) with level "ERROR" (the bake
    would refuse) or "WARNING"."""

    patches: int
    memory: int
    method: str
    seconds: float
    problems: tuple


_kept: dict = {}


def forget() -> None:
    """Called when the scene changes: the next draw looks again."""
    _kept.clear()


def check(context) -> Preflight:
    """The estimate and problems of the current scene, at its Radiosity settings (cached)."""
    scene = context.scene
    key = (scene.name, scene.goral.quality, round(scene.goral.patch_size, 6), scene.frame_current)
    if key not in _kept:
        _kept.clear()
        _kept[key] = _look(scene)
    return _kept[key]


def _look(scene) -> Preflight:
    problems = []
    objects = [o for o in scene.objects if o.type in GEOMETRY]
    rendered = [o for o in objects if not o.hide_render]
    hidden = sorted(o.name for o in objects if o.hide_render and o.visible_get())
    if hidden:
        problems.append(("WARNING", f"shown in the viewport but disabled in renders, so not baked: "
                                    f"{', '.join(hidden[:5])}{' …' if len(hidden) > 5 else ''} "
                                    "(enable them in Outliner → Restrict Toggles → Render)"))
    linked = sorted(o.name for o in rendered if o.type == "MESH" and o.data.library is not None)
    if linked:
        problems.append(("ERROR", f"library-linked meshes cannot take colours: {', '.join(linked)} "
                                  "(Object → Relations → Make Local)"))
    missing = sorted(image.name for image in bpy.data.images if image.source == "FILE" and image.users
                     and not image.packed_file and not _exists(image))
    if missing:
        problems.append(("WARNING", f"image files not found, baked with the base colour instead: "
                                    f"{', '.join(missing)} (File → External Data → Find Missing Files)"))
    if not rendered:
        problems.append(("ERROR", "nothing to bake: add a mesh, or enable the hidden ones for render"))
    if not _lit(scene, rendered):
        problems.append(("ERROR", "nothing lights the scene: add a light, an emissive material or a "
                                  "world colour"))
    patches = _patches(scene, rendered)
    preset = QUALITY[scene.goral.quality.lower()]
    settings = FormFactorSettings(samples=preset["samples"], rays=preset["rays"])
    try:
        plan = methods.plan("auto", max(patches, 1), settings, gather_rays=preset["gather"])
        memory, method = plan.bytes, plan.method
    except SceneError as error:
        memory, method = methods.estimate("sparse", patches, settings, preset["gather"]), "sparse"
        problems.append(("ERROR", f"{error} (raise Patch Size or lower the Quality)"))
    from ..core.bake import usable_cores

    rays = patches * (preset["rays"] + preset["gather"]) * (1 + preset["refine"])
    seconds = FIXED_SECONDS + rays / (RAYS_PER_CORE_SECOND * usable_cores())
    return Preflight(patches, memory, method, seconds, tuple(problems))


def _patches(scene, objects) -> int:
    """Patches of each object: its surface (its faces' areas for a mesh, its bounding box's
    for the rest) over the patch size the bake would use, but never fewer than its faces
    (a patch is never coarser than a face); on both sides unless Backface Culling is on."""
    surfaces, corners = [], []
    for obj in objects:
        matrix = np.array(obj.matrix_world)
        box = np.array([obj.matrix_world @ _vector(c) for c in obj.bound_box])
        corners.append(box)
        faces = 0
        if obj.type == "MESH" and len(obj.data.polygons):
            faces = len(obj.data.polygons)
            face_areas = np.empty(faces)
            obj.data.polygons.foreach_get("area", face_areas)
            area = face_areas.sum() * abs(np.linalg.det(matrix[:3, :3])) ** (2 / 3)
        else:
            size = np.ptp(box, axis=0)
            area = 2 * (size[0] * size[1] + size[1] * size[2] + size[0] * size[2])
        culled = [slot.material.use_backface_culling for slot in obj.material_slots if slot.material]
        surfaces.append((area, faces, 1 if culled and all(culled) else 2))
    if not corners:
        return 0
    if scene.goral.patch_size > 0:
        patch = scene.goral.patch_size
    else:
        extent = np.ptp(np.concatenate(corners), axis=0)
        patch = float(np.linalg.norm(extent)) * QUALITY[scene.goral.quality.lower()]["patch_fraction"]
    return int(sum(sides * max(math.ceil(area / max(patch * patch, 1e-12)), faces)
                   for area, faces, sides in surfaces))


def _lit(scene, objects) -> bool:
    if any(o.type == "LIGHT" and not o.hide_render and o.data.energy > 0 for o in scene.objects):
        return True
    world = scene.world
    if world is not None and world.node_tree is not None:
        background = world.node_tree.nodes.get("Background")
        if background is None or background.inputs["Strength"].is_linked or background.inputs["Color"].is_linked:
            return True
        colour = background.inputs["Color"].default_value
        if background.inputs["Strength"].default_value > 0 and max(colour[:3]) > 0:
            return True
    for obj in objects:
        for slot in obj.material_slots:
            if emits(slot.material):
                return True
    return False


def emits(material: bpy.types.Material | None) -> bool:
    """Whether a material emits light through a Principled BSDF or an Emission node."""
    if material is None or material.node_tree is None:
        return False
    for node in material.node_tree.nodes:
        if node.bl_idname == "ShaderNodeBsdfPrincipled":
            strength, colour = node.inputs["Emission Strength"], node.inputs["Emission Color"]
            if (strength.is_linked or strength.default_value > 0) and \
                    (colour.is_linked or max(colour.default_value[:3]) > 0):
                return True
        elif node.bl_idname == "ShaderNodeEmission":
            strength = node.inputs["Strength"]
            if strength.is_linked or strength.default_value > 0:
                return True
    return False


def _exists(image) -> bool:
    import os

    return os.path.exists(bpy.path.abspath(image.filepath, library=image.library))


def _vector(corner):
    from mathutils import Vector

    return Vector(corner)
