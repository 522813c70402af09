"""Baked radiance back onto the user's meshes as FLOAT_COLOR corner attributes."""

from __future__ import annotations

import bpy
import numpy as np
from mathutils.kdtree import KDTree

from ..core.errors import name_list
from .export import ExportedObject

RADIANCE = "Goral"
IRRADIANCE = "Goral Irradiance"


def backlit_warnings(objects: list[ExportedObject], backlit) -> list[str]:
    """What the artist should know of objects baked by the backs of their faces."""
    if len(backlit) == 0:
        return []
    one = len(backlit) == 1
    names = name_list(repr(objects[index].key) for index in backlit)
    return [f"{names} {'is' if one else 'are'} lit on the backs of {'its' if one else 'their'} faces (the "
            "normals point away from the light, as in a room made from a cube): the backs' light is written, "
            "as Cycles shows it; to bake the fronts, flip the normals toward the light (Edit Mode > Mesh > "
            "Normals > Flip)"]


def write_back(objects: list[ExportedObject], radiance: np.ndarray, irradiance: np.ndarray,
               warnings: list[str]) -> int:
    """Write ``Goral`` and ``Goral Irradiance`` on every baked object; returns how many.

    Parameters
    ----------
    radiance, irradiance : (c, 3) float64, per exported corner (front side)
    """
    baked = [o for o in objects if o.original is not None and o.original.type == "MESH"]
    skipped = sorted({o.key for o in objects if o.original is None})
    if skipped:
        warnings.append("instanced objects share their source's mesh, so their lighting is not "
                        f"written (their report means are): {name_list(skipped)}; to bake each its own, "
                        "make them real (Object > Apply > Make Instances Real) or bake copies "
                        "(python -m goral bake --bake-copies)")
    _make_single_user(baked, warnings)
    for exported in baked:
        mesh = exported.original.data
        for name, values in ((RADIANCE, radiance), (IRRADIANCE, irradiance)):
            per_loop = _original_loops(exported, mesh, values[exported.corners.start:exported.corners.stop])
            _store(mesh, name, per_loop)
        _show(mesh)
        mesh.update()
    return len(baked)


def _original_loops(exported: ExportedObject, mesh, values: np.ndarray) -> np.ndarray:
    """Values per loop of the original mesh, (loops, 3).

    Where modifiers kept the topology, exported corners map to loops one to one.
    Otherwise each original corner takes the mean of the evaluated corners at the
    evaluated vertex nearest to its own (Python has no original-index data).
    """
    per_evaluated_loop = np.zeros((len(exported.loop_of_corner), 3))
    per_evaluated_loop[exported.loop_of_corner] = values
    if len(mesh.loops) == len(per_evaluated_loop) and len(mesh.polygons) == exported.evaluated_polygons:
        return per_evaluated_loop
    count = len(exported.evaluated_positions)
    per_vertex = np.zeros((count, 3))
    np.add.at(per_vertex, exported.evaluated_corner_vertex, values)
    uses = np.bincount(exported.evaluated_corner_vertex, minlength=count)
    per_vertex /= np.maximum(uses, 1)[:, None]
    tree = KDTree(count)
    for index, position in enumerate(exported.evaluated_positions):
        tree.insert(position, index)
    tree.balance()
    positions = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", positions)
    nearest = np.array([tree.find(p)[1] for p in positions.reshape(-1, 3)], np.int64)
    loop_vertex = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", loop_vertex)
    return per_vertex[nearest[loop_vertex]]


def _store(mesh, name: str, values: np.ndarray) -> None:
    attributes = mesh.color_attributes
    existing = attributes.get(name)
    if existing is not None and (existing.domain != "CORNER" or existing.data_type != "FLOAT_COLOR"):
        attributes.remove(existing)
        existing = None
    attribute = existing or attributes.new(name, "FLOAT_COLOR", "CORNER")
    rgba = np.ones((len(values), 4), np.float32)
    rgba[:, :3] = values
    attribute.data.foreach_set("color", rgba.ravel())


def _make_single_user(baked: list[ExportedObject], warnings: list[str]) -> None:
    """Objects sharing a mesh are lit differently: give each its own copy of the mesh."""
    by_mesh: dict[str, list[ExportedObject]] = {}
    for exported in baked:
        by_mesh.setdefault(exported.original.data.name, []).append(exported)
    copied = []
    for sharing in by_mesh.values():
        for exported in sharing[1:]:
            exported.original.data = exported.original.data.copy()
            copied.append(exported.original.name)
    if copied:
        warnings.append("objects shared a mesh but are lit differently; each now has its own copy: "
                        + name_list(copied))


PREVIEW = "Goral Preview"


