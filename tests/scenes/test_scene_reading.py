"""What the bake reads of a .blend is what a render sees: render levels and visibility,
both sides of faces, and clear words for what Blender could not give."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: find the helpers
import blends  # noqa: E402

DRAFT = ("--quality", "draft", "--no-cache", "--workers", "0")


def baked(source: Path, tmp_path: Path, *extra) -> dict:
    done = blends.bake(source, *DRAFT, "--report", tmp_path / "r.json", "-o", tmp_path / "o.blend", *extra)
    assert done.returncode == 0, done.stderr
    return blends.report(tmp_path / "r.json")


def evaluated_area(name: str) -> float:
    """The area of an object as the viewport evaluates it now, m²."""
    obj = bpy.data.objects[name].evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = obj.to_mesh()
    areas = np.empty(len(mesh.polygons))
    mesh.polygons.foreach_get("area", areas)
    obj.to_mesh_clear()
    return float(areas.sum())


def cube(scene, name: str, size: float = 2.0, mat=None):
    bpy.ops.mesh.primitive_cube_add(size=size)
    obj = bpy.context.active_object
    obj.name = name
    obj.data.materials.append(mat or blends.material("Clay", base=(0.6, 0.5, 0.4)))
    return obj


@pytest.mark.parametrize("viewport, render", [(0, 3), (1, 2)])       # (1, 2): Blender's default
def test_the_bake_sees_the_render_levels_of_a_subdivision(tmp_path, viewport, render):
    scene = blends.empty_scene()
    pebble = cube(scene, "Pebble")
    subdivision = pebble.modifiers.new("Subdivision", "SUBSURF")
    subdivision.levels, subdivision.render_levels = render, render
    expected = evaluated_area("Pebble")                        # what the render level makes
    subdivision.levels = viewport
    assert abs(evaluated_area("Pebble") - expected) > 0.01 * expected      # the viewport shows another shape
    blends.world(scene, (1.0, 1.0, 1.0), 1.0)
    report = baked(blends.save(tmp_path / "pebble.blend"), tmp_path)
    assert report["objects"]["Pebble"]["area_m2"] == pytest.approx(expected, rel=1e-4)


def test_modifiers_shown_only_in_renders_are_baked_and_those_shown_only_in_the_viewport_are_not(tmp_path):
    scene = blends.empty_scene()
    slab = cube(scene, "Slab", size=1.0)
    only_render = slab.modifiers.new("Longer", "ARRAY")
    only_render.count, only_render.show_viewport = 3, False
    only_viewport = slab.modifiers.new("Wider", "ARRAY")
    only_viewport.count, only_viewport.relative_offset_displace = 5, (0.0, 1.0, 0.0)
    only_viewport.show_render = False
    blends.world(scene, (1.0, 1.0, 1.0), 1.0)
    report = baked(blends.save(tmp_path / "slab.blend"), tmp_path)
    assert report["objects"]["Slab"]["area_m2"] == pytest.approx(3 * 6.0, rel=1e-6)   # 3 cubes, not 15


def shadowing_scene(tmp_path: Path, hide) -> Path:
    """A floor under a lamp, a board between them that ``hide`` hides in the viewport."""
    scene = blends.empty_scene()
    blends.plane(scene, "Floor", size=2.0, mat=blends.material("Grey", base=(0.5, 0.5, 0.5)))
    board = blends.plane(scene, "Board", size=1.0, z=1.0, mat=blends.material("Grey"))
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy, lamp.data.shadow_soft_size, lamp.location = 100.0, 0.0, (0.0, 0.0, 2.0)
    scene.collection.objects.link(lamp)
    blends.world(scene)
    hide(scene, board)
    return blends.save(tmp_path / "board.blend")


def eye(scene, board):
    board.hide_set(True)


def monitor(scene, board):
    board.hide_viewport = True


def excluded(scene, board):
    """In a collection excluded from the view layer: Cycles renders it no more than the viewport."""
    shelf = bpy.data.collections.new("Shelf")
    scene.collection.children.link(shelf)
    scene.collection.objects.unlink(board)
    shelf.objects.link(board)
    bpy.context.view_layer.layer_collection.children["Shelf"].exclude = True


def disabled_in_renders(scene, board):
    board.hide_render = True


def shown(scene, board):
    pass


def floor_light(tmp_path: Path, hide) -> tuple[float, set]:
    """The floor's mean radiance with the board hidden by ``hide``, and the objects baked."""
    folder = tmp_path / hide.__name__
    folder.mkdir()
    report = baked(shadowing_scene(folder, hide), folder)
    return report["objects"]["Floor"]["mean_radiance"][0], set(report["objects"])


