"""Benchmark of the light-transport methods side by side: time, memory of F, error.

The Cornell box (arrays, in this process) at ~1k and ~10k patches, by the dense method
(analytic and hemisphere form factors, LU) and the sparse one at 64, 256 and 1024 rays per
patch. The error of each is the area-weighted relative L1 difference of patch radiosity
from an oracle: dense analytic form factors with 3×3 points per patch at 1k, sparse with
16,384 rays per patch at 10k (no dense analytic F of 10k patches finishes in minutes
here), each solved to 1e-8. Every method runs twice, the table quotes the faster.

Then the ray throughput of the sparse form-factor stage and of the final gather's rows
against raw Embree on the very same rays: one single-threaded run of each with the
tracer's EmbreeScene replaced by bench/rays.py's recorder, which times every ``run``
call; the stage's rays/s over Embree's own rays/s inside those calls. The compiled
kernels are loaded and the BVH built before the clock starts.

    .venv/bin/python bench/methods.py --out out/bench/methods
    .venv/bin/python bench/methods.py --scenes --out out/bench/rays     # the throughput alone
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from goral.core import formfactors, gather, samples, sparse
from goral.core.bake import BakeSettings, bake
from goral.core.formfactors import FormFactorSettings
from goral.core.geometry import PatchGeometry
from goral.core.patches import subdivide
from goral.core.scene import check

from rays import RecordingScene

ROOT = Path(__file__).resolve().parent.parent
SCENES = {"1k": 0.0465, "10k": 0.0141}


def error(result, oracle) -> float:
    weight = oracle.patches.areas[:, None]
    return float((weight * np.abs(result.solution.radiosity - oracle.solution.radiosity)).sum()
                 / (weight * oracle.solution.radiosity).sum())


def matrix_bytes(result) -> int:
    return sum(block.nbytes for block in result.matrix.run.fetch(result.matrix.handles))


def variants(scene: str) -> dict[str, BakeSettings]:
    size = SCENES[scene]
    found = {f"sparse, {rays} rays": BakeSettings(size, method="sparse", tolerance=1e-6,
                                                  form_factors=FormFactorSettings(rays=rays))
             for rays in (64, 256, 1024)}
    found["dense, hemisphere 1024 rays"] = BakeSettings(size, method="dense", tolerance=1e-6,
                                                        form_factors=FormFactorSettings(method="hemisphere"))
    if scene == "1k":
        found["dense, analytic 2×2"] = BakeSettings(size, method="dense", tolerance=1e-6)
    return found


def oracle(scene: str):
    size = SCENES[scene]
    if scene == "1k":
        settings = BakeSettings(size, method="dense", tolerance=1e-8, form_factors=FormFactorSettings(samples=3))
    else:
        settings = BakeSettings(size, method="sparse", tolerance=1e-8,
                                form_factors=FormFactorSettings(rays=16384, seed=99))
    return bake(samples.cornell_box(), settings)


def throughput(size: float, rays: int = 256) -> dict:
    """Rays/s of the sparse rows and the gather's rows, stage against Embree's own calls."""
    patches = subdivide(check(samples.cornell_box()), size)
    found = {}
    for stage in ("sparse form factors", "gather rows"):
        geometry = PatchGeometry(patches)
        geometry.tracer._scene = recorder = RecordingScene(geometry.tracer._scene)
        geometry.tracer._scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))  # build the BVH
        settings = FormFactorSettings(method="hemisphere", rays=rays)
        sparse.compute_block(geometry, 0, 1, settings)             # load the compiled kernels first
        gather.gather_block(geometry, gather.node_frames(patches), 0, 1, rays, 0)
        recorder.seconds, recorder.calls = 0.0, []
        clock = time.perf_counter()
        if stage == "sparse form factors":
            cast = sum(sparse.compute_block(geometry, lo, hi, settings).rays
                       for lo, hi in formfactors.row_blocks(len(patches), settings))
        else:
            frames = gather.node_frames(patches)
            cast = sum(gather.gather_block(geometry, frames, lo, hi, rays, 0).rays
                       for lo, hi in gather.node_blocks(len(frames), rays))
        seconds = time.perf_counter() - clock
        found[stage] = {"patches": len(patches), "rays": cast, "seconds": seconds, "embree_seconds": recorder.seconds,
                        "stage_rays_per_second": cast / seconds, "embree_rays_per_second": cast / recorder.seconds,
                        "share_of_embree": recorder.seconds / seconds}
        print(f"{stage:<20} {len(patches)} patches: {cast / seconds / 1e6:5.2f} M rays/s, Embree alone "
              f"{cast / recorder.seconds / 1e6:5.2f} M rays/s: {100 * recorder.seconds / seconds:.0f} % of raw",
              flush=True)
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "bench" / "methods")
    parser.add_argument("--scenes", nargs="*", default=list(SCENES), choices=list(SCENES),
                        help="scenes of the method comparison; none for the ray throughput alone")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for scene in args.scenes:
        exact = oracle(scene)
        for name, settings in variants(scene).items():
            times = []
            for _ in range(2):
                clock = time.perf_counter()
                result = bake(samples.cornell_box(), settings)
                times.append(time.perf_counter() - clock)
            row = {"scene": scene, "patches": len(result.patches), "method": name, "seconds": min(times),
                   "runs": times, "stages": result.seconds, "matrix_bytes": matrix_bytes(result),
                   "error": error(result, exact), "iterations": result.solution.iterations}
            rows.append(row)
            print(f"{scene:>4} {row['patches']:>6} {name:<28} {row['seconds']:7.2f} s  F {row['matrix_bytes'] / 2**20:8.1f} MiB"
                  f"  error {100 * row['error']:5.2f} %", flush=True)
    rays = throughput(SCENES["10k"])
    (args.out / "methods.json").write_text(json.dumps({"argv": sys.argv, "runs": rows, "throughput": rays},
                                                      indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