def show_preview(objects: list[ExportedObject], radiance: np.ndarray, saved: dict) -> None:
    """The live preview: ``radiance`` (c, 3) into a ``Goral Preview`` attribute made active
    on every baked mesh that one object alone uses (a shared mesh would need copying, which
    a preview must not do). ``saved`` collects, on first write, what ``end_preview`` restores."""
    users: dict[str, int] = {}
    for exported in objects:
        if exported.original is not None and exported.original.type == "MESH":
            users[exported.original.data.name] = users.get(exported.original.data.name, 0) + 1
    for exported in objects:
        if exported.original is None or exported.original.type != "MESH":
            continue
        mesh = exported.original.data
        if users[mesh.name] > 1 or mesh.users > 1 or mesh.library is not None or mesh.is_editmode:
            continue                # in Edit Mode (the artist went back to it) the edit-mesh would overwrite it
        attributes = mesh.color_attributes
        if mesh.name not in saved:
            active = attributes.active_color
            saved[mesh.name] = (active.name if active is not None else None, attributes.render_color_index)
        _store(mesh, PREVIEW, _original_loops(exported, mesh, radiance[exported.corners.start:exported.corners.stop]))
        attributes.active_color = attributes[PREVIEW]
        mesh.update()


def end_preview(saved: dict) -> None:
    """Removes the preview attributes and gives each mesh back its own active colour attribute."""
    for name, (active, render_index) in saved.items():
        mesh = bpy.data.meshes.get(name)
        if mesh is None:
            continue
        attributes = mesh.color_attributes
        preview = attributes.get(PREVIEW)
        if preview is not None:
            attributes.remove(preview)
        if active is not None and active in attributes:
            attributes.active_color = attributes[active]
        elif active is None:
            attributes.active_color_name = ""      # Blender 5.3 keeps a removed attribute's name
        if 0 <= render_index < len(attributes):
            attributes.render_color_index = render_index
        mesh.update()
    saved.clear()


COPIES = "Goral Baked"


def write_copies(objects: list[ExportedObject], patches, node_radiance: np.ndarray,
                 node_irradiance: np.ndarray, shown: np.ndarray | None = None) -> int:
    """``--bake-copies``: the baked geometry at full detail in a ``Goral Baked`` collection.

    One object per baked object or instance, one face per patch on the side shown
    (``shown`` (p,) bool; the fronts by default) and one vertex per
    patch corner (shared within a surface), coloured by node; the originals and their
    instancers are hidden from render so the copies replace them.
    """
    scene = bpy.context.scene
    collection = bpy.data.collections.get(COPIES) or bpy.data.collections.new(COPIES)
    if collection.name not in scene.collection.children:
        scene.collection.children.link(collection)
    owner = patches_owner(patches, objects)
    for index, exported in enumerate(objects):
        mine = np.flatnonzero((patches.side > 0 if shown is None else shown) & (owner == index))
        if len(mine) == 0:
            continue
        mesh = _patch_mesh(f"{exported.key} (Goral)", patches, mine, node_radiance, node_irradiance)
        for material in exported.materials:
            mesh.materials.append(material)
        if exported.materials:
            slots = exported.material_index[patches.face[mine] - exported.faces.start]
            mesh.polygons.foreach_set("material_index", slots.astype(np.int32))
        copy = bpy.data.objects.new(mesh.name, mesh)
        collection.objects.link(copy)
        if exported.source is not None:
            exported.source.hide_render = True
    return len(objects)


def patches_owner(patches, objects: list[ExportedObject]) -> np.ndarray:
    """Index into ``objects`` of the object each patch's face belongs to, (p,)."""
    starts = np.array([o.faces.start for o in objects])
    return np.searchsorted(starts, patches.face, side="right") - 1


def _patch_mesh(name: str, patches, chosen: np.ndarray, node_radiance, node_irradiance):
    nodes = patches.nodes[chosen]
    sizes = np.where(patches.is_triangle[chosen], 3, 4)
    corner_nodes = np.concatenate([row[:size] for row, size in zip(nodes, sizes)])
    used, local = np.unique(corner_nodes, return_inverse=True)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(used))
    mesh.vertices.foreach_set("co", patches.node_positions[used].astype(np.float32).ravel())
    mesh.loops.add(len(local))
    mesh.loops.foreach_set("vertex_index", local.astype(np.int32))
    mesh.polygons.add(len(chosen))
    mesh.polygons.foreach_set("loop_start", (np.cumsum(sizes) - sizes).astype(np.int32))
    mesh.polygons.foreach_set("loop_total", sizes.astype(np.int32))
    mesh.update(calc_edges=True)
    mesh.validate()
    layer = mesh.uv_layers.new(name="UVMap")     # textures keep working on the copies
    uv = np.concatenate([row[:size] for row, size in zip(patches.uv[chosen], sizes)])
    layer.uv.foreach_set("vector", uv.astype(np.float32).ravel())
    for attribute, values in ((RADIANCE, node_radiance), (IRRADIANCE, node_irradiance)):
        _store(mesh, attribute, values[corner_nodes])
    _show(mesh)
    return mesh


def _show(mesh) -> None:
    """Make the baked radiance the colour attribute the viewport and renders use."""
    attributes = mesh.color_attributes
    attributes.active_color = attributes[RADIANCE]
    attributes.render_color_index = attributes.find(RADIANCE)
