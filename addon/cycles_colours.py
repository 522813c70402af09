"""Colours Goral does not read from nodes itself, evaluated by Cycles.

A base colour from procedural textures, Mix nodes, mapped or projected images, or a
shader Goral does not know, is baked by Cycles into a light-map atlas of the object
(core/lightmap.py), which the engine then samples like any image texture, at patches
and at rendered pixels. Node-driven emission is baked the same way and averaged per
face. Everything is done on copies in a scene of its own, removed afterwards: the
user's objects, materials and scenes are never touched.

Two kinds of bake (docs/materials.md):
- ``base``: a Principled or Diffuse BSDF whose colour input is driven by nodes. The
  copy routes that input into a Diffuse BSDF and Cycles bakes its Diffuse Color: the
  base colour itself, to which Goral then applies the Principled layers as usual.
- ``shader``: a shader set-up Goral does not read (node groups, Mix Shaders blending
  textures, other BSDFs). Cycles bakes the Diffuse Color of the material as it is, and
  Goral bakes it as a Lambert surface of that colour.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core import lightmap, textures

# Texels for all the objects baked in one scene, spread by area; with 4 samples a
# texel (anti-aliasing of procedural detail), Cycles bakes them in a few seconds.
TEXEL_BUDGET = 1 << 21
SAMPLES = 4
SAMPLING = ("Linear", "EXTEND")


@dataclass
class Pending:
    """One exported object whose colours Cycles is to evaluate.

    mesh : a copy of the evaluated mesh, whose loops are the exported corners
    matrix : (4, 4) object to world
    materials : the user's material of each slot (None for an empty slot)
    colour : {slot: ("base", node name, input name) or ("shader", "", "")}
    emission : slots whose emission Cycles evaluates
    points : (c, 3) world position of each exported corner; face_starts (f + 1,)
    loop_of_corner : (c,) mesh loop of each exported corner
    face_slot : (f,) material slot of each exported face
    """

    mesh: bpy.types.Mesh
    matrix: np.ndarray
    materials: list
    colour: dict
    emission: set
    points: np.ndarray
    face_starts: np.ndarray
    loop_of_corner: np.ndarray
    face_slot: np.ndarray
    atlas: lightmap.Atlas | None = None


@dataclass
class Baked:
    """What Cycles gave for one Pending object.

    albedo : (h, w, 3) float32 linear, row 0 at the top, or None (no colour slots)
    uv : (c, 2) light-map coordinates of the exported corners
    emission : (f, 3) emitted radiance of each face (zero where Cycles did not bake it)
    """

    albedo: np.ndarray | None
    uv: np.ndarray
    emission: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def evaluate(pending: list[Pending]) -> list[Baked]:
    """Bakes every pending object's colours with Cycles, in a scene made for it and removed after."""
    if not pending:
        return []
    area = sum(_area(p.points, p.face_starts) for p in pending)
    density = np.sqrt(TEXEL_BUDGET / max(area, 1e-12))
    for item in pending:
        item.atlas = lightmap.pack(item.points, item.face_starts, density)
    made: list = []
    scene = bpy.data.scenes.new("goral_cycles_colours")
    made.append(scene)
    try:
        _set_up(scene)
        bake_objects = [_bake_object(scene, item, made) for item in pending]
        albedo = _bake(scene, bake_objects, pending, [bool(p.colour) for p in pending], "DIFFUSE", made)
        for item, obj in zip(pending, bake_objects):
            _swap_materials(obj, item, made, for_emission=True)
        emitted = _bake(scene, bake_objects, pending, [bool(p.emission) for p in pending], "EMIT", made)
    finally:
        _remove(made)
        discard(pending)
    return [Baked(a, p.atlas.uv, _face_emission(e, p)) for a, e, p in zip(albedo, emitted, pending)]


def _set_up(scene) -> None:
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = SAMPLES
    scene.render.bake.margin = lightmap.PAD
    scene.render.bake.margin_type = "EXTEND"


def _bake_object(scene, item: Pending, made: list):
    """A temporary object of the pending mesh with its light-map UVs, in ``scene``."""
    mesh = item.mesh
    uv_layer = mesh.uv_layers.new(name="goral_lightmap", do_init=False)
    loop_uv = np.zeros((len(mesh.loops), 2), np.float32)
    loop_uv[item.loop_of_corner] = item.atlas.uv
    uv_layer.uv.foreach_set("vector", loop_uv.ravel())
    render_uv = next((layer for layer in mesh.uv_layers if layer.active_render), None)
    mesh.uv_layers.active = uv_layer          # the bake target; the materials keep reading
    if render_uv is not None and render_uv != uv_layer:   # the render UV map, as in the render
        render_uv.active_render = True
    obj = bpy.data.objects.new("goral_cycles_colours", mesh)
    made.append(obj)
    obj.matrix_world = [list(row) for row in item.matrix]
    scene.collection.objects.link(obj)
    _swap_materials(obj, item, made, for_emission=False)
    return obj


