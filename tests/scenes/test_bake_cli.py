"""`python -m goral bake` end to end on real .blend files: outputs, physics, errors."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import bpy
import numpy as np
import OpenImageIO as oiio
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: find the helpers
import blends  # noqa: E402


@pytest.fixture()
def furnace(tmp_path) -> Path:
    copy = tmp_path / "furnace_box.blend"
    shutil.copy(blends.SAMPLES / "furnace_box.blend", copy)
    return copy


@pytest.mark.parametrize("name, flags", [
    ("cornell_box", ["--quality", "draft"]),
    ("furnace_box", ["--patch-size", "0.25"]),
    ("still_life", ["--quality", "draft", "--form-factors", "hemisphere"]),
])
def test_every_sample_scene_bakes_end_to_end(tmp_path, name, flags):
    source = tmp_path / f"{name}.blend"
    shutil.copy(blends.SAMPLES / f"{name}.blend", source)
    before = blends.digest(source)
    done = blends.bake(source, *flags, "--render", tmp_path / "view.exr", "--render", tmp_path / "view.png",
                       "--resolution", "40x30", "--report", tmp_path / "report.json",
                       "--cache", tmp_path / "cache")
    assert done.returncode == 0, done.stderr
    assert blends.digest(source) == before                     # the input is never changed
    baked = tmp_path / f"{name}_baked.blend"
    assert baked.is_file() and (tmp_path / "view.exr").is_file() and (tmp_path / "view.png").is_file()
    report = blends.report(tmp_path / "report.json")
    assert set(report) >= {"goral_version", "blender_version", "patches", "rays", "stages", "solver",
                           "form_factor_cache", "objects"}
    assert tuple(report["stages"]) == STAGES
    assert report["form_factor_cache"] == "miss" and report["rays"] > 0
    for values in report["objects"].values():
        assert values["area_m2"] > 0 and np.all(np.isfinite(values["mean_radiance"]))
    assert not list(tmp_path.glob(".*"))                      # no temporary files left behind


STAGES = ("start", "open", "export", "farm_start", "patches", "form_factors", "solve", "gather", "refine",
          "render", "farm_stop", "writeback", "save")


@pytest.mark.parametrize("farm", [["--workers", "0"], ["--workers", "1"]])
def test_the_report_s_stages_are_spans_of_the_command_that_never_overlap(tmp_path, farm):
    """Every stage of a bake is named (the start of Python and bpy, the .blend read and
    written, a farm's start and stop, each refinement pass) and none counts another's
    time: together they are no more than the command's wall time."""
    source = tmp_path / "cornell_box.blend"
    shutil.copy(blends.SAMPLES / "cornell_box.blend", source)
    clock = time.time()
    done = blends.bake(source, "--quality", "medium", "--refine", "1", "--render", tmp_path / "v.png",
                       "--resolution", "32x24", "--report", tmp_path / "r.json", "--no-cache", *farm)
    wall = time.time() - clock
    assert done.returncode == 0, done.stderr
    report = blends.report(tmp_path / "r.json")
    stages = report["stages"]
    assert tuple(stages) == STAGES and min(stages.values()) >= 0.0
    assert sum(stages.values()) <= wall, (stages, wall)
    for stage in ("start", "open", "export", "patches", "form_factors", "solve", "gather", "render", "save"):
        assert stages[stage] > 0.0, stage
    assert (stages["farm_start"] > 0.0 and stages["farm_stop"] > 0.0) == (farm[-1] == "1"), stages
    passes = report["passes"]
    assert len(passes) == 1 + (report["elements"]["final"] > report["elements"]["initial"])
    for stage in ("form_factors", "solve", "gather"):         # the stages are the passes' sums
        assert sum(one[stage] for one in passes) == pytest.approx(stages[stage], rel=1e-6)
    assert "time: start " in done.stderr


def test_furnace_matches_the_closed_form(tmp_path, furnace):
    done = blends.bake(furnace, "--patch-size", "0.25", "--report", tmp_path / "r.json", "--no-cache")
    assert done.returncode == 0, done.stderr
    expected = 0.5 ** -1 * 1.0                                 # L = L_e / (1 − ρ) = 2
    mean = blends.report(tmp_path / "r.json")["objects"]["Furnace"]["mean_radiance"]
    assert mean == pytest.approx([expected] * 3, rel=1e-2)
    colours = blends.corner_colours(tmp_path / "furnace_box_baked.blend", "Furnace")
    assert np.allclose(colours, expected, rtol=1e-2)
    lighting = blends.corner_colours(tmp_path / "furnace_box_baked.blend", "Furnace", "Goral Irradiance")
    assert np.allclose(lighting * 0.5 + 1.0, expected, rtol=1e-2)  # ρ·H/π + L_e


def test_a_bake_leaves_its_outputs_whole_and_no_blender_session_folder(tmp_path, furnace):
    """``python -m goral`` ends without Blender's teardown (cli.leave): what the teardown
    would have done that matters, it does itself."""
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    done = subprocess.run([sys.executable, "-m", "goral", "bake", str(furnace), "--patch-size", "0.25",
                           "--no-cache", "--render", str(tmp_path / "v.png"), "--resolution", "16x16",
                           "--report", str(tmp_path / "r.json")],
                          capture_output=True, text=True, env={**os.environ, "TMPDIR": str(scratch)})
    assert done.returncode == 0, done.stderr
    assert done.stderr.splitlines()[-1].startswith("time: ")          # the last line reached the pipe
    assert list(scratch.iterdir()) == []                               # Blender's blender_* folder too
    assert blends.report(tmp_path / "r.json")["objects"]["Furnace"]["mean_radiance"]
    assert oiio.ImageBuf(str(tmp_path / "v.png")).spec().width == 16
    assert np.allclose(blends.corner_colours(tmp_path / "furnace_box_baked.blend", "Furnace"), 2.0, rtol=1e-2)


def test_a_lone_emissive_plane_reports_its_strength(tmp_path):
    scene = blends.empty_scene()
    blends.plane(scene, "Glow", mat=blends.material("Glow", emission=(0.5, 1.0, 0.25), strength=3.0))
    blends.world(scene)
    source = blends.save(tmp_path / "glow.blend")
    done = blends.bake(source, "--report", tmp_path / "r.json", "--no-cache")
    assert done.returncode == 0, done.stderr
    assert blends.report(tmp_path / "r.json")["objects"]["Glow"]["mean_radiance"] == \
        pytest.approx([1.5, 3.0, 0.75], rel=1e-9)


def test_the_plan_is_printed_before_the_bake_starts(tmp_path, furnace):
    done = blends.bake(furnace, "--patch-size", "0.34", "--no-cache", "-o", tmp_path / "out.blend")
    assert done.returncode == 0, done.stderr
    lines = done.stderr.splitlines()
    plan = next(i for i, line in enumerate(lines) if "method sparse (auto)" in line)
    first_job = next(i for i, line in enumerate(lines) if line.startswith("form factors:"))
    assert plan < first_job and "MiB of the" in lines[plan] and "memory budget" in lines[plan]


def test_changing_only_colours_reuses_the_form_factors(tmp_path, furnace):
    cache = tmp_path / "cache"
    first = blends.bake(furnace, "--patch-size", "0.34", "--report", tmp_path / "a.json", "--cache", cache)
    assert first.returncode == 0, first.stderr
    bpy.ops.wm.open_mainfile(filepath=str(furnace), load_ui=False)
    node = bpy.data.materials["Furnace Grey"].node_tree.nodes["Principled BSDF"]
    node.inputs["Base Color"].default_value = (0.7, 0.6, 0.5, 1.0)
    node.inputs["Emission Strength"].default_value = 2.0
    recoloured = blends.save(tmp_path / "recoloured.blend")
    second = blends.bake(recoloured, "--patch-size", "0.34", "--report", tmp_path / "b.json", "--cache", cache)
    assert second.returncode == 0, second.stderr
    a, b = blends.report(tmp_path / "a.json"), blends.report(tmp_path / "b.json")
    assert a["form_factor_cache"] == "miss" and b["form_factor_cache"] == "hit"
    assert a["gather_cache"] == "miss" and b["gather_cache"] == "hit"
    # A hit's form-factor stage is its load and check, measured: shorter than computing them.
    assert 0.0 < b["stages"]["form_factors"] < a["stages"]["form_factors"] and b["rays"] < a["rays"]
    expected = 2.0 / (1 - np.array([0.7, 0.6, 0.5]))         # the furnace again, recoloured
    assert b["objects"]["Furnace"]["mean_radiance"] == pytest.approx(expected, rel=1e-2)


def test_a_corrupt_cache_file_is_named_and_recomputed(tmp_path, furnace):
    cache = tmp_path / "cache"
    assert blends.bake(furnace, "--patch-size", "0.5", "--cache", cache).returncode == 0
    entries = sorted(cache.glob("*.goralff"))
    assert len(entries) == 2                                  # F and the final gather's rows
    for entry in entries:
        entry.write_bytes(entry.read_bytes()[:-100])
    done = blends.bake(furnace, "--patch-size", "0.5", "--cache", cache, "--report", tmp_path / "r.json")
    assert done.returncode == 0, done.stderr
    warnings = [line for line in done.stderr.splitlines() if line.startswith("goral: warning:")]
    assert len(warnings) == 2 and all(any(e.name in w for w in warnings) for e in entries)
    report = blends.report(tmp_path / "r.json")
    assert report["form_factor_cache"] == report["gather_cache"] == "miss"   # recomputed


def unlit(tmp_path):
    scene = blends.empty_scene()
    blends.plane(scene, "Floor", mat=blends.material("Grey"))
    blends.world(scene)
    return blends.save(tmp_path / "unlit.blend")


def no_mesh(tmp_path):
    blends.empty_scene()
    return blends.save(tmp_path / "empty.blend")


def nan_vertices(tmp_path):
    scene = blends.empty_scene()
    obj = blends.plane(scene, "Broken", mat=blends.material("Glow", emission=(1, 1, 1), strength=1.0))
    obj.data.vertices[2].co = (float("nan"), 0.0, 0.0)
    return blends.save(tmp_path / "nan.blend")


def zero_area(tmp_path):
    scene = blends.empty_scene()
    blends.mesh_object(scene, "Sliver", [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [(0, 1, 2)],
                       blends.material("Glow", emission=(1, 1, 1), strength=1.0))
    return blends.save(tmp_path / "sliver.blend")


def no_camera(tmp_path):
    scene = blends.empty_scene()
    blends.plane(scene, "Glow", mat=blends.material("Glow", emission=(1, 1, 1), strength=1.0))
    return blends.save(tmp_path / "nocamera.blend")


def linked_mesh(tmp_path):
    scene = blends.empty_scene()
    blends.plane(scene, "Shared", mat=blends.material("Glow", emission=(1, 1, 1), strength=1.0))
    library = blends.save(tmp_path / "library.blend")
    blends.empty_scene()
    with bpy.data.libraries.load(str(library), link=True) as (source, target):
        target.objects = ["Shared"]
    bpy.context.scene.collection.objects.link(bpy.data.objects["Shared"])
    return blends.save(tmp_path / "linking.blend")


def unpainted(tmp_path):
    scene = blends.empty_scene()
    mat = blends.material("Paint")
    attribute = mat.node_tree.nodes.new("ShaderNodeVertexColor")
    attribute.layer_name = "Col"
    mat.node_tree.links.new(attribute.outputs["Color"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    blends.plane(scene, "Bare", mat=mat)
    blends.world(scene, (1.0, 1.0, 1.0), 1.0)
    return blends.save(tmp_path / "unpainted.blend")


def lit(scene):
    blends.plane(scene, "Lamp", size=0.5, z=2.0, mat=blends.material("Glow", emission=(1, 1, 1), strength=5.0))


def far_away(tmp_path):
    scene = blends.empty_scene()
    lit(scene)
    blends.plane(scene, "Far", mat=blends.material("Grey")).data.vertices[0].co = (1e12, 0.0, 0.0)
    return blends.save(tmp_path / "far.blend")


def infinite_vertex(tmp_path):
    scene = blends.empty_scene()
    lit(scene)
    blends.plane(scene, "Inf", mat=blends.material("Grey")).data.vertices[1].co = (float("inf"), 0.0, 0.0)
    return blends.save(tmp_path / "inf.blend")


def million_corners(tmp_path):
    """One face of a million corners (a disc), built in bulk."""
    scene = blends.empty_scene()
    lit(scene)
    n = 1_000_000
    angle = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    mesh = bpy.data.meshes.new("Disc")
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", np.stack([np.cos(angle), np.sin(angle), np.zeros(n)], 1).ravel())
    mesh.loops.add(n)
    mesh.loops.foreach_set("vertex_index", np.arange(n))
    mesh.polygons.add(1)
    mesh.polygons.foreach_set("loop_start", [0])
    mesh.polygons.foreach_set("loop_total", [n])
    mesh.update(calc_edges=True)
    disc = bpy.data.objects.new("Disc", mesh)
    scene.collection.objects.link(disc)
    disc.data.materials.append(blends.material("Grey"))
    return blends.save(tmp_path / "million.blend")


def nan_colour(tmp_path):
    scene = blends.empty_scene()
    lit(scene)
    blends.plane(scene, "Odd", mat=blends.material("NaN Paint", base=(float("nan"), 0.5, 0.5)))
    return blends.save(tmp_path / "nancolour.blend")


def negative_emission(tmp_path):
    scene = blends.empty_scene()
    blends.plane(scene, "Floor", mat=blends.material("Grey"))
    blends.plane(scene, "Sink", z=2, mat=blends.material("Sink", emission=(1, 1, 1), strength=-3.0))
    return blends.save(tmp_path / "sink.blend")


def negative_lamp(tmp_path):
    scene = blends.empty_scene()
    blends.plane(scene, "Floor", mat=blends.material("Grey"))
    data = bpy.data.lights.new("Dark", "POINT")
    data.energy = -100.0
    lamp = bpy.data.objects.new("Dark", data)
    lamp.location = (0.0, 0.0, 2.0)
    scene.collection.objects.link(lamp)
    return blends.save(tmp_path / "dark.blend")


def ten_million_faces(tmp_path):
    """A 101×101 grid arrayed 100 × 10 by modifiers, and the lamp: 10,201,001 faces evaluated (3 s,
    1.3 GiB in Blender), a small file."""
    scene = blends.empty_scene()
    lit(scene)
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=101, y_subdivisions=101, size=1.0)
    grid = bpy.context.active_object
    grid.data.materials.append(blends.material("Grey"))
    for axis, count in ((0, 100), (1, 10)):
        array = grid.modifiers.new(f"Array {axis}", "ARRAY")
        array.count = count
        array.relative_offset_displace = (1.0, 0.0, 0.0) if axis == 0 else (0.0, 1.0, 0.0)
    return blends.save(tmp_path / "huge_grid.blend")


@pytest.mark.parametrize("build, extra, message", [
    (unlit, [], "goral: error: nothing lights the scene: give a material emission, add a light, or set a "
                "world colour"),
    (no_mesh, [], "goral: error: scene 'Scene' has no mesh enabled for render"),
    (nan_vertices, [], "goral: error: object 'Broken' has vertices with NaN or infinite coordinates"),
    (zero_area, [], "goral: error: all 1 faces have zero area"),
    (no_camera, ["--render", "view.png"], "goral: error: scene 'Scene' has no camera to render from"),
    (linked_mesh, [], "goral: error: object 'Shared' uses a library-linked mesh"),
    (unpainted, [], "goral: error: object 'Bare': its material reads the Color Attribute 'Col', which the "
                    "mesh does not have"),
    (far_away, [], "goral: error: object 'Far' has vertices 1e+12 units from the origin"),
    (infinite_vertex, [], "goral: error: object 'Inf' has vertices"),
    (million_corners, [], "goral: error: object 'Disc' has a face of 1,000,000 corners, more than the 10,000"),
    (nan_colour, [], "goral: error: material 'NaN Paint' of object 'Odd' reflects [nan, 0.5, 0.5]"),
    (negative_emission, [], "goral: error: material 'Sink' of object 'Sink' emits [-3.0, -3.0, -3.0]"),
    (negative_lamp, [], "goral: error: light 'Dark' has a power of -100 W"),
    (ten_million_faces, ["--memory-budget", "8GiB"], "goral: error: the scene has 10,201,001 faces, each at least "
                                                    "one patch: 10201001 patches by the sparse method need about"),
])
def test_bad_scenes_fail_with_one_clear_line_and_write_nothing(tmp_path, build, extra, message):
    source = build(tmp_path)
    before = {p.name: blends.digest(p) for p in tmp_path.iterdir() if p.is_file()}
    done = blends.bake(source, *extra, "--report", "report.json", "--no-cache", cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert blends.last_line(done).startswith(message)
    after = {p.name: blends.digest(p) for p in tmp_path.iterdir() if p.is_file()}
    assert after == before                                    # input untouched, nothing written


@pytest.mark.parametrize("arguments, message", [
    (["missing.blend"], "goral: error: missing.blend does not exist"),
    (["notes.txt"], "goral: error: notes.txt is not a .blend file"),
    (["FURNACE", "-o", "/proc/goral/out.blend"], "goral: error: cannot write /proc/goral/out.blend"),
    (["FURNACE", "--render", "view.tiff"], "goral: error: --render view.tiff: use a .exr"),
    (["FURNACE", "--resolution", "wide"], "goral: error: argument --resolution"),
    (["FURNACE", "--memory-budget", "lots"], "goral: error: argument --memory-budget: memory size must look like"),
    (["FURNACE", "--rays", "0"], "goral: error: --rays must be at least 1, got 0"),
    (["FURNACE", "--method", "dense", "--solver", "lu", "--patch-size", "0.01", "--memory-budget", "1GiB"],
     "goral: error: 120000 patches by the dense method need about"),  # both sides (they emit): TiBs
    (["FURNACE", "--method", "sparse", "--solver", "lu"], "goral: error: the sparse method solves by Jacobi"),
    (["FURNACE", "--render", "v.png", "--resolution", "0x0"], "goral: error: argument --resolution: resolution "
                                                              "must be at least 1x1"),
    (["FURNACE", "--aa", "0"], "goral: error: --aa must be at least 1, got 0"),
    (["FURNACE", "--patch-size", "-1"], "goral: error: --patch-size must be a positive number of metres"),
    (["FURNACE", "--gather-rays", "-1"], "goral: error: --gather-rays must be at least 0"),
    (["FURNACE", "--refine", "-1"], "goral: error: --refine must be at least 0"),
    (["FURNACE", "--element-budget", "0"], "goral: error: --element-budget must be at least 1"),
    (["FURNACE", "--workers", "-1"], "goral: error: --workers must be at least 0, got -1"),
    (["FURNACE", "--seed", "-1"], "goral: error: --seed must be at least 0, got -1"),
    (["FURNACE", "--timeout", "0"], "goral: error: --timeout must be more than 0 seconds"),
    (["FURNACE", "--frame", "99999999999"], "goral: error: --frame must be between -1048574 and 1048574"),
    (["FURNACE", "--quality", "ultra"], "goral: error: argument --quality: invalid choice"),
    (["FURNACE", "--on-farm-loss", "retry"], "goral: error: argument --on-farm-loss: invalid choice"),
])
def test_bad_command_lines_exit_2(tmp_path, furnace, arguments, message):
    (tmp_path / "notes.txt").write_text("not a scene")
    arguments = [str(furnace) if a == "FURNACE" else a for a in arguments]
    before = blends.digest(furnace)
    done = blends.bake(*arguments, cwd=tmp_path)
    assert done.returncode == 2 and blends.last_line(done).startswith(message), done.stderr
    assert blends.digest(furnace) == before
    assert not (tmp_path / "furnace_box_baked.blend").exists()


def random_bytes(tmp_path, furnace):
    path = tmp_path / "noise.blend"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    return path


def cut_short(tmp_path, furnace):
    path = tmp_path / "cut.blend"
    data = furnace.read_bytes()
    path.write_bytes(data[:len(data) // 2])
    return path


def empty_file(tmp_path, furnace):
    path = tmp_path / "empty.blend"
    path.write_bytes(b"")
    return path


def a_folder(tmp_path, furnace):
    path = tmp_path / "folder.blend"
    path.mkdir()
    return path


@pytest.mark.parametrize("make, message", [
    (random_bytes, "is not a .blend Blender can open"),
    (cut_short, "is not a .blend Blender can open"),
    (empty_file, "is not a .blend Blender can open"),
    (a_folder, "is a folder, not a .blend file"),
])
def test_files_blender_cannot_read_exit_2_with_one_line_naming_them(tmp_path, furnace, make, message):
    source = make(tmp_path, furnace)
    done = blends.bake(source, cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert blends.last_line(done) == next(line for line in done.stderr.splitlines() if line.startswith("goral:"))
    assert blends.last_line(done).startswith(f"goral: error: {source}") and message in blends.last_line(done)
    assert "Traceback" not in done.stderr + done.stdout
    assert not list(tmp_path.glob("*_baked.blend"))


def test_a_missing_image_texture_warns_and_falls_back(tmp_path):
    scene = blends.empty_scene()
    picture = bpy.data.images.new("gone", 4, 4)
    picture.filepath_raw = str(tmp_path / "gone.png")
    picture.file_format = "PNG"
    picture.save()
    mat = blends.material("Tiles", specular=0.5)                 # Blender's default material
    texture = mat.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image = bpy.data.images.load(str(tmp_path / "gone.png"))
    mat.node_tree.links.new(texture.outputs["Color"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    blends.plane(scene, "Floor", mat=mat)
    blends.world(scene, (1.0, 1.0, 1.0), 1.0)
    source = blends.save(tmp_path / "missing_texture.blend")
    (tmp_path / "gone.png").unlink()                           # the file goes missing
    done = blends.bake(source, "--report", tmp_path / "r.json", "--no-cache")
    assert done.returncode == 0, done.stderr
    assert any("gone" in line and "goral: warning:" in line for line in done.stderr.splitlines())
    # falls back to grey 0.8 under a white sky: L = ρ·(1 − E)·L_sky, the diffuse part under
    # the default Principled BSDF's specular layer, whose albedo E along the normal Cycles
    # renders as 0.037–0.038 (measured, docs/materials.md)
    mean = blends.report(tmp_path / "r.json")["objects"]["Floor"]["mean_radiance"]
    assert mean == pytest.approx([0.8 * (1 - 0.0375)] * 3, rel=2e-3)


def convex_subdivided_cube(tmp_path):
    scene = blends.empty_scene()
    cube = blends.mesh_object(scene, "Pebble",
                              [(x, y, z) for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)],
                              [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4),
                               (1, 5, 7, 3)], blends.material("Clay", base=(0.6, 0.5, 0.4)))
    cube.modifiers.new("Subdivision", "SUBSURF").levels = 2
    blends.world(scene, (1.0, 1.0, 1.0), 1.0)
    return blends.save(tmp_path / "pebble.blend")


def test_modifiers_that_change_topology_map_back_to_the_original_corners(tmp_path):
    # A convex shape under a white sky sees only sky from outside: L = ρ · L_sky everywhere,
    # whatever the subdivision makes of it.
    source = convex_subdivided_cube(tmp_path)
    done = blends.bake(source, "--patch-size", "0.3", "--no-cache")
    assert done.returncode == 0, done.stderr
    colours = blends.corner_colours(tmp_path / "pebble_baked.blend", "Pebble")
    assert colours.shape == (24, 3)                             # the original cube's 24 corners
    assert np.allclose(colours, [0.6, 0.5, 0.4], rtol=1e-3)
    assert len(bpy.data.objects["Pebble"].modifiers) == 1       # the modifier stack is kept


def test_bake_copies_write_full_detail_and_hide_the_originals(tmp_path):
    source = convex_subdivided_cube(tmp_path)
    done = blends.bake(source, "--patch-size", "0.3", "--no-cache", "--bake-copies")
    assert done.returncode == 0, done.stderr
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "pebble_baked.blend"), load_ui=False)
    copies = bpy.data.collections["Goral Baked"].objects
    assert [o.name for o in copies] == ["Pebble (Goral)"]
    assert bpy.data.objects["Pebble"].hide_render and not copies[0].hide_render
    assert len(copies[0].data.polygons) == 96                   # 6 × 4² faces of level 2
    colours = blends.corner_colours(tmp_path / "pebble_baked.blend", "Pebble (Goral)")
    assert np.allclose(colours, [0.6, 0.5, 0.4], rtol=1e-3)


def instanced_boards(tmp_path) -> Path:
    """A board in a collection instanced twice, one under a lamp and one far from it."""
    scene = blends.empty_scene()
    shelf = bpy.data.collections.new("Shelf")
    board = blends.plane(scene, "Board", size=0.5, mat=blends.material("Grey", base=(0.5, 0.5, 0.5)))
    scene.collection.objects.unlink(board)
    shelf.objects.link(board)
    for name, x in (("Near", 0.0), ("Far", 6.0)):
        empty = bpy.data.objects.new(name, None)
        empty.instance_type, empty.instance_collection, empty.location = "COLLECTION", shelf, (x, 0.0, 0.0)
        scene.collection.objects.link(empty)
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy, lamp.location = 100.0, (0.0, 0.0, 1.0)
    scene.collection.objects.link(lamp)
    blends.world(scene)
    return blends.save(tmp_path / "boards.blend")


def test_instances_are_named_with_the_fix_and_baked_as_copies_each_gets_its_own_light(tmp_path):
    source = instanced_boards(tmp_path)
    done = blends.bake(source, "--patch-size", "0.25", "--no-cache")
    assert done.returncode == 0, done.stderr
    warned = [line for line in done.stderr.splitlines() if line.startswith("goral: warning:")]
    assert len(warned) == 1 and "Far/Board, Near/Board" in warned[0] and "Make Instances Real" in warned[0]
    done = blends.bake(source, "--patch-size", "0.25", "--no-cache", "--bake-copies")
    assert done.returncode == 0, done.stderr
    near, far = (blends.corner_colours(tmp_path / "boards_baked.blend", f"{name}/Board (Goral)").mean()
                 for name in ("Near", "Far"))
    # 1/r² from the lamp: 1 m over the near board's centre, about 6.1 m from the far one's
    assert near > 20 * far > 0


def lamp_over(tmp_path, name: str, scale) -> Path:
    """A plane lit by a point lamp; the plane's object may be mirrored by its scale."""
    scene = blends.empty_scene()
    floor = blends.plane(scene, "Floor", size=2.0, mat=blends.material("Grey", base=(0.5, 0.5, 0.5)))
    floor.scale = scale
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy, lamp.data.shadow_soft_size = 100.0, 0.0
    lamp.location = (0.0, 0.0, 2.0)
    scene.collection.objects.link(lamp)
    blends.world(scene)
    return blends.save(tmp_path / name)


def test_mirrored_objects_keep_their_normals(tmp_path):
    # Scale (-1, 1, 1) mirrors the plane; Blender still shows its face up, lit by the lamp.
    plain = lamp_over(tmp_path, "plain.blend", (1, 1, 1))
    mirrored = lamp_over(tmp_path, "mirrored.blend", (-1, 1, 1))
    for source in (plain, mirrored):
        done = blends.bake(source, "--patch-size", "0.25", "--no-cache", "--report", source.with_suffix(".json"))
        assert done.returncode == 0, done.stderr
    a = blends.report(plain.with_suffix(".json"))["objects"]["Floor"]["mean_radiance"]
    b = blends.report(mirrored.with_suffix(".json"))["objects"]["Floor"]["mean_radiance"]
    assert a[0] > 0.01 and b == pytest.approx(a, rel=1e-6)


def test_text_objects_bake_through_their_evaluated_mesh(tmp_path):
    scene = blends.empty_scene()
    text = bpy.data.objects.new("Title", bpy.data.curves.new("Title", "FONT"))
    text.data.body = "Goral"
    text.data.materials.append(blends.material("Ink", base=(0.2, 0.4, 0.6)))
    scene.collection.objects.link(text)
    blends.world(scene, (1.0, 1.0, 1.0), 1.0)
    source = blends.save(tmp_path / "title.blend")
    done = blends.bake(source, "--quality", "draft", "--no-cache", "--report", tmp_path / "r.json")
    assert done.returncode == 0, done.stderr
    # flat letters under a white sky, seen from both sides: L = ρ everywhere
    mean = blends.report(tmp_path / "r.json")["objects"]["Title"]["mean_radiance"]
    assert mean == pytest.approx([0.2, 0.4, 0.6], rel=1e-3)


def test_cache_command_shows_and_clears(tmp_path, furnace):
    cache = tmp_path / "cache"
    assert blends.bake(furnace, "--patch-size", "0.5", "--cache", cache).returncode == 0
    run = lambda *a: subprocess.run([sys.executable, "-m", "goral", "cache", *a, "--cache", str(cache)],
                                    capture_output=True, text=True, timeout=120)
    info = run("--info")
    assert info.returncode == 0 and "entries: 2" in info.stdout and str(cache) in info.stdout  # F, gather
    cleared = run("--clear")
    assert cleared.returncode == 0 and "removed 2" in cleared.stdout
    assert "entries: 0" in run("--info").stdout


def test_metals_show_no_diffuse_light_and_transmissive_materials_are_named_in_one_warning(tmp_path):
    scene = blends.empty_scene()
    chrome = blends.material("Chrome", base=(0.9, 0.9, 0.9), specular=0.5)
    chrome.node_tree.nodes["Principled BSDF"].inputs["Metallic"].default_value = 1.0
    glass = blends.material("Glass", specular=0.5)
    glass.node_tree.nodes["Principled BSDF"].inputs["Transmission Weight"].default_value = 1.0
    blends.plane(scene, "Mirror", mat=chrome)
    blends.plane(scene, "Pane", z=0.5, size=0.3, mat=glass)
    blends.plane(scene, "Floor", z=-1.0, mat=blends.material("Grey"))
    blends.world(scene, (1.0, 1.0, 1.0), 1.0)
    done = blends.bake(blends.save(tmp_path / "chrome.blend"), "--quality", "draft", "--no-cache",
                       "--report", tmp_path / "r.json")
    assert done.returncode == 0, done.stderr
    warnings = [line for line in done.stderr.splitlines() if line.startswith("goral: warning:")]
    assert len(warnings) == 1 and "Glass" in warnings[0] and "Chrome" not in warnings[0]
    objects = blends.report(tmp_path / "r.json")["objects"]
    assert max(objects["Mirror"]["mean_radiance"]) == 0.0            # Cycles' diffuse passes: black
    assert max(objects["Pane"]["mean_radiance"]) == 0.0

def test_outputs_move_into_place_all_or_nothing(tmp_path, monkeypatch):
    """A move that fails half-way (the disk full at the report, say) puts back every file
    the earlier moves replaced and removes the ones they added."""
    import os

    from goral.addon import headless

    finals = [tmp_path / "view.exr", tmp_path / "scene_baked.blend", tmp_path / "report.json"]
    finals[0].write_text("the render of an earlier bake")
    staged = []
    for final in finals:
        temporary = tmp_path / f".{final.name}.new"
        temporary.write_text(f"new {final.name}")
        staged.append((temporary, final))
    real = os.replace

    def failing(source, target):
        if Path(target) == finals[2]:
            raise OSError(28, "No space left on device")
        real(source, target)

    monkeypatch.setattr(os, "replace", failing)
    with pytest.raises(OSError, match="No space"):
        headless.move_into_place(staged)
    assert finals[0].read_text() == "the render of an earlier bake"
    assert not finals[1].exists() and not finals[2].exists()
    # Nothing else is left but the unmoved temporary, which the writer's own clean-up removes.
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([finals[0].name, staged[2][0].name])


def test_a_read_only_cache_folder_costs_a_warning_not_the_bake(tmp_path, furnace):
    """The bake succeeds and says once that its form factors could not be kept. (As root,
    as tests run here and in CI, the folder is made immutable: chmod would stop nobody.)"""
    import os

    cache = tmp_path / "cache"
    cache.mkdir()
    lock = ["chattr", "+i", str(cache)] if os.geteuid() == 0 else None
    if lock:
        subprocess.run(lock, check=True, timeout=30)
    else:
        cache.chmod(0o500)
    try:
        done = blends.bake(furnace, "--patch-size", "0.5", "--cache", cache, "-o", tmp_path / "o.blend")
    finally:
        if lock:
            subprocess.run(["chattr", "-i", str(cache)], check=True, timeout=30)
        else:
            cache.chmod(0o700)
    assert done.returncode == 0, done.stderr
    warned = [line for line in done.stderr.splitlines() if line.startswith("goral: warning:")]
    assert len(warned) == 1 and str(cache) in warned[0], done.stderr
    assert (tmp_path / "o.blend").exists() and list(cache.iterdir()) == []


def non_manifold(tmp_path):
    """Three faces on one edge."""
    scene = blends.empty_scene()
    lit(scene)
    blends.mesh_object(scene, "Fins", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1)],
                       [(0, 1, 2), (0, 1, 3), (0, 1, 4)], blends.material("Grey"))
    return blends.save(tmp_path / "fins.blend")


def self_intersecting(tmp_path):
    """Two quads through each other."""
    scene = blends.empty_scene()
    lit(scene)
    blends.mesh_object(scene, "Cross", [(-1, 0, 0), (1, 0, 0), (1, 0, 1), (-1, 0, 1), (0, -1, 0), (0, 1, 0),
                                        (0, 1, 1), (0, -1, 1)], [(0, 1, 2, 3), (4, 5, 6, 7)], blends.material("Grey"))
    return blends.save(tmp_path / "cross.blend")


def some_degenerate(tmp_path):
    """A good quad and a zero-area triangle in one mesh."""
    scene = blends.empty_scene()
    lit(scene)
    blends.mesh_object(scene, "Mixed", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (3, 0, 0)],
                       [(0, 1, 2, 3), (1, 4, 5)], blends.material("Grey"))
    return blends.save(tmp_path / "mixed.blend")


def camera_inside(tmp_path):
    scene = blends.empty_scene()
    lit(scene)
    bpy.ops.mesh.primitive_cube_add(size=2.0)
    bpy.context.active_object.data.materials.append(blends.material("Grey"))
    blends.camera(scene, location=(0.0, 0.0, 0.0))
    return blends.save(tmp_path / "inside.blend")


def corrupt_texture(tmp_path):
    scene = blends.empty_scene()
    lit(scene)
    (tmp_path / "wood.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 100)
    mat = blends.material("Wood")
    node = mat.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = bpy.data.images.load(str(tmp_path / "wood.png"), check_existing=False)
    mat.node_tree.links.new(node.outputs["Color"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    blends.plane(scene, "Table", mat=mat)
    return blends.save(tmp_path / "table.blend")


@pytest.mark.parametrize("build, extra, warning", [
    (non_manifold, [], None),
    (self_intersecting, [], None),
    (some_degenerate, [], "goral: warning: 1 face of zero area was skipped (Mixed): their corners lie on "
                          "a line or a point; Mesh > Clean Up > Degenerate Dissolve removes them"),
    (camera_inside, ["--render", "view.png", "--resolution", "16x16"], None),
    (corrupt_texture, [], "goral: warning: image textures with no pixels (missing file?), baked with the base "
                          "colour: wood.png (material Wood)"),
])
def test_odd_but_valid_scenes_bake_with_finite_light(tmp_path, build, extra, warning):
    source = build(tmp_path)
    before = blends.digest(source)
    done = blends.bake(source, *extra, "-o", tmp_path / "o.blend", "--quality", "draft", "--no-cache",
                       "--report", tmp_path / "r.json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    warned = [line for line in done.stderr.splitlines() if line.startswith("goral: warning:")]
    assert warned == ([warning] if warning else []), warned
    assert "Traceback" not in done.stderr and blends.digest(source) == before
    for name, found in blends.report(tmp_path / "r.json")["objects"].items():
        assert np.isfinite(found["mean_radiance"]).all() and min(found["mean_radiance"]) >= 0, name


def test_a_blend_without_read_permission_is_exit_2_naming_it(tmp_path, furnace):
    """As root (tests here and in CI), who reads anything, the bake runs with the
    capabilities that let root ignore file modes dropped (setpriv), as a user would."""
    import os

    furnace.chmod(0o000)
    try:
        command = [sys.executable, "-m", "goral", "bake", str(furnace), "-o", str(tmp_path / "o.blend")]
        if os.geteuid() == 0:
            command = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search", "--", *command]
        done = subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=tmp_path)
    finally:
        furnace.chmod(0o644)
    assert done.returncode == 2, done.stderr
    assert blends.last_line(done) == (f"goral: error: {furnace} cannot be read (Permission denied): give yourself "
                                      "read permission (chmod u+r), or bake a copy you can read")
    assert not (tmp_path / "o.blend").exists()
