"""The Radiosity panel's time estimate before a bake against the bake itself, as an artist
clicks it (Bake Radiosity in Blender, from the click to the colours applied).

Usage: .venv/bin/python bench/preflight.py [--out docs/results/preflight.json] [--fit]

Two sets of scenes, each at Draft and Medium, the form-factor cache off (a first bake):
- "fit": the six sample scenes, from which ``--fit`` prints the constants of
  addon/preflight.py (least squares of seconds on a constant, the patches, the faces and
  the rays of its model, one core-second of rays at a time);
- "check": scenes built here and never used to fit: the artist's floor with a box, a
  Subdivision ball and two lights (issue 23); a room with a Subdivision sofa; a textured
  low-poly scene; a floor of linked-duplicate crates. Their estimate against their bake is
  what docs/benchmarks.md reports.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import bpy
import numpy as np

import record
import goral
from goral.addon import job, preflight
from goral.core.bake import usable_cores

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ["cornell_box", "everyday_room", "still_life", "node_room", "painted_lowpoly", "furnished_room"]
QUALITIES = ["DRAFT", "MEDIUM"]


def _light(kind: str, location, energy: float, size: float = 1.0):
    bpy.ops.object.light_add(type=kind, location=location)
    light = bpy.context.object.data
    light.energy = energy
    if kind == "AREA":
        light.size = size


def _subdivided(levels: int) -> None:
    """A Subdivision modifier as Ctrl+number makes it: the same levels in viewport and render."""
    modifier = bpy.context.object.modifiers.new("Subdivision", "SUBSURF")
    modifier.levels = modifier.render_levels = levels
    bpy.ops.object.shade_smooth()


def artist() -> None:
    """Issue 23's scene: a plane floor, a box, a Subdivision ball, two lights."""
    bpy.ops.mesh.primitive_plane_add(size=8)
    bpy.ops.mesh.primitive_cube_add(location=(-1.5, 0, 1))
    bpy.ops.mesh.primitive_uv_sphere_add(location=(1.5, 0, 1))
    _subdivided(2)
    _light("AREA", (0, 0, 4), 400, 2)
    _light("POINT", (3, -3, 3), 300)


def sofa_room() -> None:
    """A room (a cube seen from inside) with a sofa of Subdivision blocks and a ceiling lamp."""
    bpy.ops.mesh.primitive_cube_add(size=1, location=(0, 0, 1.5), scale=(5, 4, 3))
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.flip_normals()
    bpy.ops.object.mode_set(mode="OBJECT")
    for location, scale in (((0, 1.4, 0.25), (2.2, 0.9, 0.5)), ((0, 1.8, 0.7), (2.2, 0.25, 0.9)),
                            ((-1.2, 1.4, 0.45), (0.25, 0.9, 0.9)), ((1.2, 1.4, 0.45), (0.25, 0.9, 0.9))):
        bpy.ops.mesh.primitive_cube_add(size=1, location=location, scale=scale)
        bpy.ops.object.transform_apply(scale=True)
        _subdivided(3)
    _light("AREA", (0, 0, 2.9), 300, 1.5)


def textured_lowpoly() -> None:
    """Low-poly cones and cylinders on a ground, an image texture on each, a sun and a sky."""
    image = bpy.data.images.new("Checker", 64, 64)
    image.generated_type = "COLOR_GRID"
    material = bpy.data.materials.new("Textured")
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    nodes = material.node_tree.nodes
    texture = nodes.new("ShaderNodeTexImage")
    texture.image = image
    material.node_tree.links.new(texture.outputs["Color"], nodes["Principled BSDF"].inputs["Base Color"])
    bpy.ops.mesh.primitive_plane_add(size=12)
    bpy.context.object.data.materials.append(material)
    for index in range(9):
        x, y = index % 3 * 3 - 3, index // 3 * 3 - 3
        if index % 2:
            bpy.ops.mesh.primitive_cone_add(vertices=6, location=(x, y, 1))
        else:
            bpy.ops.mesh.primitive_cylinder_add(vertices=8, location=(x, y, 1))
        bpy.context.object.data.materials.append(material)
    _light("SUN", (0, 0, 10), 3)
    world = bpy.data.worlds.new("Sky")
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.4, 0.5, 0.7, 1)
    bpy.context.scene.world = world