@pytest.mark.parametrize("hide", [eye, monitor])
def test_objects_hidden_only_in_the_viewport_are_baked_and_cast_their_shadows(tmp_path, hide):
    lit, _ = floor_light(tmp_path, disabled_in_renders)
    shaded, _ = floor_light(tmp_path, shown)
    hidden, names = floor_light(tmp_path, hide)
    assert shaded < 0.8 * lit                                   # the board's shadow is a real one
    assert "Board" in names and hidden == pytest.approx(shaded, rel=1e-9)


def test_objects_of_an_excluded_collection_are_left_out_as_cycles_leaves_them(tmp_path):
    lit, _ = floor_light(tmp_path, disabled_in_renders)
    light, names = floor_light(tmp_path, excluded)
    assert "Board" not in names and light == pytest.approx(lit, rel=1e-9)


def cube_room(tmp_path: Path, normals_in: bool) -> Path:
    """Blender's cube as a room, its lamp inside: normals out as the cube comes, or flipped in."""
    scene = blends.empty_scene()
    room = cube(scene, "Room", size=4.0, mat=blends.material("Wall", base=(0.6, 0.6, 0.6)))
    if normals_in:
        bpy.ops.object.mode_set(mode="EDIT")
        bpy.ops.mesh.select_all(action="SELECT")
        bpy.ops.mesh.flip_normals()
        bpy.ops.object.mode_set(mode="OBJECT")
    assert (room.data.polygons[0].normal.dot(room.data.polygons[0].center) < 0) == normals_in
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy, lamp.location = 200.0, (0.3, -0.2, 0.5)
    scene.collection.objects.link(lamp)
    blends.world(scene, (0.05, 0.05, 0.05), 1.0)
    return blends.save(tmp_path / f"room_{'in' if normals_in else 'out'}.blend")


def test_a_room_made_from_a_cube_with_its_normals_out_is_baked_as_cycles_shows_it_with_a_warning(tmp_path):
    """Its two-sided walls are lit on their backs: the written light is the backs', the
    same as the flipped room's fronts, and the artist is told."""
    colours = {}
    for normals_in in (True, False):
        source = cube_room(tmp_path, normals_in)
        done = blends.bake(source, *DRAFT, "--gather-rays", "1024", "--report", tmp_path / "r.json")
        assert done.returncode == 0, done.stderr
        warned = [line for line in done.stderr.splitlines() if line.startswith("goral: warning:")]
        assert len(warned) == (0 if normals_in else 1), warned
        assert normals_in or ("'Room' is lit on the backs" in warned[0] and "Normals > Flip" in warned[0])
        colours[normals_in] = (blends.report(tmp_path / "r.json")["objects"]["Room"]["mean_radiance"][0],
                               blends.corner_colours(source.with_name(f"{source.stem}_baked.blend"), "Room"))
    (inside_mean, inside), (outside_mean, outside) = colours[True], colours[False]
    assert inside_mean > 0.05 and outside_mean == pytest.approx(inside_mean, rel=0.02)
    # The same walls, corner by corner (the flipped mesh winds each face's corners backwards).
    # The room's corners come out 4-8 % brighter on the backs than on the fronts (the gather
    # at a concave corner: issue 18's work), the object means agree within 2 %.
    assert np.sort(outside.mean(axis=1)) == pytest.approx(np.sort(inside.mean(axis=1)), rel=0.1)


def faceless(tmp_path):
    scene = blends.empty_scene()
    mesh = bpy.data.meshes.new("Wire")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (1, 1, 0)], [(0, 1), (1, 2)], [])
    scene.collection.objects.link(bpy.data.objects.new("Wire", mesh))
    blends.world(scene, (1.0, 1.0, 1.0), 1.0)
    return blends.save(tmp_path / "wire.blend")


