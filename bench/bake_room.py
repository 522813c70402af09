"""The room of issue 18's bake-against-bake figure, made as an artist makes one, saved as a .blend.

Usage::

    .venv/bin/python -P bench/bake_room.py [--edge 0.11] [--out out/bench/bake_room/room.blend]

A closed 4 × 3 × 2.5 m room of Lambert surfaces (Principled, roughness 1, Specular IOR
Level 0): a 0.6 m Area light 2 cm under the ceiling, a soft point lamp (radius 0.1 m), a
checker-textured rug plane lying 1 mm above the floor face, and two boxes that sink 1 mm
into the rug. Every mesh is then cut so that no edge is longer than ``--edge`` metres (one
cut count per object, from its longest edge): the default 0.11 m gives ≥ 30k corners,
which is where the issue asks for the bake-against-bake figures. Bake it with
``bench/cycles_bake_compare.py --scene THIS.blend --cuts 0 --irradiance``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import bpy  # first: Blender's own modules come with it
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sample_scenes"))
sys.path.insert(0, str(ROOT / "bench"))
import make_scenes as ms  # noqa: E402
import near_bias  # noqa: E402  (its room and its cut to an edge length)

RUG = 0.001       # the rug's height over the floor face, metres
SINK = 0.001      # how deep the boxes sink into the rug


def room() -> bpy.types.Scene:
    scene = near_bias.room(near_bias.lambert, glossy=True, lamp="soft")
    boxes = bpy.data.objects["Boxes"]
    boxes.location.z = RUG - SINK   # their bottoms stand on the floor face (z = 0): SINK into the rug
    tiles = ms.checker_image("Rug Tiles", 256, 16, (0.8, 0.75, 0.6), (0.3, 0.25, 0.2))
    rug_material = ms.textured_material("Rug", tiles, roughness=1.0)
    rug_material.node_tree.nodes["Principled BSDF"].inputs["Specular IOR Level"].default_value = 0.0
    half_w, half_d = 1.5, 1.0
    rug = ms.polygon_mesh("Rug", [np.array([(-half_w, -half_d, RUG), (half_w, -half_d, RUG), (half_w, half_d, RUG),
                                            (-half_w, half_d, RUG)], float)], rug_material)
    ms.set_uvs(rug, [(0, 0), (1.5, 0), (1.5, 1), (0, 1)])
    ms.mesh_object(scene, "Rug", rug)
    return scene


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--edge", type=float, default=0.11, metavar="METRES")
    parser.add_argument("--out", type=Path, default=Path("out/bench/bake_room/room.blend"))
    args = parser.parse_args(argv)
    scene = room()
    near_bias.subdivide(scene, args.edge)
    corners = sum(len(o.data.loops) for o in scene.objects if o.type == "MESH")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    ms.save(args.out)
    print(f"wrote {args.out}: {corners} corners (edges ≤ {args.edge} m)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
