"""What Goral gave up with scipy: its two jobs done by scipy and by what replaced it, side by side.

Usage::

    .venv/bin/python -P bench/scipy_free.py [--lu-sizes 2000 4000 6000] [--rows 30000] [--repeats 3]
        [--out docs/results/scipy_free.json]

1. F·X of a sparse row block, the sparse method's product (a Jacobi sweep, the gather):
   scipy's ``csr_array @ X`` on the float64 copy of the values, as core/sparse.py had it,
   against ``core.kernels.rows_product`` (numba) on the float32 values. A block of
   ``--rows`` rows, 256 entries a row (medium's rays) over as many columns; X (n, 3).
   Time: best of ``--repeats``; memory: tracemalloc's peak during the call; and whether
   the two give the same bits.
2. One band's LU solve of a dense (I − ρF)·B = E, the dense method's: scipy's
   ``lu_factor(overwrite_a=True)`` + ``lu_solve`` + ``dgecon``, as core/solvers.py had it,
   against ``np.linalg.solve`` with the ones column that gives the condition number.
   Each size runs in a fresh process, one BLAS thread (as bakes run it); memory: the
   resident high-water mark's rise during the solve (Linux ``clear_refs``), which sees
   LAPACK's own copies.

Needs scipy, which only the development environment has (requirements.lock).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT.parent))

LU_CHILD = r"""
import json, sys, time
import numpy as np
from threadpoolctl import threadpool_limits
how, n = sys.argv[1], int(sys.argv[2])

def status(key):
    with open("/proc/self/status") as lines:
        return next(int(line.split()[1]) * 1024 for line in lines if line.startswith(key))

rng = np.random.default_rng(0)
F = rng.random((n, n), dtype=np.float32)
F /= F.sum(axis=1, keepdims=True) * np.float32(1.05)        # rows of a scene where 5 % escapes
rho = rng.uniform(0.2, 0.9, n)
system = -rho[:, None] * F
system[np.diag_indices(n)] += 1.0
emitted = rng.random(n)
del F
if how == "scipy":
    from scipy.linalg import lapack, lu_factor, lu_solve
else:
    from goral.core.solvers import lu_solve_system
with open("/proc/self/clear_refs", "w") as reset:
    reset.write("5")
start = status("VmRSS")
with threadpool_limits(limits=1, user_api="blas"):
    clock = time.perf_counter()
    if how == "scipy":
        norm = max(float(np.abs(system[lo:lo + 128]).sum(axis=1).max()) for lo in range(0, n, 128))
        factors = lu_factor(system.T, overwrite_a=True, check_finite=False)
        lapack.dgecon(factors[0], norm, norm="1")
        B = lu_solve(factors, emitted, trans=1, check_finite=False)
    else:
        B = lu_solve_system(system, emitted)
    seconds = time.perf_counter() - clock
print(json.dumps({"seconds": seconds, "peak_above_system": status("VmHWM") - start,
                  "system_bytes": n * n * 8, "checksum": float(B.sum())}))
"""


def sparse_product(rows: int, repeats: int) -> dict:
    from scipy.sparse import csr_array

    from goral.core import kernels

    rng = np.random.default_rng(1)
    per_row = 256
    indptr = np.arange(0, rows * per_row + 1, per_row, dtype=np.int64)
    indices = rng.integers(0, rows, rows * per_row).astype(np.int32)
    values = rng.random(rows * per_row, dtype=np.float32) / per_row
    vectors = rng.random((rows, 3))

    def with_scipy():
        return np.asarray(csr_array((values.astype(np.float64), indices, indptr), shape=(rows, rows)) @ vectors)

    def with_numba():
        return kernels.rows_product(indptr, indices, values, vectors)

    found = {}
    with_numba()                                                   # compiled (or loaded) first
    for name, product in (("scipy", with_scipy), ("numba", with_numba)):
        times = []
        for _ in range(repeats):
            clock = time.perf_counter()
            result = product()
            times.append(time.perf_counter() - clock)
        tracemalloc.start()
        product()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        found[name] = {"seconds": min(times), "peak_bytes": peak, "result": result}
    same = bool(np.array_equal(found["scipy"].pop("result"), found["numba"].pop("result")))
    return {"rows": rows, "entries_per_row": per_row, "same_bits": same, **found}


def lu(size: int) -> dict:
    found = {}
    for how in ("scipy", "numpy"):
        done = subprocess.run([sys.executable, "-P", "-c", LU_CHILD, how, str(size)], capture_output=True,
                              text=True, check=True, env={"PYTHONPATH": str(ROOT.parent), "PATH": "/usr/bin"})
        found[how] = json.loads(done.stdout.strip().splitlines()[-1])
    return {"n": size, **found}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lu-sizes", type=int, nargs="+", default=[2000, 4000, 6000])
    parser.add_argument("--rows", type=int, default=30000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "scipy_free.json")
    args = parser.parse_args(argv)
    results = {"command": shlex.join(["bench/scipy_free.py", *sys.argv[1:]]), "product": sparse_product(
        args.rows, args.repeats), "lu": [lu(size) for size in args.lu_sizes]}
    p = results["product"]
    print(f"F·X, {p['rows']} rows × {p['entries_per_row']}: scipy {p['scipy']['seconds'] * 1e3:.1f} ms, "
          f"{p['scipy']['peak_bytes'] / 2 ** 20:.1f} MiB; numba {p['numba']['seconds'] * 1e3:.1f} ms, "
          f"{p['numba']['peak_bytes'] / 2 ** 20:.1f} MiB; same bits: {p['same_bits']}")
    for row in results["lu"]:
        s, n = row["scipy"], row["numpy"]
        print(f"LU n={row['n']} (system {s['system_bytes'] / 2 ** 20:.0f} MiB): scipy {s['seconds']:.2f} s, "
              f"+{s['peak_above_system'] / 2 ** 20:.0f} MiB; numpy {n['seconds']:.2f} s, "
              f"+{n['peak_above_system'] / 2 ** 20:.0f} MiB; time ratio {n['seconds'] / s['seconds']:.2f}")
    args.out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
