"""Side-by-side probes behind three farm settings: chunk sizes, Dask's background work, glibc's thresholds.

Usage: .venv/bin/python bench/farm_probes.py [--repeats 3] [--out out/bench]
Writes farm_probes.json to --out; docs/benchmarks.md ("What each change bought") quotes it.

- chunks: form-factor blocks in fresh one-thread processes, alone and two at once, with
  `formfactors.CHUNK` (analytic, 1k scene) or `RAY_CHUNK` (hemisphere, 10k scene, 512-row
  blocks) set to each size;
- quiet: a fresh 2-worker local farm's form-factor stage (1k) with Dask's profiler and 0.5 s
  system monitor as Dask ships them, and as `services.QUIET` sets them;
- malloc: a fresh process computing 12 blocks of the 1k scene, as started and after
  `services.keep_freed_memory()`;
- products: one F·B product job on a 256 × 10,000 block, converting `formfactors.PRODUCT_ROWS`
  rows to float64 at a time against the whole block at once.
Every probe alternates its variants, so each pair of timings is taken side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from farm_ceiling import release_together
from goral.farm.services import ONE_THREAD

CHILD = """
import json, sys, time
from goral.core import formfactors, samples
from goral.core.formfactors import FormFactorSettings
from goral.core.geometry import PatchGeometry
from goral.core.patches import subdivide
from goral.core.scene import check
from goral.farm.services import keep_freed_memory

spec = json.loads(sys.argv[1])
formfactors.CHUNK = spec.get("chunk", formfactors.CHUNK)
formfactors.RAY_CHUNK = spec.get("ray_chunk", formfactors.RAY_CHUNK)
if spec.get("keep_freed_memory"):
    keep_freed_memory()
settings = FormFactorSettings(method=spec["method"], block_rows=spec.get("block_rows"))
geometry = PatchGeometry(subdivide(check(samples.cornell_box()), spec["patch_size"]))
geometry.tracer
bounds = formfactors.row_blocks(len(geometry.patches), settings)[::spec["every"]][:spec["blocks"]]
print("ready", flush=True)
sys.stdin.readline()
clock = time.perf_counter()
for lo, hi in bounds:
    formfactors.compute_block(geometry, lo, hi, settings)
print(json.dumps({"seconds": time.perf_counter() - clock, "blocks": len(bounds)}), flush=True)
"""

ANALYTIC_1K = {"method": "analytic", "patch_size": 0.0465, "every": 4, "blocks": 8}
HEMISPHERE_10K = {"method": "hemisphere", "patch_size": 0.0141, "block_rows": 512, "every": 3, "blocks": 7}


def together(count: int, spec: dict) -> list[float]:
    """``count`` children on the same blocks, released at once; their compute seconds."""
    command = [sys.executable, "-P", "-c", CHILD, json.dumps(spec)]
    return [report["seconds"] for report in release_together(count, command)]


def chunks(repeats: int) -> dict:
    out = {}
    for label, base, field, sizes in (("analytic 1k", ANALYTIC_1K, "chunk", (1 << 13, 1 << 17)),
                                      ("hemisphere 10k", HEMISPHERE_10K, "ray_chunk", (1 << 14, 1 << 16, 1 << 21))):
        runs = {size: {"alone": [], "pair": []} for size in sizes}
        for _ in range(repeats):
            for size in sizes:
                spec = {**base, field: size}
                runs[size]["alone"].append(together(1, spec)[0])
                runs[size]["pair"].append(max(together(2, spec)))
        out[label] = {str(size): {**r, "efficiency": [a / p for a, p in zip(r["alone"], r["pair"])]}
                      for size, r in runs.items()}
        print(label, {size: round(statistics.median(r["alone"]), 3) for size, r in runs.items()}, flush=True)
    return out


# A scheduler or worker as `goral` runs them, with QUIET emptied for Dask's own defaults.
FARM_PROCESS = """
import sys
from pathlib import Path
from goral.farm import services
if sys.argv[1] == "dask defaults":
    services.QUIET = {}
