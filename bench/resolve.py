"""Benchmark of a re-solve: a changed colour to new corner colours, with F and the gather kept.

Bakes the Cornell box (arrays, in this process, the medium preset's 256 rays per patch and
256 gather rays per node) at each patch size, then changes the paint of every wall and the
lamp's strength and bakes again with ``reuse=`` the first bake: no form-factor or gather
ray is cast. After a colour change the direct light is kept too (the lights are the same)
and only the Jacobi solve and the gather's product are redone; after a lamp change its
shadow rays are cast again. All are timed side by side in one run, three times each; the
table quotes medians.

    .venv/bin/python bench/resolve.py --out out/bench/resolve
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

from goral.core import samples
from goral.core.bake import BakeSettings, bake
from goral.core.formfactors import FormFactorSettings

ROOT = Path(__file__).resolve().parent.parent
SIZES = (0.0141, 0.0042)   # ~10k and ~110k patches


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "bench" / "resolve")
    parser.add_argument("--sizes", type=float, nargs="+", default=SIZES)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    scene = samples.cornell_box()
    edits = {"colours": dataclasses.replace(scene, rho=scene.rho[:, ::-1].copy()),
             "colours and lamp": dataclasses.replace(scene, rho=scene.rho[:, ::-1].copy(),
                                                     emission=1.5 * scene.emission)}
    rows = []
    for size in args.sizes:
        settings = BakeSettings(patch_size=size, method="sparse", tolerance=1e-4, gather_rays=256,
                                form_factors=FormFactorSettings(rays=256))
        bakes, resolves, stages = [], {name: [] for name in edits}, {}
        for _ in range(args.repeats):
            clock = time.perf_counter()
            first = bake(scene, settings)
            bakes.append(time.perf_counter() - clock)
            for name, edited in edits.items():
                clock = time.perf_counter()
                again = bake(edited, settings, reuse=first)
                resolves[name].append(time.perf_counter() - clock)
                stages[name] = again.seconds
                assert again.cache_status == "reused"
        row = {"patch_size": size, "patches": len(first.patches), "nodes": len(first.gather.frames),
               "bake_seconds": bakes, "resolve_seconds": resolves, "resolve_stages": stages,
               "ratio": {name: statistics.median(t) / statistics.median(bakes) for name, t in resolves.items()}}
        rows.append(row)
        print(f"{row['patches']:>8} patches: bake {statistics.median(bakes):6.2f} s", flush=True)
        for name, times in resolves.items():
            print(f"    re-solve after {name:<17} {statistics.median(times):6.3f} s ({100 * row['ratio'][name]:.1f} %), "
                  f"stages { {k: round(v, 3) for k, v in stages[name].items()} }", flush=True)
    (args.out / "resolve.json").write_text(json.dumps({"argv": sys.argv, "runs": rows}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