def crates() -> None:
    """A floor of 25 linked duplicates of one crate (Alt+D), two lights."""
    bpy.ops.mesh.primitive_plane_add(size=14)
    bpy.ops.mesh.primitive_cube_add(size=0.8, location=(-4, -4, 0.4))
    crate = bpy.context.object
    for index in range(1, 25):
        copy = crate.copy()                          # what Alt+D makes: the same mesh
        copy.location = (index % 5 * 2 - 4, index // 5 * 2 - 4, 0.4)
        bpy.context.collection.objects.link(copy)
    _light("AREA", (0, 0, 5), 800, 4)
    _light("SPOT", (5, -5, 5), 1000)


BUILT = {"artist_ball": artist, "sofa_room": sofa_room, "textured_lowpoly": textured_lowpoly, "crates": crates}


def open_scene(name: str, folder: Path) -> None:
    if name in BUILT:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        BUILT[name]()
        bpy.ops.object.camera_add(location=(0, -9, 4))
        bpy.context.scene.camera = bpy.context.object
        bpy.ops.wm.save_as_mainfile(filepath=str(folder / f"{name}.blend"))
    else:
        path = folder / f"{name}.blend"
        shutil.copy(ROOT / "sample_scenes" / f"{name}.blend", path)
        bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)


def measure(name: str, quality: str, folder: Path) -> dict:
    open_scene(name, folder)
    scene = bpy.context.scene
    scene.goral.quality, scene.goral.use_cache = quality, False
    preflight.forget()
    estimate = preflight.check(bpy.context)
    preset = preflight.QUALITY[quality.lower()]
    terms = estimate.terms
    clock = time.perf_counter()
    assert bpy.ops.goral.bake() == {"FINISHED"}
    seconds = time.perf_counter() - clock
    result = job.last.result
    cores = usable_cores()
    return {"scene": name, "quality": quality.lower(), "estimated_patches": estimate.patches,
            "patches": len(result.patches), "nodes": len(result.patches.node_positions), "faces": terms.faces,
            "lights": terms.lights, "objects": terms.objects, "cycles_objects": terms.cycles_objects,
            "estimated_seconds": estimate.seconds, "seconds": seconds,
            "stages": {k: float(v) for k, v in result.seconds.items()}, "rays": int(result.rays),
            "terms": terms.row(preset, usable_cores())}


def fit(rows: list[dict]) -> dict:
    """The constants of addon/preflight.py that fit these bakes' seconds (least squares on
    relative error, so a 1 s bake counts as much as a 20 s one; none negative, since each
    term is work that takes time: a free fit gave faces a negative cost)."""
    from scipy.optimize import nnls

    terms = np.array([row["terms"] for row in rows])
    seconds = np.array([row["seconds"] for row in rows])
    weights = 1 / seconds
    found, _ = nnls(terms * weights[:, None], seconds * weights)
    constant, per_patch, per_face, per_ray, per_patch_object, per_cycles_object = found
    return {"FIXED_SECONDS": constant, "SECONDS_PER_PATCH": per_patch, "SECONDS_PER_FACE": per_face,
            "RAYS_PER_CORE_SECOND": 1 / per_ray if per_ray > 0 else float("inf"),
            "SECONDS_PER_PATCH_OBJECT": per_patch_object, "CYCLES_SECONDS_PER_OBJECT": per_cycles_object}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="write the results as JSON here")
    parser.add_argument("--fit", action="store_true", help="print the constants that fit the sample scenes")
    parser.add_argument("--only", choices=["fit", "check"], help="measure one set only")
    args = parser.parse_args(argv)
    goral.register()
    results = {"fit": [], "check": []}
    sets = {"fit": SAMPLES, "check": list(BUILT)}
    with tempfile.TemporaryDirectory() as folder:
        for kind, names in sets.items():
            if args.only and kind != args.only:
                continue
            for name in names:
                for quality in QUALITIES:
                    found = measure(name, quality, Path(folder))
                    results[kind].append(found)
                    print(f"{kind:5} {name:16} {quality:6} patches {found['estimated_patches']:6d} estimated / "
                          f"{found['patches']:6d}; seconds {found['estimated_seconds']:5.1f} estimated / "
                          f"{found['seconds']:5.1f} measured ({found['estimated_seconds'] / found['seconds']:.2f})",
                          flush=True)
    if args.fit and results["fit"]:
        constants = fit(results["fit"])
        results["fitted"] = constants
        print("fitted:", ", ".join(f"{k} = {v:.4g}" for k, v in constants.items()))
    goral.unregister()
    record.write(args.out, "preflight.py", argv, cores=usable_cores(), blender=bpy.app.version_string, **results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
