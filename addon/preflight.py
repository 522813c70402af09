"""What the Radiosity panel says before a bake: an estimate of patches and memory, and the
scene's problems, each named with what to do. Cheap enough to redraw with: it reads
object sizes, flags and face areas in bulk, and is kept until something changes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import bpy
import numpy as np

from ..core import methods
from ..core.errors import SceneError, name_list
from ..core.formfactors import FormFactorSettings
from ..core.patches import count
from . import materials
from .export import MAX_FACE_CORNERS
from .headless import QUALITY, split_over
from .lights import hidden_from_render
from .messages import in_panel_words

GEOMETRY = {"MESH", "CURVE", "SURFACE", "FONT", "META"}
# The estimate of a bake's time from the click to the colours (Terms.row): fitted by
# `bench/preflight.py --fit` on the six sample scenes at Draft and Medium, baked through
# the add-on on 2 cores (docs/results/preflight.json; fitted again on 2026-12-22 after the
# contacts and the contour integral got fast, which halved the per-patch cost and made
# faces cost nothing a bake can tell), checked on four scenes not fitted:
# - a pass casts about 1.5 times its patches' form-factor and gather rays (the gather's
#   nodes, one per patch corner, are about as many as the patches), plus ~20 shadow rays
#   a patch and light;
# - besides the rays, a bake costs per patch (cutting faces, contacts, the solve's set-up)
#   whatever the quality: why Draft is barely faster than Medium when a Subdivision mesh's
#   faces, each already smaller than a patch, make most of the patches; per evaluated
#   face (export and write-back); per patch and object (the cuts along contacts); and
#   seconds per object whose materials Cycles evaluates first (node set-ups).
RAYS_PER_PASS = 1.5
SHADOW_RAYS_PER_LIGHT = 20.0
RAYS_PER_CORE_SECOND = 1.95e6
SECONDS_PER_PATCH = 6.3e-5
SECONDS_PER_FACE = 0.0
SECONDS_PER_PATCH_OBJECT = 7.8e-6
CYCLES_SECONDS_PER_OBJECT = 2.0
FIXED_SECONDS = 0.21
# Local Workers' start to their first job, when they start (bench/ui.py --local-workers:
# 7.8–10.2 s on 2 busy cores, docs/results/ui_local_workers.json).
FARM_START_SECONDS = 8.0


@dataclass(frozen=True)
class Preflight:
    """patches : about how many (both sides of two-sided faces); memory : bytes the bake
    would take by the method it would use; method : that method; seconds : about how long
    it would take in Blender; problems : (level, message) with level "ERROR" (the bake
    would refuse) or "WARNING"; terms : what ``seconds`` was estimated from."""

    patches: int
    memory: int
    method: str
    seconds: float
    problems: tuple
    terms: Terms | None = None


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
    left_out = left_out_of_render(scene, objects)
    rendered = [o for o in objects if o.name not in left_out]
    if left_out:
        problems.append(("WARNING", left_out_text(left_out)))
    linked = sorted(o.name for o in rendered if o.type == "MESH" and o.data.library is not None)
    if linked:
        problems.append(("ERROR", f"library-linked meshes cannot take colours: {name_list(linked)} "
                                  "(Object → Relations → Make Local)"))
    sharing = shared_meshes(rendered)
    if sharing:
        problems.append(("WARNING", f"{name_list(sharing)} share{'s' if len(sharing) == 1 else ''} a mesh with "
                                    "another object: the bake gives each its own copy of the mesh, since "
                                    "they are lit differently (linked duplicates become single-user)"))
    missing = sorted(image.name for image in bpy.data.images if image.source == "FILE" and image.users
                     and not image.packed_file and not _exists(image))
    if missing:
        problems.append(("WARNING", f"image files not found, baked with the base colour instead: "
                                    f"{name_list(missing)} (File → External Data → Find Missing Files)"))
    if not rendered:
        problems.append(("ERROR", "nothing to bake: add a mesh, or enable the hidden ones for render"))
    if not _lit(scene, rendered):
        problems.append(("ERROR", "nothing lights the scene: add a light, an emissive material or a "
                                  "world colour"))
    preset = QUALITY[scene.goral.quality.lower()]
    sizes = face_sizes(depsgraph, as_rendered=rendered)
    patch = sizes.patch_size(scene.goral.patch_size or None, preset)
    split = split_over(scene.goral.patch_size)
    counted = sizes.count(patch, split)
    patches = int(min(counted, 2**62))
    settings = FormFactorSettings(samples=preset["samples"], rays=preset["rays"])
    try:
        plan = methods.plan("auto", max(counted, 1), settings, gather_rays=preset["gather"],
                            refine_passes=preset["refine"], count_at=lambda size: sizes.count(size, split),
                            patch_size=patch)
        memory, method = plan.bytes, plan.method
    except SceneError as error:
        memory, method = methods.estimate("sparse", counted, settings, preset["gather"]), "sparse"
        problems.append(("ERROR", f"{error} (raise Patch Size or lower the Quality)"))
    from ..core.bake import usable_cores

    lamps = [o for o in scene.objects if o.type == "LIGHT"]
    terms = Terms(patches, sizes.faces, len(lamps) - len(left_out_of_render(scene, lamps)),
                  sum(1 for o in rendered if o.type in GEOMETRY), cycles_evaluated(rendered))
    seconds = estimate_seconds(terms, preset, usable_cores(), _farm_starts(patches, preset, method))
    return Preflight(patches, memory, method, seconds,
                     tuple((level, in_panel_words(message)) for level, message in problems), terms)


@dataclass(frozen=True)
class Terms:
    """What a bake's time grows with: patches (the pre-flight's count), evaluated faces,
    lights, objects (the cuts along contacts pair them) and objects whose colours Cycles
    evaluates (materials Goral does not read itself)."""

    patches: int
    faces: int
    lights: int
    objects: int
    cycles_objects: int

    def row(self, preset: dict, cores: int) -> list[float]:
        """The model's terms, multiplied by FIXED_SECONDS, SECONDS_PER_PATCH,
        SECONDS_PER_FACE, 1 / RAYS_PER_CORE_SECOND, SECONDS_PER_PATCH_OBJECT and
        CYCLES_SECONDS_PER_OBJECT."""
        passes = 1 + preset["refine"]
        rays = (RAYS_PER_PASS * self.patches * (preset["rays"] + preset["gather"]) * passes
                + SHADOW_RAYS_PER_LIGHT * self.patches * max(self.lights, 1) * passes)
        return [1.0, self.patches, self.faces, rays / max(cores, 1), self.patches * self.objects,
                self.cycles_objects]


def estimate_seconds(terms: Terms, preset: dict, cores: int, farm: bool = False) -> float:
    """About how long a bake takes from the click to the colours, at a quality preset."""
    weights = [FIXED_SECONDS, SECONDS_PER_PATCH, SECONDS_PER_FACE, 1 / RAYS_PER_CORE_SECOND,
               SECONDS_PER_PATCH_OBJECT, CYCLES_SECONDS_PER_OBJECT]
    return (sum(w * t for w, t in zip(weights, terms.row(preset, cores)))
            + (FARM_START_SECONDS if farm else 0.0))


def cycles_evaluated(objects) -> int:
    """How many objects have a material whose colours Cycles evaluates before the bake."""
    from .materials import _read_material

    read: dict = {}

    def needs(material) -> bool:
        if material is None:
            return False
        if material.name not in read:
            surface = _read_material(material)
            read[material.name] = surface.cycles_colour is not None or surface.cycles_emission
        return read[material.name]

    return sum(1 for o in objects if any(needs(slot.material) for slot in getattr(o, "material_slots", ())))


def _farm_starts(patches: int, preset: dict, method: str) -> bool:
    """Whether the preferences' farm would start for this bake (Local Workers: only when
    the form factors have jobs enough to pay, as farm/session.py decides)."""
    from . import preferences

    prefs = preferences.get()
    if prefs is None or prefs.farm == "HERE":
        return False
    if prefs.farm == "REMOTE":
        return True
    from ..core.formfactors import rows_per_block
    from ..farm.session import FARM_MIN_JOBS

    count = max(patches, 1)
    settings = FormFactorSettings(method="hemisphere" if method == "sparse" else "analytic",
                                  samples=preset["samples"], rays=preset["rays"])
    return -(-count // rows_per_block(count, settings)) >= FARM_MIN_JOBS


def left_out_of_render(scene, objects) -> dict:
    """The objects a bake leaves out, as the render does (name: why): disabled in renders,
    or only in collections excluded from the view layer or disabled in renders. Objects
    hidden in the viewport only are baked."""
    layer = bpy.context.view_layer if bpy.context.view_layer.name in scene.view_layers else scene.view_layers[0]
    excluded, disabled = set(), set()

    def walk(layer_collection, off: bool, off_render: bool):
        collection = layer_collection.collection
        off = off or layer_collection.exclude
        off_render = off_render or collection.hide_render
        (excluded if off else disabled if off_render else set()).add(collection.name)
        for child in layer_collection.children:
            walk(child, off, off_render)

    walk(layer.layer_collection, False, False)
    kept = {}
    for obj in objects:
        if obj.hide_render:
            kept[obj.name] = "disabled in renders"
            continue
        homes = [c.name for c in obj.users_collection]
        if homes and all(name in excluded | disabled for name in homes):
            kept[obj.name] = ("in a collection excluded from the view layer" if all(n in excluded for n in homes)
                              else "in a collection disabled in renders")
    return kept


def left_out_text(left_out: dict) -> str:
    fixes = {"disabled in renders": "Outliner → Restrict Toggles → Disable in Renders",
             "in a collection excluded from the view layer": "tick the collection's checkbox in the Outliner",
             "in a collection disabled in renders": "the collection's camera icon in the Outliner"}
    parts = []
    for why, fix in fixes.items():
        names = sorted(name for name, reason in left_out.items() if reason == why)
        if names:
            parts.append(f"{why}: {name_list(names)} ({fix})")
    return "left out of the bake, as of the render: " + "; ".join(parts)


def shared_meshes(rendered) -> list[str]:
    """The objects that will get their own copy of a mesh they share (all but the first of
    each mesh, as writeback makes them single-user)."""
    by_mesh: dict = {}
    for obj in rendered:
        if obj.type == "MESH" and obj.data.library is None:
            by_mesh.setdefault(obj.data.name, []).append(obj.name)
    return sorted(name for names in by_mesh.values() for name in sorted(names)[1:])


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
    faces : how many faces the groups measure, every instance counted
    """

    groups: tuple
    diagonal: float
    faces: int = 0

    def patch_size(self, asked: float | None, preset: dict) -> float:
        """The patch size a bake uses: ``asked`` (scene units), else the preset's share of
        the diagonal."""
        return asked if asked else self.diagonal * preset["patch_fraction"]

    def count(self, patch_size: float, split_over: float = 0.0) -> float:
        """Patches the bake starts from at ``patch_size``: each face cut as
        core/patches.subdivide cuts it (a quad into a grid of ceil(side / patch size) per
        side, any other face into triangles of k² pieces each, k = ceil(longest edge /
        patch size)), on its sides. The cuts along contacts (core/contacts.py) come on top
        and are not counted. A float: a count past int64 is still one to refuse."""
        patch_size = max(patch_size, 1e-300)
        return sum(instances * count(scale * along, scale * across, scale * longest, patch_size, sides, sides,
                                     split_over)
                   for (along, across, longest), scale, sides, instances in self.groups)


