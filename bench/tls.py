"""What mutual TLS costs the local farm: the same bake on a 2-worker farm over TLS and
over plain TCP, alternating, each on a farm of its own started beforehand.

    .venv/bin/python bench/tls.py --out docs/results/tls.json
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import record
from goral.core.bake import BakeSettings, bake
from goral.core.samples import cornell_box
from goral.farm.local import LocalFarm
from goral.farm.session import farm_runner


def timed_bake(tls: bool, settings: BakeSettings) -> float:
    with LocalFarm(workers=2, tls=tls) as farm, farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
        run.client.wait_for_workers(2, timeout=60)
        clock = time.perf_counter()
        bake(cornell_box(), settings, run=run)
        return time.perf_counter() - clock


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--patch-size", type=float, default=0.03)
    parser.add_argument("--method", default="sparse")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    settings = BakeSettings(patch_size=args.patch_size, method=args.method)
    seconds = {"tls": [], "tcp": []}
    for _ in range(args.repeat):
        for kind in ("tls", "tcp"):
            seconds[kind].append(timed_bake(kind == "tls", settings))
            print(f"{kind}: {seconds[kind][-1]:.2f} s", flush=True)
    ratios = [a / b for a, b in zip(seconds["tls"], seconds["tcp"])]
    print(f"TLS / TCP: median {statistics.median(ratios):.3f} ({min(ratios):.3f}–{max(ratios):.3f})")
    record.write(args.out, "tls.py", argv, seconds=seconds, ratios=ratios)
    return 0


if __name__ == "__main__":
    sys.exit(main())