if sys.argv[2] == "scheduler":
    services.run_scheduler(port=0, address_file=Path(sys.argv[3]), announce=lambda _: None)
else:
    services.run_worker(sys.argv[3], name=sys.argv[4], announce=lambda _: None)
"""


def quiet(repeats: int) -> dict:
    """The 1k form-factor stage on fresh 2-worker farms, Dask's defaults against QUIET."""
    import tempfile

    from goral.core import samples
    from goral.core.bake import cached_form_factors
    from goral.core.formfactors import FormFactorSettings
    from goral.core.geometry import PatchGeometry
    from goral.core.patches import subdivide
    from goral.core.scene import check
    from goral.farm.session import farm_runner

    patches = subdivide(check(samples.cornell_box()), ANALYTIC_1K["patch_size"])
    runs = {"dask defaults": [], "QUIET": []}
    for repeat in range(repeats):
        for name in (list(runs) if repeat % 2 == 0 else list(runs)[::-1]):
            with tempfile.TemporaryDirectory() as folder:
                address_file = Path(folder) / "address"
                spawn = lambda *a: subprocess.Popen([sys.executable, "-c", FARM_PROCESS, name, *a],
                                                    env={**os.environ, **ONE_THREAD},
                                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                processes = [spawn("scheduler", str(address_file))]
                try:
                    while not address_file.exists():
                        time.sleep(0.02)
                    address = address_file.read_text().strip()
                    processes += [spawn("worker", address, f"probe-{i}") for i in range(2)]
                    with farm_runner(scheduler=address) as run:
                        run.client.wait_for_workers(2, timeout=60)
                        clock = time.perf_counter()
                        matrix, *_ = cached_form_factors(PatchGeometry(patches), FormFactorSettings(), None, run)
                        runs[name].append(time.perf_counter() - clock)
                        matrix.release()
                finally:
                    for process in processes:
                        process.terminate()
                        process.wait(timeout=30)
    print("quiet", {k: round(statistics.median(v), 3) for k, v in runs.items()}, flush=True)
    return runs


def malloc(repeats: int) -> dict:
    spec = {**ANALYTIC_1K, "every": 1, "blocks": 12}
    runs = {"as started": [], "keep_freed_memory": []}
    for _ in range(repeats):
        for name in runs:
            seconds = together(1, {**spec, "keep_freed_memory": name == "keep_freed_memory"})[0]
            runs[name].append(seconds / spec["blocks"])
    print("malloc, s per job", {k: round(statistics.median(v), 4) for k, v in runs.items()}, flush=True)
    return runs


def products(repeats: int) -> dict:
    """Seconds of one block_product on a 10k-wide block, by rows converted at a time."""
    import numpy as np

    from goral.core import formfactors, matrix
    from goral.core.formfactors import FormFactorBlock

    rng = np.random.default_rng(0)
    block = FormFactorBlock(0, 256, rng.random((256, 10_000), dtype=np.float32), np.zeros(256, np.float32), 0)
    vectors = rng.random((10_000, 3))
    chosen, runs = formfactors.PRODUCT_ROWS, {}
    for _ in range(repeats):
        for rows in (chosen, 256):
            formfactors.PRODUCT_ROWS = rows
            matrix.block_product(vectors, block)  # warm
            clock = time.perf_counter()
            for _ in range(20):
                matrix.block_product(vectors, block)
            runs.setdefault(f"{rows} rows", []).append((time.perf_counter() - clock) / 20)
    formfactors.PRODUCT_ROWS = chosen
    print("products, ms", {k: round(1e3 * statistics.median(v), 3) for k, v in runs.items()}, flush=True)
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench"), help="directory for farm_probes.json")
    parser.add_argument("--repeats", type=int, default=3, help="alternations of each probe")
    args = parser.parse_args(argv)
    results = {"command": " ".join([os.path.relpath(sys.executable), *sys.argv]),
               "chunks": chunks(args.repeats), "quiet": quiet(args.repeats + 1), "malloc": malloc(args.repeats),
               "products": products(args.repeats)}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "farm_probes.json").write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