def face_sizes(depsgraph, as_rendered=None) -> FaceSizes:
    """The face sizes of everything a bake of ``depsgraph`` would export, read in bulk.

    ``as_rendered`` (the pre-flight, on the viewport's depsgraph): the objects the render
    bakes. Those the viewport leaves out (hidden in it) are measured from their own mesh,
    and a Subdivision modifier's levels beyond the viewport's count as the render's: each
    level a face's four quarters, at half its size."""
    groups: dict = {}                          # (mesh, scale, sides): [its face sizes, instances]
    sizes_of: dict = {}                        # a mesh's face sizes, measured once however often instanced
    boxes = []
    faces = 0
    render = bpy.context.scene.render if as_rendered is not None else None

    def add(obj, matrix, levels):
        nonlocal faces
        sizes, box = _face_sizes(obj, sizes_of)
        boxes.append(box @ matrix[:3, :3].T + matrix[:3, 3])
        culled = [not materials.two_sided(slot.material) for slot in obj.material_slots if slot.material]
        # Faces are cut by their lengths in the scene: a scaled instance, by the cube root of its
        # matrix's determinant (exact for a uniform scale).
        scale = round(abs(float(np.linalg.det(matrix[:3, :3]))) ** (1 / 3), 4) / 2 ** levels
        key = (id(sizes), scale, 1 if culled and all(culled) else 2)
        groups.setdefault(key, [sizes, 0])[1] += 4 ** levels
        faces += sum(len(lengths) for lengths in sizes) * 4 ** levels

    seen = set()
    for instance in depsgraph.object_instances:
        obj = instance.object
        if obj.type not in GEOMETRY or hidden_from_render(instance):
            continue
        seen.add(obj.original.name)
        add(obj, np.array(instance.matrix_world), 0 if render is None else _levels_beyond(obj.original, render, True))
    for obj in as_rendered or ():
        if obj.name not in seen and obj.type in GEOMETRY:           # hidden in the viewport: baked all the same
            add(obj, np.array(obj.matrix_world), _levels_beyond(obj, render, False))
    diagonal = float(np.linalg.norm(np.ptp(np.concatenate(boxes), axis=0))) if boxes else 0.0
    return FaceSizes(tuple((sizes, scale, sides, instances)
                           for (_, scale, sides), (sizes, instances) in groups.items()), diagonal, faces)


def _levels_beyond(obj, render, evaluated: bool) -> int:
    """Subdivision levels the render adds to what was measured: the render's levels less
    the viewport's (``evaluated``) or less none (an object's own mesh), Simplify included."""
    levels = 0
    for modifier in getattr(obj, "modifiers", ()):
        if modifier.type != "SUBSURF" or not modifier.show_render:
            continue
        rendered, shown = modifier.render_levels, modifier.levels if modifier.show_viewport and evaluated else 0
        if render.use_simplify:
            rendered = min(rendered, render.simplify_subdivision_render)
            shown = min(shown, render.simplify_subdivision) if evaluated else 0
        levels += max(rendered - shown, 0)
    return min(levels, 8)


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
