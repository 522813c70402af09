"""What a form-factor cache hit saves: the form-factor (and gather) stages of the same bake
computed (a miss, which also writes the cache) and read back (a hit: load and checksum).

    .venv/bin/python bench/cache.py --out docs/results/cache.json
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
from pathlib import Path

import record
from goral.core.bake import BakeSettings, bake
from goral.core.cache import FormFactorCache
from goral.core.samples import cornell_box

CASES = {"dense": BakeSettings(patch_size=0.04, method="dense", gather_rays=0),
         "sparse": BakeSettings(patch_size=0.02, method="sparse", gather_rays=64)}


def stages(result) -> dict:
    return {"form_factors": result.seconds["form_factors"], "gather": result.seconds["gather"],
            "total": sum(result.seconds.values()), "cache": result.cache_status, "patches": len(result.patches)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    found = {}
    for name, settings in CASES.items():
        runs = []
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as folder:
                cache = FormFactorCache(Path(folder))
                miss = stages(bake(cornell_box(), settings, cache=cache))
                hit = stages(bake(cornell_box(), settings, cache=cache))
                size = sum(p.stat().st_size for p in Path(folder).iterdir())
            assert miss["cache"] == "miss" and hit["cache"] == "hit"
            runs.append({"miss": miss, "hit": hit, "cache_bytes": size})
            print(f"{name} ({miss['patches']} patches): form factors {miss['form_factors']:.2f} s computed, "
                  f"{hit['form_factors']:.3f} s from the cache ({size / 2**20:.0f} MiB); gather "
                  f"{miss['gather']:.2f} → {hit['gather']:.2f} s; bake {miss['total']:.2f} → {hit['total']:.2f} s",
                  flush=True)
        saving = statistics.median(r["miss"]["form_factors"] / r["hit"]["form_factors"] for r in runs)
        print(f"{name}: a hit reads form factors {saving:.0f}× faster than computing them (median)")
        found[name] = runs
    record.write(args.out, "cache.py", argv, cases=found)
    return 0


if __name__ == "__main__":
    sys.exit(main())