def zero_size_area_light(tmp_path):
    scene = blends.empty_scene()
    blends.plane(scene, "Floor", mat=blends.material("Grey"))
    data = bpy.data.lights.new("Panel", "AREA")
    data.energy, data.size = 100.0, 0.0
    panel = bpy.data.objects.new("Panel", data)
    panel.location = (0.0, 0.0, 2.0)
    scene.collection.objects.link(panel)
    return blends.save(tmp_path / "panel.blend")


def volume_world(tmp_path):
    scene = blends.empty_scene()
    blends.plane(scene, "Floor", mat=blends.material("Grey"))
    blends.world(scene)
    nodes = scene.world.node_tree
    output = nodes.nodes["World Output"]
    nodes.links.remove(output.inputs["Surface"].links[0])
    nodes.links.new(nodes.nodes.new("ShaderNodeEmission").outputs[0], output.inputs["Volume"])
    return blends.save(tmp_path / "fog.blend")


def python_driver(tmp_path, lamp: bool = False):
    """A black lamp face whose emission strength a Python expression drives (5, once it
    runs), over a floor; with ``lamp``, a point lamp lights the floor too."""
    scene = blends.empty_scene()
    blends.plane(scene, "Floor", mat=blends.material("Grey"))
    if lamp:
        point = bpy.data.objects.new("Point", bpy.data.lights.new("Point", "POINT"))
        point.data.energy, point.location = 100.0, (1.0, 0.0, 1.0)
        scene.collection.objects.link(point)
    glow = blends.material("Driven", base=(0.0, 0.0, 0.0), emission=(1.0, 1.0, 1.0))
    blends.plane(scene, "Lamp", z=2.0, size=0.5, mat=glow)
    curve = glow.node_tree.nodes["Principled BSDF"].inputs["Emission Strength"].driver_add("default_value")
    curve.driver.type, curve.driver.expression = "SCRIPTED", "abs(-3.0) + len('ab')"
    assert not curve.driver.is_simple_expression                 # needs Python, so trust
    return blends.save(tmp_path / "driven.blend")


def missing_library(tmp_path):
    scene = blends.empty_scene()
    blends.plane(scene, "Shared", mat=blends.material("Glow", emission=(1, 1, 1), strength=1.0))
    library = blends.save(tmp_path / "library.blend")
    scene = blends.empty_scene()
    blends.plane(scene, "Floor", z=-1.0, mat=blends.material("Grey"))
    blends.plane(scene, "Lamp", z=2.0, size=0.5, mat=blends.material("Glow", emission=(1, 1, 1), strength=3.0))
    with bpy.data.libraries.load(str(library), link=True) as (source, target):
        target.objects = ["Shared"]
    scene.collection.objects.link(bpy.data.objects["Shared"])
    linking = blends.save(tmp_path / "linking.blend")
    os.remove(library)
    return linking


def empty_as_camera(tmp_path):
    scene = blends.empty_scene()
    blends.plane(scene, "Glow", mat=blends.material("Glow", emission=(1, 1, 1), strength=1.0))
    target = bpy.data.objects.new("Target", None)
    scene.collection.objects.link(target)
    scene.camera = target
    return blends.save(tmp_path / "target.blend")


