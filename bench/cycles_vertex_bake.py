"""One Cycles vertex bake of a .blend, timed: Cycles' side of a side-by-side pair with Goral.

Usage::

    .venv/bin/python bench/cycles_vertex_bake.py SCENE.blend --samples N [--irradiance] [--threads 2]

Bakes DIFFUSE (DIRECT + INDIRECT, and COLOR unless ``--irradiance``) to a corner colour
attribute on every mesh, as bench/cycles_bake_compare.py does, and prints the bake call's
seconds. Run in turn with ``python -m goral bake`` under a whole-process timer, the pair's
ratio holds while the machine's speed drifts; the process's own start and the .blend's
read count against Cycles there (about a second), so the printed call time is given too.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import bpy  # first: Blender's own modules and the Cycles add-on come with it

import cycles_bake_compare as cbc


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene", type=Path)
    parser.add_argument("--samples", type=int, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--irradiance", action="store_true")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--bounces", type=int, default=cbc.cr.DEFAULT_BOUNCES)
    args = parser.parse_args(argv)
    bpy.ops.wm.open_mainfile(filepath=str(args.scene.resolve()), load_ui=False)
    meshes = cbc.mesh_objects(bpy.context.scene)
    cbc.bake_targets(meshes)
    _, seconds = cbc.bake_cycles(bpy.context.scene, meshes, "DIFFUSE", args.samples, args.seed, args)
    print(f"cycles bake {args.samples} samples: {seconds:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
