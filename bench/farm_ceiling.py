"""What two cores give without Dask: the same form-factor blocks in one plain process, then in two at once.

Run by the farm benchmark as a child (``python bench/farm_ceiling.py PATCH_SIZE METHOD RAYS
BLOCKS``): it builds the geometry and its Embree scene, prints ``ready``, waits for a
line on stdin, computes the blocks, and prints their compute seconds as JSON. Two
children started together and released by one line each are the ceiling any farm of
two one-thread workers can reach on this machine.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from goral.farm.services import ONE_THREAD


def child(patch_size: float, method: str, rays: int, blocks: list[int]) -> None:
    from goral.core import formfactors, samples
    from goral.core.formfactors import FormFactorSettings
    from goral.core.geometry import PatchGeometry
    from goral.core.patches import subdivide
    from goral.core.scene import check

    settings = FormFactorSettings(method=method, rays=rays)
    geometry = PatchGeometry(subdivide(check(samples.cornell_box()), patch_size))
    geometry.tracer  # Embree scene built before the clock starts
    bounds = formfactors.row_blocks(len(geometry.patches), settings)
    print("ready", flush=True)
    sys.stdin.readline()
    clock = time.perf_counter()
    for index in blocks:
        formfactors.compute_block(geometry, *bounds[index], settings)
    print(json.dumps({"seconds": time.perf_counter() - clock, "pid": os.getpid()}), flush=True)


def run_together(count: int, patch_size: float, method: str, rays: int, blocks: list[int]) -> list[float]:
    """Start ``count`` children on the same blocks, release them at once; their compute seconds."""
    command = [sys.executable, str(Path(__file__).resolve()), str(patch_size), method, str(rays),
               ",".join(map(str, blocks))]
    return [report["seconds"] for report in release_together(count, command)]


def release_together(count: int, command: list[str]) -> list[dict]:
    """``count`` one-thread children of ``command``, each printing ``ready`` then waiting for a
    line on stdin, released at once; the JSON line each prints when done."""
    children = [subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                 env={**os.environ, **ONE_THREAD}) for _ in range(count)]
    try:
        for process in children:
            if process.stdout.readline().strip() != "ready":
                raise RuntimeError("a child failed before it was ready")
        for process in children:
            process.stdin.write("go\n")
            process.stdin.flush()
        return [json.loads(process.stdout.readline()) for process in children]
    finally:
        for process in children:
            process.wait(timeout=600)


def measure(patch_size: float, method: str, rays: int, blocks: list[int], repeats: int) -> dict:
    """Alone and in pairs, alternately: per repetition, efficiency = alone / slower of the pair."""
    alone, pairs = [], []
    for _ in range(repeats):
        alone.append(run_together(1, patch_size, method, rays, blocks)[0])
        pairs.append(run_together(2, patch_size, method, rays, blocks))
    efficiency = [a / max(p) for a, p in zip(alone, pairs)]
    return {"blocks": blocks, "alone_seconds": alone, "pair_seconds": pairs, "efficiency": efficiency}


if __name__ == "__main__":
    size, kind, count, chosen = sys.argv[1:5]
    child(float(size), kind, int(count), [int(b) for b in chosen.split(",")])
