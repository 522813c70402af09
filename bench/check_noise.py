"""Bake-to-bake noise of what `goral check` measures: sample scenes baked at several seeds
by `goral bake`, every pair of bakes compared as a check compares a bake with its baseline.
The largest change per quality is what the default tolerances (core/check/tolerances.py)
must sit above; docs/ci.md ("Default tolerances") has the figures.

    .venv/bin/python bench/check_noise.py --out docs/results/check_noise.json
    .venv/bin/python bench/check_noise.py --qualities medium --resolution 128x96 \\
        --out docs/results/check_noise_128x96.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import record
from goral.core.check import baseline, drift, tolerances

SAMPLES = Path(__file__).resolve().parents[1] / "sample_scenes"


def bake(scene: Path, quality: str, resolution: str, seed: int, folder: Path) -> tuple[dict, np.ndarray, dict]:
    """One `goral bake` (jobs in its own process): objects' mean radiance, the render, the report."""
    report, render = folder / f"{seed}.json", folder / f"{seed}.exr"
    subprocess.run([sys.executable, "-P", "-m", "goral", "bake", str(scene), "-o", str(folder / f"{seed}.blend"),
                    "--quality", quality, "--resolution", resolution, "--seed", str(seed), "--render", str(render),
                    "--report", str(report), "--no-cache", "--workers", "0", "--quiet"], check=True)
    found = json.loads(report.read_text())
    objects = {name: np.asarray(values["mean_radiance"], float) for name, values in found["objects"].items()}
    return objects, baseline.read_exr(render), found


def largest(scene: Path, quality: str, resolution: str, seeds: int) -> dict:
    """The largest change between any two of the seeds' bakes, of each measure."""
    with tempfile.TemporaryDirectory(prefix="goral-noise-") as folder:
        clock = time.perf_counter()
        bakes = [bake(scene, quality, resolution, seed, Path(folder)) for seed in range(seeds)]
        seconds = (time.perf_counter() - clock) / seeds
    worst = {"objects": (0.0, None), "pixels": (0.0, None), "blocks": (0.0, None)}
    limits = tolerances.Tolerances().resolved(quality)
    for (a, b) in itertools.combinations(range(seeds), 2):
        measures = drift.compare_objects(bakes[a][0], bakes[b][0], limits)
        measures += drift.compare_renders(bakes[a][1], bakes[b][1], limits)[0]
        for m in measures:
            key = "objects" if m.test != drift.RENDER else m.band
            if abs(m.change) > worst[key][0]:
                where = f"{m.test} {m.band}" if key == "objects" else ""
                worst[key] = (abs(m.change), f"seeds {a} and {b}" + (f", {where}" if where else ""))
    return {"patches": sorted({found["patches"] for _, _, found in bakes}), "seconds_per_bake": round(seconds, 2),
            "sigma": spread(bakes),
            **{key: {"largest": value, "where": where} for key, (value, where) in worst.items()}}


def spread(bakes: list) -> dict:
    """The noisiest object band: its standard deviation across the seeds, as a fraction of
    its mean (two seeds then differ by √2 times that, one standard deviation)."""
    names = list(bakes[0][0])
    values = np.array([[objects[name] for name in names] for objects, _, _ in bakes])      # (seeds, objects, 3)
    relative = values.std(axis=0, ddof=1) / np.maximum(np.abs(values.mean(axis=0)), 1e-300)
    index = np.unravel_index(np.argmax(relative), relative.shape)
    return {"largest": float(relative[index]), "where": f"{names[index[0]]} {drift.BANDS[index[1]]}"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=["cornell_box", "everyday_room"],
                        help="sample scenes by name, or any .blend by its path (default: %(default)s)")
    parser.add_argument("--qualities", nargs="+", default=["draft", "medium", "high"])
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0 … N-1 (default: %(default)s)")
    parser.add_argument("--resolution", default="64x48")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    found: dict = {}
    for quality, name in itertools.product(args.qualities, args.scenes):
        scene = Path(name) if name.endswith(".blend") else SAMPLES / f"{name}.blend"
        result = largest(scene, quality, args.resolution, args.seeds)
        found.setdefault(quality, {})[name] = result
        print(f"{quality:6} {name:14} " + ", ".join(f"{key} {100 * result[key]['largest']:.2f} %"
                                                   for key in ("objects", "pixels", "blocks"))
              + f" (worst object: {result['objects']['where']}; "
              f"noisiest band σ {100 * result['sigma']['largest']:.2f} % "
              f"{result['sigma']['where']}; {result['seconds_per_bake']} s a bake)", flush=True)
    summary = {}
    for quality, scenes in found.items():
        default = tolerances.DEFAULTS[quality]
        summary[quality] = {key: max(s[key]["largest"] for s in scenes.values())
                            for key in ("objects", "pixels", "blocks")}
        print(f"{quality}: " + "; ".join(f"{key} largest {100 * value:.2f} %, "
                                         f"default {100 * getattr(default, key):g} % "
                                         f"({getattr(default, key) / max(value, 1e-12):.1f}×)"
                                         for key, value in summary[quality].items()))
    record.write(args.out, "check_noise.py", argv, resolution=args.resolution, seeds=args.seeds,
                 summary=summary, scenes=found)
    return 0


if __name__ == "__main__":
    sys.exit(main())