def _swap_materials(obj, item: Pending, made: list, for_emission: bool) -> None:
    """Gives ``obj`` copies of the user's materials, each with an active Image Texture
    node (the bake target, set per pass); for the colour pass, ``base`` slots route
    their colour input into a Diffuse BSDF."""
    mesh = obj.data
    while len(mesh.materials) < len(item.materials):
        mesh.materials.append(None)
    for slot, material in enumerate(item.materials):
        copy = material.copy() if material is not None else bpy.data.materials.new("goral_empty_slot")
        made.append(copy)
        if bpy.app.version < (5, 0, 0) and not copy.use_nodes:    # Blender 4.x: a material may have no nodes
            copy.use_nodes = True
        kind = item.colour.get(slot)
        if not for_emission and kind is not None and kind[0] == "base":
            _route_into_diffuse(copy.node_tree, kind[1], kind[2])
        target = copy.node_tree.nodes.new("ShaderNodeTexImage")
        target.name = "goral_bake_target"
        copy.node_tree.nodes.active = target
        mesh.materials[slot] = copy
    for polygon_slot in obj.material_slots:
        polygon_slot.link = "DATA"


def _route_into_diffuse(tree, node_name: str, input_name: str) -> None:
    """The material's output becomes a Diffuse BSDF whose colour is what fed ``input_name``."""
    socket = tree.nodes[node_name].inputs[input_name]
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    if socket.is_linked:
        tree.links.new(socket.links[0].from_socket, diffuse.inputs["Color"])
    else:
        diffuse.inputs["Color"].default_value = socket.default_value
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    output.target = "ALL"
    tree.links.new(diffuse.outputs["BSDF"], output.inputs["Surface"])
    for node in tree.nodes:
        if node.bl_idname == "ShaderNodeOutputMaterial":
            node.is_active_output = node == output


def _bake(scene, objects, pending: list[Pending], wanted: list[bool], kind: str, made: list) -> list:
    """One Cycles bake of the wanted objects into new float images; their pixels, or None."""
    chosen = [(obj, index) for index, (obj, want) in enumerate(zip(objects, wanted)) if want]
    results: list = [None] * len(objects)
    if not chosen:
        return results
    images = []
    for obj, index in chosen:
        width, height = pending[index].atlas.size
        image = bpy.data.images.new(f"goral_{kind.lower()}", width, height, float_buffer=True, alpha=False)
        made.append(image)
        images.append((image, (width, height)))
        for material in obj.data.materials:
            material.node_tree.nodes["goral_bake_target"].image = image
    layer = scene.view_layers[0]
    for obj in scene.objects:
        obj.select_set(obj in [o for o, _ in chosen], view_layer=layer)
    selected = [obj for obj, _ in chosen]
    options = {"pass_filter": {"COLOR"}} if kind == "DIFFUSE" else {}
    with bpy.context.temp_override(scene=scene, view_layer=layer, active_object=selected[0],
                                   object=selected[0], selected_objects=selected,
                                   selected_editable_objects=selected):
        bpy.ops.object.bake(type=kind, target="IMAGE_TEXTURES", margin=lightmap.PAD,
                            margin_type="EXTEND", use_clear=True, **options)
    for (obj, index), (image, (width, height)) in zip(chosen, images):
        pixels = np.empty(width * height * 4, np.float32)
        image.pixels.foreach_get(pixels)
        results[index] = np.ascontiguousarray(pixels.reshape(height, width, 4)[::-1, :, :3])
    return results


def _face_emission(image: np.ndarray | None, item: Pending) -> np.ndarray:
    """(f, 3) per-face emission: the baked image's mean over the face's centre and the
    midpoints from the centre to each corner; zero for faces of other slots."""
    faces = len(item.face_starts) - 1
    emission = np.zeros((faces, 3))
    if image is None:
        return emission
    counts = np.diff(item.face_starts)
    face = np.repeat(np.arange(faces), counts)
    centre = np.add.reduceat(item.atlas.uv, item.face_starts[:-1], axis=0) / counts[:, None]
    halfway = 0.5 * (item.atlas.uv + centre[face])
    samples = np.add.reduceat(textures.lookup(image, halfway, SAMPLING), item.face_starts[:-1], axis=0)
    mean = (samples + textures.lookup(image, centre, SAMPLING)) / (counts + 1)[:, None]
    chosen = np.isin(item.face_slot, sorted(item.emission))
    emission[chosen] = np.maximum(mean[chosen], 0.0)
    return emission


def _area(points: np.ndarray, face_starts: np.ndarray) -> float:
    count = np.diff(face_starts)
    face = np.repeat(np.arange(len(count)), count)
    within = np.arange(len(points)) - face_starts[face]
    following = face_starts[face] + (within + 1) % count[face]
    vector = np.add.reduceat(np.cross(points, points[following]), face_starts[:-1], axis=0)
    return 0.5 * float(np.linalg.norm(vector, axis=1).sum())


def discard(pending: list[Pending]) -> None:
    """Removes the mesh copies of pending objects (after a bake, or when export fails)."""
    for item in pending:
        if item.mesh is not None and item.mesh.name in bpy.data.meshes:
            bpy.data.meshes.remove(item.mesh)
        item.mesh = None


def _remove(made: list) -> None:
    """Removes the temporary data blocks, objects before the meshes and materials they use."""
    collections = {bpy.types.Scene: bpy.data.scenes, bpy.types.Object: bpy.data.objects,
                   bpy.types.Material: bpy.data.materials, bpy.types.Image: bpy.data.images}
    for block in reversed(made):
        for kind, blocks in collections.items():
            if isinstance(block, kind):
                blocks.remove(block)