@pytest.mark.parametrize("build, extra, message", [
    (faceless, [], "goral: error: nothing to bake: 'Wire' has no faces, only loose edges or vertices"),
    (zero_size_area_light, [], "goral: error: nothing lights the scene: area light 'Panel' has a size of 0, so "
                               "its 100 W come from no surface and light nothing: give it a Size"),
    (volume_world, [], "goral: error: nothing lights the scene: world 'World' lights the scene through its "
                       "Volume output only"),
    (python_driver, [], "goral: error: nothing lights the scene: drivers Blender did not run, so their values are "
                        "the ones last saved: material 'Driven' (Emission Strength); a Python expression runs "
                        "only in a trusted file: bake with --enable-autoexec"),
    (missing_library, [], "goral: error: linked library 'library.blend' (//library.blend) is missing, which held "
                          "Shared: find it"),
    (empty_as_camera, ["--render", "view.png"], "goral: error: the scene camera 'Target' is an empty, not a camera: "
                                                "make a camera the scene camera"),
])
def test_what_blender_cannot_give_is_named_with_the_fix(tmp_path, build, extra, message):
    source = build(tmp_path)
    before = {p.name: blends.digest(p) for p in tmp_path.iterdir() if p.is_file()}
    done = blends.bake(source, *extra, *DRAFT, "--report", "report.json", cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert blends.last_line(done).startswith(message), done.stderr
    assert "Traceback" not in done.stderr
    assert {p.name: blends.digest(p) for p in tmp_path.iterdir() if p.is_file()} == before


def test_a_python_driver_runs_with_enable_autoexec_and_is_a_warning_when_something_else_lights(tmp_path):
    source = python_driver(tmp_path, lamp=True)
    trusted = baked(source, tmp_path, "--enable-autoexec")
    assert trusted["objects"]["Lamp"]["mean_radiance"] == pytest.approx([5.0] * 3, rel=1e-9)   # black: its emission
    done = blends.bake(source, *DRAFT, "--report", tmp_path / "r.json", "-o", tmp_path / "o.blend")
    assert done.returncode == 0, done.stderr
    assert max(blends.report(tmp_path / "r.json")["objects"]["Lamp"]["mean_radiance"]) < 5.0   # as last saved
    warned = [line for line in done.stderr.splitlines() if line.startswith("goral: warning: drivers")]
    assert len(warned) == 1 and "Blender did not run" in warned[0] and "'Driven'" in warned[0]


def test_instances_of_one_object_by_one_instancer_each_have_their_own_report_entry(tmp_path):
    """Geometry Nodes' points, or an instancer's vertices, instance one object many times:
    each instance keeps its own mean in the report."""
    scene = blends.empty_scene()
    board = blends.plane(scene, "Board", size=0.2, mat=blends.material("Grey"))
    points = blends.mesh_object(scene, "Field", [(x, 0.0, 0.0) for x in range(12)], [])
    board.parent, points.instance_type = points, "VERTS"
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy, lamp.location = 100.0, (0.0, 0.0, 1.0)
    scene.collection.objects.link(lamp)
    blends.world(scene)
    done = blends.bake(blends.save(tmp_path / "field.blend"), *DRAFT, "--report", tmp_path / "r.json")
    assert done.returncode == 0, done.stderr
    keys = [key for key in blends.report(tmp_path / "r.json")["objects"] if key.startswith("Field/Board")]
    assert len(keys) == 12
    means = [blends.report(tmp_path / "r.json")["objects"][key]["mean_radiance"][0] for key in keys]
    assert max(means) > 10 * min(means)                       # near the lamp and far from it, each its own
    warned = [line for line in done.stderr.splitlines() if "instanced objects" in line]
    assert len(warned) == 1 and "and 7 more" in warned[0] and len(warned[0]) < 600   # five named, the rest counted


def test_geometry_nodes_instances_each_have_their_own_report_entry(tmp_path):
    """Instances of geometry (not of an object) by Geometry Nodes all come as the
    instancer's own name: each still gets an entry."""
    scene = blends.empty_scene()
    field = blends.plane(scene, "Field", size=0.1, mat=blends.material("Grey"))
    tree = bpy.data.node_groups.new("Scatter", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    grid, box = tree.nodes.new("GeometryNodeMeshGrid"), tree.nodes.new("GeometryNodeMeshCube")
    grid.inputs["Vertices X"].default_value, grid.inputs["Vertices Y"].default_value = 5, 1
    grid.inputs["Size X"].default_value = 8.0
    box.inputs["Size"].default_value = (0.2, 0.2, 0.2)
    scatter, output = tree.nodes.new("GeometryNodeInstanceOnPoints"), tree.nodes.new("NodeGroupOutput")
    tree.links.new(grid.outputs["Mesh"], scatter.inputs["Points"])
    tree.links.new(box.outputs["Mesh"], scatter.inputs["Instance"])
    tree.links.new(scatter.outputs["Instances"], output.inputs[0])
    field.modifiers.new("Scatter", "NODES").node_group = tree
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy, lamp.location = 100.0, (-4.0, 0.0, 1.0)
    scene.collection.objects.link(lamp)
    blends.world(scene)
    report = baked(blends.save(tmp_path / "scatter.blend"), tmp_path)
    keys = sorted(report["objects"])
    assert len(keys) == 5 and len(set(keys)) == 5, keys
    means = [report["objects"][key]["mean_radiance"][0] for key in keys]
    assert max(means) > 5 * min(means)                        # 1/r² along the row: each its own light
