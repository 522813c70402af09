"""Goral's medium bake against Cycles on three scenes of issue 18's biases: per object and over the image.

Usage::

    PYTHONPATH=.. .venv/bin/python -P bench/near_bias.py CASE [--gap-mm 0.8] [--resolution 128]
        [--samples 512] [--quality medium] [--goral-args "..."] [--out /tmp/mine/near_bias]

Cases (each built here with bpy, saved as ``<out>/<name>.blend``):

- ``cornell``: the measured Cornell box (Lambert: Principled, roughness 1, Specular IOR
  Level 0), its lamp an Emission-shader quad with no BSDF (two-sided, black) ``--gap-mm``
  under the ceiling.
- ``closed``: a closed 4 × 3 × 2.5 m Lambert room, a point lamp (``--lamp``: radius 0 and
  no soft falloff, or radius 0.1 m with it), two boxes sunk 1 mm into the floor.
- ``corners``: ``closed`` with every mesh cut to edges of at most 0.15 m, compared per
  corner: Cycles' DIFFUSE vertex bake (direct + indirect + colour) against ``Goral``.
- ``principled``: the same room with Blender's default Principled BSDF everywhere (only
  base colours changed), an area light 2 cm under the ceiling and a point lamp; compared
  with the diffuse part of Cycles (``cycles_reference.diffuse_part``).

Cycles renders at ``--samples`` (64 diffuse bounces, seed 1; glossy bounces too for
``principled``) once per scene file: the reference is kept beside the .blend, keyed by the
file's hash, samples and size. Goral runs as ``python -m goral bake --quality Q --render``.
Means are over each object's interior pixels (eroded by one) and over the lit mask of
bench/cycles_compare.py (emitters and their neighbours left out); figures are Goral/Cycles − 1.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

import bpy  # first: Blender's own modules (bmesh) come with it
import bmesh
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import cycles_compare as cc  # noqa: E402  (its Cycles set-up, mask and EXR reading)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sample_scenes"))
import make_scenes as ms  # noqa: E402

cr = cc.cr


def lambert(name, colour):
    return ms.principled_material(name, colour, roughness=1.0, specular=0.0)


def default(name, colour):
    """As Material > New makes it, base colour changed."""
    material = bpy.data.materials.new(name)
    material.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*colour, 1.0)
    return material


def emission_only(name, colour, strength):
    material = bpy.data.materials.new(name)
    tree = material.node_tree
    tree.nodes.remove(tree.nodes["Principled BSDF"])
    node = tree.nodes.new("ShaderNodeEmission")
    node.inputs["Color"].default_value = (*colour, 1.0)
    node.inputs["Strength"].default_value = strength
    tree.links.new(node.outputs["Emission"], tree.nodes["Material Output"].inputs["Surface"])
    return material


def cornell(gap_mm: float) -> bpy.types.Scene:
    scene = ms.cornell_box()
    lamp = bpy.data.objects["Ceiling Light"]
    radiance = np.asarray(ms.samples.LIGHT_RADIANCE, float)
    lamp.data.materials[0] = emission_only("Emission Lamp", radiance / radiance.max(), float(radiance.max()))
    ceiling_z = 0.5488
    for vertex in lamp.data.vertices:
        vertex.co.z = ceiling_z - gap_mm / 1000.0
    lamp.data.update()
    return scene


def room(material, glossy: bool, lamp: str, near_wall: float | None = None, lamp_z: float = 1.8,
         grey_world: bool = False, lights: str = "both") -> bpy.types.Scene:
    scene = ms.new_scene()
    W, D, H = 2.0, 1.5, 2.5
    corner = [(-W, -D, 0), (W, -D, 0), (W, D, 0), (-W, D, 0), (-W, -D, H), (W, -D, H), (W, D, H), (-W, D, H)]
    faces = {"Floor": (0, 1, 2, 3), "Ceiling": (4, 7, 6, 5), "Front Wall": (0, 4, 5, 1), "Right Wall": (1, 5, 6, 2),
             "Back Wall": (2, 6, 7, 3), "Red Wall": (3, 7, 4, 0)}
    colours = {"Floor": (0.5, 0.45, 0.4), "Red Wall": (0.7, 0.2, 0.15)}
    for name, face in faces.items():
        ms.mesh_object(scene, name, ms.polygon_mesh(name, [np.array([corner[i] for i in face], float)],
                                                    material(name, colours.get(name, (0.7, 0.7, 0.7)))))
    blue = material("Blue", (0.2, 0.4, 0.7))
    if glossy and lights != "point":
        # near_wall: Add > Light > Area's 1 m square, its edge that far from the back wall,
        # so the wall takes its light at grazing angles.
        at, size = ((0.3, D - 0.5 - near_wall), 1.0) if near_wall is not None else ((0.3, 0.2), 0.6)
        ms.light_object(scene, "Area", "AREA", 150.0, ms.look_at((*at, H - 0.02), (*at, 0.0), up=(0.0, 1.0, 0.0)),
                        shape="SQUARE", size=size)
    if glossy:
        boxes = [((0.6, 0.5, 0.45), (0.8, 0.2, 0.225)), ((0.3, 0.3, 0.3), (-0.55, -0.3, 0.15))]
    else:
        boxes = [((0.6, 0.5, 0.45), (0.8, 0.2, 0.225 - 0.001)), ((0.3, 0.3, 0.3), (-0.55, -0.3, 0.15 - 0.001))]
    ms.mesh_object(scene, "Boxes", ms.boxes_mesh("Boxes", boxes, blue))
    sharp = dict(shadow_soft_size=0.0, use_soft_falloff=False) if lamp == "sharp" else \
        dict(shadow_soft_size=0.1, use_soft_falloff=True)
    if lights != "area":
        ms.light_object(scene, "Point", "POINT", 200.0, ms.look_at((-1.0, 0.6, lamp_z), (0.0, 0.0, 0.0)), **sharp)
    ms.set_world(scene, (0.05, 0.05, 0.05) if grey_world else (0.0, 0.0, 0.0), 1.0 if grey_world else 0.0)
    return ms.standard_view(scene, (0.0, -1.45, 1.2), (0.0, 1.0, 1.0), lens_mm=14.0)


def subdivide(scene, edge: float) -> None:
    """Cut each mesh's edges so none is longer than ``edge`` metres (one cut count per
    object, from its longest edge); corners then carry the lighting."""
    for obj in [o for o in scene.objects if o.type == "MESH"]:
        mesh = bmesh.new()
        mesh.from_mesh(obj.data)
        longest = max(e.calc_length() for e in mesh.edges)
        cuts = int(np.ceil(longest / edge)) - 1
        if cuts > 0:
            bmesh.ops.subdivide_edges(mesh, edges=mesh.edges[:], cuts=cuts, use_grid_fill=True)
        mesh.to_mesh(obj.data)
        mesh.free()
        obj.data.update()


def cycles_corners(blend: Path, args) -> dict[str, np.ndarray]:
    """Cycles' DIFFUSE (direct + indirect + colour) bake on every mesh's corners, cached."""
    key = hashlib.sha256(blend.read_bytes()).hexdigest()[:12]
    cached = blend.with_name(f"{blend.stem}_cycles_corners_{args.samples}_{key}.npz")
    if cached.exists():
        return dict(np.load(cached))
    bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
    colours = cr.vertex_bake(bpy.context.scene, args.samples, 1, {"DIRECT", "INDIRECT", "COLOR"}, threads=2)
    np.savez(cached, **colours)
    return colours


def goral_corners(blend: Path, args) -> dict[str, np.ndarray]:
    baked = blend.with_name(f"{blend.stem}_goral_{args.tag}.blend")
    command = [sys.executable, "-P", "-m", "goral", "bake", str(blend), "-o", str(baked), "--quality", args.quality,
               "--no-cache", "--quiet", *shlex.split(args.goral_args)]
    baked.unlink(missing_ok=True)
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode:
        sys.exit(done.stderr)
    bpy.ops.wm.open_mainfile(filepath=str(baked), load_ui=False)
    return {o.name: cr.corner_colours(o, "Goral") for o in bpy.context.scene.objects if o.type == "MESH"}


def build(args) -> tuple[bpy.types.Scene, str, bool]:
    if args.case == "cornell":
        return cornell(args.gap_mm), f"cornell_gap{args.gap_mm:g}mm", False
    if args.case == "corners":
        scene, _, _ = build(argparse.Namespace(**{**vars(args), "case": "closed"}))
        subdivide(scene, 0.15)
        height = ("" if args.lamp_z == 1.8 else f"_z{args.lamp_z:g}") + ("_grey_world" if args.grey_world else "")
        return scene, f"closed_room_{args.lamp}{height}_corners", False
    if args.case == "closed":
        height = ("" if args.lamp_z == 1.8 else f"_z{args.lamp_z:g}") + ("_grey_world" if args.grey_world else "")
        return (room(lambert, glossy=False, lamp=args.lamp, lamp_z=args.lamp_z, grey_world=args.grey_world),
                f"closed_room_{args.lamp}{height}", False)
    material = lambert if args.lambert else default
    suffix = ("" if args.lights == "both" else f"_{args.lights}_only") + ("" if args.near_wall is None else "_near_wall" if args.near_wall == 0.2 else f"_wall{args.near_wall:g}") \
        + ("_lambert" if args.lambert else "")
    return (room(material, glossy=True, lamp=args.lamp, near_wall=args.near_wall, lights=args.lights),
            f"principled_room_{args.lamp}{suffix}", True)


def reference(blend: Path, args, diffuse: bool) -> dict:
    key = hashlib.sha256(blend.read_bytes()).hexdigest()[:12]
    cached = blend.with_name(f"{blend.stem}_cycles_{args.samples}_{args.resolution}_{key}.npz")
    if cached.exists():
        data = np.load(cached, allow_pickle=True)
        return {"radiance": data["radiance"], "object_index": data["object_index"],
                "names": data["names"].item()}
    bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
    passes, _ = cc.render_cycles(bpy.context.scene, args.samples, 1, (args.resolution,) * 2, cr.DEFAULT_BOUNCES,
                                 2, blend.with_suffix(".cycles.exr"), diffuse)
    np.savez(cached, radiance=passes["radiance"], object_index=passes["object_index"],
             names=np.array(passes["names"], dtype=object))
    return passes


def goral(blend: Path, args) -> np.ndarray:
    exr = blend.with_name(f"{blend.stem}_goral_{args.tag}.exr")
    with tempfile.TemporaryDirectory() as scratch:
        command = [sys.executable, "-P", "-m", "goral", "bake", str(blend), "--render", str(exr),
                   "--quality", args.quality, "--resolution", f"{args.resolution}x{args.resolution}",
                   "--no-cache", "-o", str(Path(scratch, "baked.blend")), "--quiet",
                   *shlex.split(args.goral_args)]
        done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode:
        sys.exit(done.stderr)
    return cc.read_exr(exr)


def compare_corners(blend: Path, args, name: str) -> int:
    theirs = cycles_corners(blend, args)
    ours = goral_corners(blend, args)
    figures = {"case": name, "tag": args.tag, "quality": args.quality, "goral_args": args.goral_args,
               "corners": int(sum(len(v) for v in theirs.values())),
               "all": float(sum(v.sum() for v in ours.values()) / sum(v.sum() for v in theirs.values()) - 1),
               "objects": {k: float(ours[k].sum() / theirs[k].sum() - 1) for k in sorted(theirs)}}
    print(f"{name} [{args.tag}] {figures['corners']} corners, all {100 * figures['all']:+.2f} %  "
          + "  ".join(f"{k} {100 * v:+.2f}" for k, v in figures["objects"].items()))
    with open(args.out / "figures.jsonl", "a") as log:
        log.write(json.dumps(figures) + "\n")
    np.savez(blend.with_name(f"{blend.stem}_goral_{args.tag}_corners.npz"), **ours)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", choices=("cornell", "closed", "principled", "corners"))
    parser.add_argument("--gap-mm", type=float, default=0.8)
    parser.add_argument("--lamp", choices=("sharp", "soft"), default="sharp",
                        help="the rooms' point lamp: radius 0 without soft falloff, or radius 0.1 m with it")
    parser.add_argument("--grey-world", action="store_true", help="the rooms: Blender's default grey world")
    parser.add_argument("--lamp-z", type=float, default=1.8, help="the point lamp's height (the ceiling: 2.5 m)")
    parser.add_argument("--near-wall", type=float, nargs="?", const=0.2, metavar="METRES",
                        help="principled: the area light's edge this far from the back wall (default 0.2)")
    parser.add_argument("--lights", choices=("both", "area", "point"), default="both",
                        help="principled: which of the two lights to keep")
    parser.add_argument("--lambert", action="store_true", help="principled: roughness 1, Specular IOR Level 0")
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--samples", type=int, default=512)
    parser.add_argument("--quality", default="medium")
    parser.add_argument("--goral-args", default="")
    parser.add_argument("--tag", default="now", help="names Goral's EXR (before/after)")
    parser.add_argument("--out", type=Path, default=Path("/tmp/mine/near_bias"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    scene, name, diffuse = build(args)
    blend = args.out / f"{name}.blend"
    if not blend.exists():
        ms.save(blend)
    if args.case == "corners":
        return compare_corners(blend, args, name)
    ref = reference(blend, args, diffuse)
    bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
    image = goral(blend, args)
    mask = cc.lit_mask({**ref, "radiance": ref["radiance"]}, cc.emitter_names(ref["names"]))
    figures = {"case": name, "tag": args.tag, "quality": args.quality, "goral_args": args.goral_args,
               "image": float(image[mask].mean() / ref["radiance"][mask].mean() - 1), "objects": {}}
    ours = cr.per_object_mean(image, ref["object_index"], ref["names"])
    theirs = cr.per_object_mean(ref["radiance"], ref["object_index"], ref["names"])
    for obj in sorted(theirs):
        figures["objects"][obj] = float(np.sum(ours[obj]) / max(np.sum(theirs[obj]), 1e-12) - 1)
    print(f"{name} [{args.tag}] image {100 * figures['image']:+.2f} %  "
          + "  ".join(f"{k} {100 * v:+.2f}" for k, v in figures["objects"].items()))
    with open(args.out / "figures.jsonl", "a") as log:
        log.write(json.dumps(figures) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
