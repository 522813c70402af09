"""Goral's baked corners against Cycles' own vertex bake, on a room made as artists make one.

What artists use instead of Goral for colour attributes is Cycles' bake to them
(``bpy.ops.object.bake(type='DIFFUSE', pass_filter={'DIRECT', 'INDIRECT'},
target='VERTEX_COLORS')``): light per corner without the surface's colour, E/π, the
units of ``Goral Irradiance``. The room is issue 18's bake-against-bake room, coarser
(bench/bake_room.py makes the 33k-corner one): closed, Lambert, an Area light 2 cm under
the ceiling, a soft point lamp, a textured rug 1 mm over the floor face and two boxes
sunk 1 mm into the rug, every mesh cut to edges of 0.3 m or less (4,648 corners).
Measured with bpy 5.3.1 at medium against a 512-sample bake: objects −1.3 … +0.7 %;
Goral's corners 1.88 % from it, Cycles' own 64-sample bake 4.77 %. Without the cut along
faces that pass through others (core/contacts.py SUNK_SHARE 0) the boxes are +10 and +14 %.
"""

from __future__ import annotations

import bpy  # first: Blender's own modules (bmesh) come with it
import bmesh
import numpy as np
import pytest

from . import blends
from . import cycles_reference as cr

EDGE = 0.3          # metres: ~5k corners, a few seconds a bake for either renderer


def _lambert(name, colour):
    material = blends.material(name, colour, specular=0.0)
    material.node_tree.nodes["Principled BSDF"].inputs["Roughness"].default_value = 1.0
    return material


def _quad(scene, name, corners, material, uv=None):
    obj = blends.mesh_object(scene, name, corners, [(0, 1, 2, 3)], material)
    if uv is not None:
        layer = obj.data.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", np.asarray(uv, np.float32).ravel())
    return obj


def _box(scene, name, size, centre, material):
    mesh = bmesh.new()
    bmesh.ops.create_cube(mesh, size=1.0)
    bmesh.ops.scale(mesh, vec=size, verts=mesh.verts)
    bmesh.ops.translate(mesh, vec=centre, verts=mesh.verts)
    data = bpy.data.meshes.new(name)
    mesh.to_mesh(data)
    mesh.free()
    data.materials.append(material)
    obj = bpy.data.objects.new(name, data)
    scene.collection.objects.link(obj)
    return obj


def _cut(scene, edge):
    """Every mesh cut so no edge is longer than ``edge``: its corners carry the light."""
    for obj in [o for o in scene.objects if o.type == "MESH"]:
        mesh = bmesh.new()
        mesh.from_mesh(obj.data)
        cuts = int(np.ceil(max(e.calc_length() for e in mesh.edges) / edge)) - 1
        if cuts > 0:
            bmesh.ops.subdivide_edges(mesh, edges=mesh.edges[:], cuts=cuts, use_grid_fill=True)
        mesh.to_mesh(obj.data)
        mesh.free()


