"""Smoothness of Goral's renders of a Lambert Cornell box whose lamp is an Emission quad just under the ceiling.

Usage::

    .venv/bin/python -P bench/blotches.py [--scales 0.3 3 30] [--gaps-mm 0.1 10 20]
        [--resolution 128] [--reference-samples 2048] [--reference-seeds 1 2] [--quality medium]
        [--goral-args="--gather-rays 1024"] [--out out/bench/blotches] [--references DIR]
        [--measure-only]

Each scene is ``tests/scenes/lamp_boxes.py``'s: Cornell's measured box scaled to
``scale`` metres, Lambert walls, no backface culling, lit only by an Emission-only quad
(black, two-sided) ``gap`` millimetres under the ceiling. Such a lamp lights the ceiling
right above and round it with nearly its own radiance: a small, very bright surface that
passes its light on through a few rays, where blotches come from.

Cycles renders the reference (``tests/scenes/cycles_reference.py``, seed 1, 64 diffuse
bounces) once per scene and resolution; it is kept in ``--out`` (or ``--references``) and
reused, so a run of other code or settings against the same references takes minutes. With
two ``--reference-seeds`` the reference is their mean, and its own noise (half the two
renders' difference) is taken out of each error in quadrature: the figures in brackets. Goral bakes
with ``python -m goral bake --quality Q --render`` (``bench/cycles_compare.py``'s
``bake_goral``). The errors are ``bench/cycles_compare.py``'s: relative L1 per pixel and
on 8×8-pixel block means over the pixels that see lit geometry (the lamp and its 3×3
neighbourhood left out); each object's mean over its interior pixels, against Cycles';
and the smoothness measure, the block error once each object's pixels are scaled to
Cycles' mean (``evened``): what is left is the light's shape, blotches, not each object's
overall level. Writes results.json and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import bpy
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))   # run with -P: find bench/cycles_compare.py
import cycles_compare as cc  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


lamp_box = cc.load_scene_helper("lamp_boxes").lamp_box   # the scenes, tests/scenes/lamp_boxes.py


def object_errors(image, reference) -> dict[str, float]:
    """Each object's mean over its interior pixels (eroded by one), relative to Cycles', pooled bands."""
    ours = cc.cr.per_object_mean(image, reference["object_index"], reference["names"])
    theirs = cc.cr.per_object_mean(reference["radiance"], reference["object_index"], reference["names"])
    return {name: float(np.sum(ours[name]) / np.sum(theirs[name]) - 1) for name in theirs
            if name in ours and np.sum(theirs[name]) > 0 and name != "Lamp"}


def evened(image, reference) -> np.ndarray:
    """The image with each object's pixels scaled so its mean is Cycles': what is left of
    the block error is the light's shape (blotches), not each object's overall level."""
    image = np.array(image, np.float64)
    index = reference["object_index"]
    for name, error in object_errors(image, reference).items():
        number = next(k for k, v in reference["names"].items() if v == name)
        image[index == number] /= 1 + error
    return image


def run_scene(scale: float, gap_mm: float, args, out: Path) -> dict:
    name = f"box{scale:g}m_gap{gap_mm:g}mm_{args.resolution}px"
    folder = out / name
    folder.mkdir(parents=True, exist_ok=True)
    scene = lamp_box(scale, gap_mm / 1000, args.resolution)
    source = folder / "scene.blend"
    bpy.context.preferences.filepaths.save_version = 0
    bpy.ops.wm.save_as_mainfile(filepath=str(source), compress=True)
    renders = [_reference(args, (args.references or out) / name, folder, seed) for seed in args.reference_seeds]
    reference = dict(renders[0], radiance=np.mean([r["radiance"] for r in renders], axis=0))
    reference_seconds = sum(r["seconds"] for r in renders)
    mask = cc.lit_mask(reference, ["Lamp"])
    if args.measure_only:                      # the bake of an earlier run, measured again
        report = json.loads((folder / f"goral_{args.quality}_report.json").read_text())
        baked = {"wall_seconds": float("nan"), "patches": report["patches"], "stage_seconds": report["stages"],
                 "image": cc.read_exr(folder / f"goral_{args.quality}.exr")}
    else:
        baked = cc.bake_goral(source, args.quality, (args.resolution,) * 2, shlex.split(args.goral_args), folder)
    image = baked.pop("image", None)
    row = {"scene": name, "scale_m": scale, "gap_mm": gap_mm, "reference_seconds": reference_seconds,
           "wall_seconds": baked["wall_seconds"], "patches": baked.get("patches"),
           "stage_seconds": baked.get("stage_seconds")}
    if image is None:
        row["failure"] = baked.get("failure")
        return row
    row.update(cc.errors(image, reference["radiance"], mask, 8))
    if len(renders) == 2:
        # The two seeds' difference is √2 × one render's noise; their mean, the reference,
        # carries half the difference. Taken out in quadrature, what is left is Goral's.
        pair = cc.errors(renders[0]["radiance"], renders[1]["radiance"], mask, 8)
        row["reference_noise"] = {kind: value / 2 for kind, value in pair.items()}
        row["net"] = {kind: float(np.sqrt(max(row[kind] ** 2 - (value / 2) ** 2, 0.0))) for kind, value in pair.items()}
    row["objects"] = object_errors(image, reference)
    row["block_shape"] = cc.errors(evened(image, reference), reference["radiance"], mask, 8)["block"]
    row["worst_object"] = max(row["objects"].values(), key=abs)
    return row


def _reference(args, kept_in: Path, folder: Path, seed: int) -> dict:
    """Cycles' render of the scene open now at ``seed``: the one kept in ``kept_in`` if there,
    else rendered (its EXR in ``folder``) and kept."""
    suffix = "" if seed == 1 else f"_seed{seed}"          # seed 1's name is the one earlier runs kept
    path = kept_in / f"cycles_{args.reference_samples}{suffix}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.exists():
        stored = np.load(path, allow_pickle=True)
        return {"radiance": stored["radiance"], "object_index": stored["object_index"],
                "names": stored["names"].item(), "seconds": float(stored["seconds"])}
    passes, seconds = cc.render_cycles(bpy.context.scene, args.reference_samples, seed, (args.resolution,) * 2,
                                       cc.cr.DEFAULT_BOUNCES, args.threads, folder / f"cycles_reference{suffix}.exr")
    np.savez_compressed(path, radiance=passes["radiance"], object_index=passes["object_index"],
                        names=np.array(passes["names"], dtype=object), seconds=seconds)
    return {"radiance": passes["radiance"], "object_index": passes["object_index"], "names": passes["names"],
            "seconds": seconds}


def markdown(rows: list[dict]) -> str:
    lines = ["| scene | patches | seconds | per pixel (net) | 8×8 blocks (net) | blocks, means evened | worst object mean "
             "| objects |",
             "|---|---:|---:|---:|---:|---:|---:|---|"]
    for row in rows:
        if "failure" in row:
            lines.append(f"| {row['scene']} | | {row['wall_seconds']:.1f} | FAILED: {row['failure']} | | | | |")
            continue
        objects = ", ".join(f"{k} {100 * v:+.1f}" for k, v in sorted(row["objects"].items()))
        net = row.get("net")
        pixel, block = (f"{100 * row[k]:.2f} %" + (f" ({100 * net[k]:.2f} %)" if net else "") for k in ("pixel", "block"))
        lines.append(f"| {row['scene']} | {row['patches']} | {row['wall_seconds']:.1f} | "
                     f"{pixel} | {block} | {100 * row['block_shape']:.2f} % | "
                     f"{100 * row['worst_object']:+.2f} % | {objects} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", type=float, nargs="+", default=[0.3, 3.0, 30.0])
    parser.add_argument("--gaps-mm", type=float, nargs="+", default=[0.1, 10.0, 20.0])
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--reference-samples", type=int, default=2048)
    parser.add_argument("--reference-seeds", type=int, nargs="+", default=[1], choices=range(1, 1000),
                        metavar="SEED", help="Cycles seeds averaged into the reference; two also measure its noise")
    parser.add_argument("--quality", default="medium", choices=("draft", "medium", "high"))
    parser.add_argument("--goral-args", default="")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("out/bench/blotches"))
    parser.add_argument("--references", type=Path,
                        help="the folder of an earlier run whose Cycles references to use (and add to); default --out")
    parser.add_argument("--measure-only", action="store_true",
                        help="measure the images an earlier run left in --out again, without baking")
    args = parser.parse_args(argv)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    rows = []
    for scale in args.scales:
        for gap in args.gaps_mm:
            rows.append(run_scene(scale, gap, args, out))
            print(markdown(rows[-1:]).splitlines()[-1], flush=True)
    results = {"command": shlex.join([sys.executable, *sys.argv]), "quality": args.quality,
               "goral_args": args.goral_args, "resolution": args.resolution,
               "reference_samples": args.reference_samples, "reference_seeds": args.reference_seeds, "rows": rows,
               "seconds": time.perf_counter() - started}
    (out / "results.json").write_text(json.dumps(results, indent=2, default=str) + "\n")
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
