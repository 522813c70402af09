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
from ..core.patches import count
from .export import MAX_FACE_CORNERS
from .headless import QUALITY
from .lights import hidden_from_render

GEOMETRY = {"MESH", "CURVE", "SURFACE", "FONT", "META"}
# The estimate of a bake's time before it starts, from the six sample scenes at Medium in
# one process on 2 cores (bench/preflight.py, docs/results/preflight.json, 2026-12-18):
# - a pass casts 1.15–2.45 times its patches' form-factor and gather rays (shadow rays for
#   direct light and the gather's nodes come on top), about 1.5 for most scenes;
# - everything but the export, the solve included, came to 1.6–2.5 M rays per core-second;
#   1.7 M leaves room for an artist's Blender doing other work meanwhile;
# - what is left (export, write-back) is a fraction of a second, but for node set-ups that
#   Cycles evaluates into light maps (5.5 s for node_room), which this leaves out.
RAYS_PER_PASS = 1.5
RAYS_PER_CORE_SECOND = 1.7e6
FIXED_SECONDS = 0.5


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
        _kept[key] = _look(scene, context.evaluated_depsgraph_get())
    return _kept[key]


def _look(scene, depsgraph) -> Preflight:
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
    preset = QUALITY[scene.goral.quality.lower()]
    sizes = face_sizes(depsgraph)
    patch = sizes.patch_size(scene.goral.patch_size or None, preset)
    counted = sizes.count(patch)
    patches = int(min(counted, 2**62))
    settings = FormFactorSettings(samples=preset["samples"], rays=preset["rays"])
    try:
        plan = methods.plan("auto", max(counted, 1), settings, gather_rays=preset["gather"],
                            refine_passes=preset["refine"], count_at=sizes.count, patch_size=patch)
        memory, method = plan.bytes, plan.method
    except SceneError as error:
        memory, method = methods.estimate("sparse", counted, settings, preset["gather"]), "sparse"
        problems.append(("ERROR", f"{error} (raise Patch Size or lower the Quality)"))
    from ..core.bake import usable_cores

    rays = RAYS_PER_PASS * patches * (preset["rays"] + preset["gather"]) * (1 + preset["refine"])
    seconds = FIXED_SECONDS + rays / (RAYS_PER_CORE_SECOND * usable_cores())
    return Preflight(patches, memory, method, seconds, tuple(problems))


@dataclass(frozen=True)
class FaceSizes:
    """The sizes the bake cuts faces by, of every rendered object and instance, modifiers
    applied (the count before the export, shared by the pre-flight and the bake's
    check_size).

    groups : ((along, across, longest), scale, sides, instances) per mesh, scale and
        sides: a mesh's quads' longer pairs of opposite sides and its other faces'
        triangles' longest edges, in its own space; the cube root of its instances'
        matrix determinant (exact for a uniform scale); 2 for two-sided, 1 with Backface
        Culling on; how many instances share them
    diagonal : the scene's bounding-box diagonal (what a quality's patch size is a share of)
    """

    groups: tuple
    diagonal: float

    def patch_size(self, asked: float | None, preset: dict) -> float:
        """The patch size a bake uses: ``asked`` (scene units), else the preset's share of
        the diagonal."""
        return asked if asked else self.diagonal * preset["patch_fraction"]

    def count(self, patch_size: float) -> float:
        """Patches the bake starts from at ``patch_size``: each face cut as
        core/patches.subdivide cuts it (a quad into a grid of ceil(side / patch size) per
        side, any other face into triangles of k² pieces each, k = ceil(longest edge /
        patch size)), on its sides. The cuts along contacts (core/contacts.py) come on top
        and are not counted. A float: a count past int64 is still one to refuse."""
        patch_size = max(patch_size, 1e-300)
        return sum(instances * count(scale * along, scale * across, scale * longest, patch_size, sides, sides)
                   for (along, across, longest), scale, sides, instances in self.groups)


def face_sizes(depsgraph) -> FaceSizes:
    """The face sizes of everything a bake of ``depsgraph`` would export, read in bulk."""
    groups: dict = {}                          # (mesh, scale, sides): [its face sizes, instances]
    sizes_of: dict = {}                        # a mesh's face sizes, measured once however often instanced
    boxes = []
    for instance in depsgraph.object_instances:
        obj = instance.object
        if obj.type not in GEOMETRY or hidden_from_render(instance):
            continue
        matrix = np.array(instance.matrix_world)
        sizes, box = _face_sizes(obj, sizes_of)
        boxes.append(box @ matrix[:3, :3].T + matrix[:3, 3])
        culled = [slot.material.use_backface_culling for slot in obj.material_slots if slot.material]
        # Faces are cut by their lengths in the scene: a scaled instance, by the cube root of its
        # matrix's determinant (exact for a uniform scale).
        scale = round(abs(float(np.linalg.det(matrix[:3, :3]))) ** (1 / 3), 4)
        key = (id(sizes), scale, 1 if culled and all(culled) else 2)
        groups.setdefault(key, [sizes, 0])[1] += 1
    diagonal = float(np.linalg.norm(np.ptp(np.concatenate(boxes), axis=0))) if boxes else 0.0
    return FaceSizes(tuple((sizes, scale, sides, instances)
                           for (_, scale, sides), (sizes, instances) in groups.items()), diagonal)


def _face_sizes(obj, sizes_of: dict) -> tuple[tuple, np.ndarray]:
    """A mesh's quads' longer pairs of opposite sides and its other faces' triangles'
    longest edges (a fan from each face's first corner), and its bounding box's (8, 3)
    corners, in the object's own space; measured once per mesh however often instanced."""
    data = obj.data if obj.type == "MESH" else None
    key = data.as_pointer() if data is not None else obj.as_pointer()
    if key not in sizes_of:
        mesh = data if data is not None else obj.to_mesh()
        try:
            sizes_of[key] = (_sizes_of(mesh), np.array([tuple(corner) for corner in obj.bound_box]))
        finally:
            if data is None:
                obj.to_mesh_clear()
    return sizes_of[key]


def _sizes_of(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(along, across, longest) of a mesh. Faces the export refuses (past its corners a
    face, or with coordinates not finite) count as one patch: the export names them."""
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    loops = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", loops)
    starts, totals = (np.empty(len(mesh.polygons), np.int64) for _ in range(2))
    mesh.polygons.foreach_get("loop_start", starts)
    mesh.polygons.foreach_get("loop_total", totals)
    corner = co.reshape(-1, 3)[loops]
    quad = starts[totals == 4][:, None] + np.arange(4)
    q = corner[quad]
    side = lambda a, b: np.linalg.norm(q[:, a] - q[:, b], axis=1)  # noqa: E731
    along, across = np.maximum(side(1, 0), side(2, 3)), np.maximum(side(3, 0), side(2, 1))
    others = np.flatnonzero((totals != 4) & (totals >= 3) & (totals <= MAX_FACE_CORNERS))
    fan = totals[others] - 2                             # a k-gon's fan has k − 2 triangles
    fans = np.repeat(others, fan)
    step = np.arange(fan.sum()) - np.repeat(np.cumsum(fan) - fan, fan)   # 0 … k − 3 in each
    first, b, c = corner[starts[fans]], corner[starts[fans] + 1 + step], corner[starts[fans] + 2 + step]
    longest = np.maximum.reduce([np.linalg.norm(b - first, axis=1), np.linalg.norm(c - b, axis=1),
                                 np.linalg.norm(first - c, axis=1)])
    return tuple(np.nan_to_num(lengths, nan=0.0, posinf=0.0) for lengths in (along, across, longest))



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
