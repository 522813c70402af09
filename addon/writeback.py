"""Baked radiance back onto the user's meshes as FLOAT_COLOR corner attributes."""

from __future__ import annotations

import bpy
import numpy as np
from mathutils.kdtree import KDTree

from .export import ExportedObject

RADIANCE = "Goral"
IRRADIANCE = "Goral Irradiance"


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
                        f"written (their report means are): {', '.join(skipped)}")
    _make_single_user(baked, warnings)
    for exported in baked:
        mesh = exported.original.data
        for name, values in ((RADIANCE, radiance), (IRRADIANCE, irradiance)):
            per_loop = _original_loops(exported, mesh, values[exported.corners.start:exported.corners.stop])
            _store(mesh, name, per_loop)
        attributes = mesh.color_attributes
        attributes.active_color = attributes[RADIANCE]
        attributes.render_color_index = attributes.find(RADIANCE)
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
                        + ", ".join(sorted(copied)))
