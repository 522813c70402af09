"""Peak memory of dense bakes by solver against the memory guard's estimate.

tracemalloc sees numpy's arrays (F, its blocks, the systems), which is what grows with
n²; Embree's scene and the interpreter itself are outside it and inside PATCH_BYTES and
FIXED_BYTES of core/methods.py.

    .venv/bin/python bench/memory.py --out docs/results/memory.json
"""

from __future__ import annotations

import argparse
import sys
import tracemalloc
from pathlib import Path

import record
from goral.core import methods
from goral.core.bake import BakeSettings, bake, usable_cores
from goral.core.formfactors import FormFactorSettings
from goral.core.samples import cornell_box

SOLVERS = ("lu", "jacobi", "gauss_seidel", "progressive")


def peak(solver: str, patch_size: float) -> dict:
    settings = BakeSettings(patch_size=patch_size, method="dense", solver=solver, gather_rays=0,
                            form_factors=FormFactorSettings(samples=1), tolerance=1e-4)
    tracemalloc.start()
    try:
        result = bake(cornell_box(), settings)
        _, highest = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    n = len(result.patches)
    estimated = methods.estimate("dense", n, settings.form_factors, 0, solver)
    return {"solver": solver, "patches": n, "peak_bytes": highest, "peak_per_entry": highest / n ** 2,
            "estimate_bytes": estimated, "estimate_over_peak": estimated / highest}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patch-sizes", type=float, nargs="+", default=[0.035, 0.022])
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    rows = []
    for solver in SOLVERS:
        for size in args.patch_sizes:
            row = peak(solver, size)
            rows.append(row)
            print(f"{solver:13} {row['patches']:6} patches: peak {row['peak_bytes'] / 2**20:7.1f} MiB "
                  f"({row['peak_per_entry']:5.2f} B/entry), estimate {row['estimate_bytes'] / 2**20:7.1f} MiB "
                  f"({row['estimate_over_peak']:.2f}×)", flush=True)
    record.write(args.out, "memory.py", argv, cores=usable_cores(), rows=rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