def room(path):
    scene = blends.empty_scene()
    w, d, h = 2.0, 1.5, 2.5
    c = [(-w, -d, 0), (w, -d, 0), (w, d, 0), (-w, d, 0), (-w, -d, h), (w, -d, h), (w, d, h), (-w, d, h)]
    grey, floor = _lambert("Grey", (0.7, 0.7, 0.7)), _lambert("Floor", (0.5, 0.45, 0.4))
    for name, face, material in (("Floor", (0, 1, 2, 3), floor), ("Ceiling", (4, 7, 6, 5), grey),
                                 ("Front Wall", (0, 4, 5, 1), grey), ("Right Wall", (1, 5, 6, 2), grey),
                                 ("Back Wall", (2, 6, 7, 3), grey),
                                 ("Red Wall", (3, 7, 4, 0), _lambert("Red", (0.7, 0.2, 0.15)))):
        _quad(scene, name, [c[i] for i in face], material)
    rug = _lambert("Rug", (0.8, 0.8, 0.8))
    image = bpy.data.images.new("Rug Tiles", 64, 64)
    cells = (np.arange(64) // 8)
    odd = ((cells[:, None] + cells[None, :]) % 2 == 1)[..., None]
    image.pixels.foreach_set(np.where(odd, [0.8, 0.75, 0.6, 1.0], [0.3, 0.25, 0.2, 1.0]).astype(np.float32).ravel())
    image.pack()
    texture = rug.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    rug.node_tree.links.new(texture.outputs["Color"], rug.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    _quad(scene, "Rug", [(-1.5, -1.0, 0.001), (1.5, -1.0, 0.001), (1.5, 1.0, 0.001), (-1.5, 1.0, 0.001)], rug,
          uv=[(0, 0), (1.5, 0), (1.5, 1), (0, 1)])
    blue = _lambert("Blue", (0.2, 0.4, 0.7))
    _box(scene, "Big Box", (0.6, 0.5, 0.45), (0.8, 0.2, 0.225), blue)           # bottoms at z = 0:
    _box(scene, "Small Box", (0.3, 0.3, 0.3), (-0.55, -0.3, 0.15), blue)        # 1 mm into the rug
    area = bpy.data.objects.new("Area", bpy.data.lights.new("Area", "AREA"))
    area.data.energy, area.data.size = 150.0, 0.6
    area.location = (0.3, 0.2, h - 0.02)                                        # facing down
    point = bpy.data.objects.new("Point", bpy.data.lights.new("Point", "POINT"))
    point.data.energy, point.data.shadow_soft_size = 200.0, 0.1
    point.location = (-1.0, 0.6, 1.8)
    for light in (area, point):
        scene.collection.objects.link(light)
    blends.world(scene)
    blends.aim(blends.camera(scene, location=(0.0, -1.4, 1.2)), (0.0, 1.0, 1.0))
    _cut(scene, EDGE)
    return blends.save(path)


def cycles_bake(path, samples, seed):
    """Cycles' DIFFUSE bake of DIRECT + INDIRECT to every mesh's corners, {name: (c, 3)}."""
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    return cr.vertex_bake(bpy.context.scene, samples, seed, {"DIRECT", "INDIRECT"})


def relative_l1(ours, theirs):
    x, r = np.concatenate(list(ours)), np.concatenate(list(theirs))
    return float(np.abs(x - r).sum() / r.sum())


def test_goral_s_corners_match_cycles_vertex_bake_closer_than_its_own_64_samples(tmp_path):
    source = room(tmp_path / "room.blend")
    reference = cycles_bake(source, 512, 1)
    rival = cycles_bake(source, 64, 2)
    baked = tmp_path / "baked.blend"
    done = blends.bake(source, "-o", baked, "--quality", "medium", "--no-cache", "--quiet")
    assert done.returncode == 0, done.stderr
    bpy.ops.wm.open_mainfile(filepath=str(baked), load_ui=False)
    ours = {name: cr.corner_colours(bpy.data.objects[name], "Goral Irradiance") for name in reference}
    corners = sum(len(v) for v in reference.values())
    means = {name: ours[name].sum() / reference[name].sum() - 1 for name in reference}
    goral = relative_l1(ours.values(), reference.values())
    cycles = relative_l1((rival[n] for n in reference), reference.values())
    print(f"\n{corners} corners: Goral {100 * goral:.2f} %, Cycles 64 spp {100 * cycles:.2f} % from Cycles 512 spp; "
          + ", ".join(f"{name} {100 * value:+.2f} %" for name, value in sorted(means.items())))
    assert corners > 4000
    for name, value in means.items():        # every object's mean within 2 % (issue 18)
        assert abs(value) < 0.02, (name, means)
    # Closer to the reference than Cycles at 64 samples by half: worth over 256 samples.
    assert goral < 0.5 * cycles, (goral, cycles)
