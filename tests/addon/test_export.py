"""Export of Blender meshes to scene arrays: which faces share their corners' light."""

import sys
from pathlib import Path

import bpy
import numpy as np

from goral.addon.export import export_scene

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scenes"))
import blends  # noqa: E402


def grid(scene, name, cuts=4, fold=False):
    """A flat-shaded grid of cuts × cuts faces; with fold, its last column bent up 90°."""
    vertices = []
    for j in range(cuts + 1):
        for i in range(cuts + 1):
            x = float(i)
            vertices.append((min(x, cuts - 1), j, max(0.0, x - (cuts - 1))) if fold else (x, j, 0.0))
    row = cuts + 1
    faces = [(b * row + a, b * row + a + 1, (b + 1) * row + a + 1, (b + 1) * row + a)
             for b in range(cuts) for a in range(cuts)]
    return blends.mesh_object(scene, name, vertices, faces, blends.material("Grey"))


def surfaces(scene):
    exported = export_scene(scene, bpy.context.evaluated_depsgraph_get())
    return exported.scene.surface


def test_flat_faces_in_one_plane_are_one_surface():
    scene = blends.empty_scene()
    grid(scene, "Floor")
    assert len(np.unique(surfaces(scene))) == 1


def test_a_fold_or_a_sharp_edge_splits_flat_faces():
    scene = blends.empty_scene()
    grid(scene, "Folded", fold=True)
    assert len(np.unique(surfaces(scene))) == 2                  # the flat part and the bent column
    scene = blends.empty_scene()
    obj = grid(scene, "Marked")
    mesh = obj.data
    sharp = mesh.attributes.new("sharp_edge", "BOOLEAN", "EDGE")
    middle = [e.index for e in mesh.edges
              if all(abs(mesh.vertices[v].co.x - 2.0) < 1e-9 for v in e.vertices)]
    for index in middle:
        sharp.data[index].value = True
    assert len(np.unique(surfaces(scene))) == 2                  # split along the marked line


def test_backface_culling_makes_faces_one_sided_except_emissive_ones_whose_back_cycles_lights():
    """Cycles ignores Backface Culling (a viewport setting): an emissive face's back emits
    and reflects there, so its back stays a surface; a culled face that does not emit has
    none (a closed room's outside)."""
    scene = blends.empty_scene()
    floor = blends.material("Floor")
    window = blends.material("Window", emission=(1.0, 1.0, 1.0), strength=4.0)
    for material in (floor, window):
        material.use_backface_culling = True
    blends.mesh_object(scene, "Floor", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [(0, 1, 2, 3)], floor)
    blends.mesh_object(scene, "Window", [(-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)], [(0, 1, 2, 3)], window)
    exported = export_scene(scene, bpy.context.evaluated_depsgraph_get()).scene
    emits = exported.emission.max(axis=1) > 0
    assert emits.sum() == 1
    assert exported.two_sided[emits].all() and not exported.two_sided[~emits].any()
