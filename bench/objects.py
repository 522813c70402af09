"""Every object's mean against Cycles, at a preset, over the scene tests' materials and lights.

Usage::

    .venv/bin/python -P bench/objects.py [--quality medium] [--samples 2048] [--resolution 128x96]
        [--setups "light: spot cone blend" ...] [--seed 1] [--out out/bench/objects]

The scenes are ``tests/scenes/test_against_cycles.py``'s ``SETUPS`` (its open room of
Principled greys, a red wall and a block, under each of its lights, and each of its
materials on the block under the point lamp; Lambert, against Cycles' render), its living
room, and the sample scenes of default materials (against Cycles' diffuse part, as the
tests compare them). Each is baked by ``python -m goral bake
SCENE --quality Q --render goral.exr --no-cache`` as a user runs it, and rendered by Cycles
through ``tests/scenes/cycles_reference.py`` at ``--samples`` with ``--seed``. An object's
mean is over its interior pixels (the object-index mask eroded by one pixel) in both
images; its error is the test's: per band, relative to the larger of Cycles' band and a
tenth of its brightest band. The tests hold these at their own flags and 128 samples; this
is the issue's target as stated: the preset, against a long reference.

Writes ``--out``/results.json: per set-up and object, Cycles' and Goral's means and the errors.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

import bpy  # noqa: F401  (Blender first: the test module builds scenes with it)
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "scenes"))
sys.path.insert(0, str(ROOT / "bench"))
import blends  # noqa: E402
import cycles_compare as cc  # noqa: E402
import cycles_reference as cr  # noqa: E402
import test_against_cycles as scenes  # noqa: E402


def goral_image(source: Path, out: Path, quality: str, resolution: tuple[int, int]) -> tuple[np.ndarray, float]:
    image = out / "goral.exr"
    started = time.perf_counter()
    done = blends.bake(source, "-o", out / "baked.blend", "--render", image, "--quality", quality,
                       "--resolution", "x".join(map(str, resolution)), "--no-cache", "--quiet")
    if done.returncode != 0:
        raise SystemExit(f"bench/objects.py: Goral failed on {source}:\n{done.stderr}")
    return scenes.read_exr(image), time.perf_counter() - started


def lit_room(setup: str):
    build, light = scenes.SETUPS[setup]
    light(build())


def sample_scene(name: str):
    bpy.ops.wm.open_mainfile(filepath=str(blends.SAMPLES / name), load_ui=False)


# The scenes of default (glossy) materials, against the diffuse part of Cycles' render.
WHOLE_SCENES = {"scene: living room": scenes.living_room,
                "scene: everyday room": lambda: sample_scene("everyday_room.blend"),
                "scene: painted low-poly": lambda: sample_scene("painted_lowpoly.blend"),
                "scene: node room": lambda: sample_scene("node_room.blend"),
                "scene: furnished room": lambda: sample_scene("furnished_room.blend"),
                "scene: still life": lambda: sample_scene("still_life.blend")}
SETUPS = {**{name: lambda name=name: lit_room(name) for name in scenes.SETUPS}, **WHOLE_SCENES}


def measure(setup: str, out: Path, args) -> dict:
    SETUPS[setup]()
    out.mkdir(parents=True, exist_ok=True)
    source = blends.save(out / "scene.blend")
    goral, seconds = goral_image(source, out, args.quality, args.resolution)
    bpy.ops.wm.open_mainfile(filepath=str(source), load_ui=False)
    scene = cr.configure_reference(bpy.context.scene, samples=args.samples, resolution=args.resolution,
                                   glossy_bounces=64, seed=args.seed)
    passes = cr.diffuse_part(scene) if setup in WHOLE_SCENES else cr.render_passes(scene)
    cycles = cr.per_object_mean(passes["radiance"], passes["object_index"], passes["names"])
    if setup in WHOLE_SCENES:              # as the tests: a lamp panel is compared by the lit set-ups
        for name in cc.emitter_names(passes["names"]):
            cycles.pop(name, None)
    ours = cr.per_object_mean(goral, passes["object_index"], passes["names"])
    objects = {name: {"cycles": cycles[name], "goral": ours[name],
                      "error": scenes.relative_error(ours[name], cycles[name]).tolist()} for name in cycles}
    return {"goral_seconds": seconds, "objects": objects}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quality", default="medium")
    parser.add_argument("--samples", type=int, default=2048)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--resolution", type=lambda s: tuple(map(int, s.split("x"))), default=(128, 96),
                        metavar="WxH")
    parser.add_argument("--setups", nargs="+", choices=list(SETUPS), default=list(SETUPS))
    parser.add_argument("--out", type=Path, default=Path("out/bench/objects"))
    args = parser.parse_args(argv)

    results = {"command": shlex.join([sys.executable, *sys.argv]), "setups": {}}
    for n, setup in enumerate(args.setups):
        results["setups"][setup] = found = measure(setup, args.out / f"{n:02d}", args)
        worst = max(found["objects"].items(), key=lambda item: max(item[1]["error"]))
        print(f"{setup:<36} worst {worst[0]:<10} "
              f"{' '.join(f'{100 * (g / c - 1):+6.2f}' for g, c in zip(worst[1]['goral'], worst[1]['cycles']))} %"
              f"  (max {100 * max(worst[1]['error']):.2f} %, Goral {found['goral_seconds']:.1f} s)", flush=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    errors = [max(o["error"]) for s in results["setups"].values() for o in s["objects"].values()]
    print(f"{len(errors)} objects: {sum(e <= 0.02 for e in errors)} within 2 %, worst {100 * max(errors):.2f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
