"""The Radiosity panel's estimate before a bake against the bake itself, on the sample scenes.

Usage: .venv/bin/python bench/preflight.py [--quality medium] [--out docs/results/preflight.json]

For each sample scene: the pre-flight's patches and seconds (addon/preflight.py, as the
panel computes them), then `python -m goral bake --workers 0 --report` at the same quality:
the patches it started from, the rays it cast and the seconds of its stages. The ratios
are what RAYS_PER_PASS and RAYS_PER_CORE_SECOND in addon/preflight.py are read from.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import bpy

import record
from goral.addon import preflight
from goral.core.bake import usable_cores

ROOT = Path(__file__).resolve().parents[1]
SCENES = ["cornell_box", "everyday_room", "still_life", "node_room", "painted_lowpoly", "furnished_room"]


def measure(name: str, quality: str, folder: Path) -> dict:
    source = ROOT / "sample_scenes" / f"{name}.blend"
    bpy.ops.wm.open_mainfile(filepath=str(source), load_ui=False)
    bpy.context.scene.goral.quality = quality.upper()
    preflight.forget()
    estimate = preflight.check(bpy.context)
    report = folder / f"{name}.json"
    done = subprocess.run([sys.executable, "-P", "-m", "goral", "bake", str(source), "-o", str(folder / f"{name}.blend"),
                           "--quality", quality, "--workers", "0", "--no-cache", "--quiet", "--report", str(report)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(done.stderr)
    baked = json.loads(report.read_text())
    stages = baked["stages"]
    preset = preflight.QUALITY[quality]
    per_pass = baked["rays"] / ((1 + preset["refine"]) * baked["elements"]["initial"]
                                * (preset["rays"] + preset["gather"]))
    besides_export = sum(seconds for stage, seconds in stages.items() if stage != "export")
    return {"scene": name, "estimated_patches": estimate.patches, "patches": baked["elements"]["initial"],
            "estimated_seconds": estimate.seconds, "seconds": sum(stages.values()), "export_seconds": stages["export"],
            "rays": baked["rays"], "rays_per_pass_over_ff_and_gather": per_pass,
            "rays_per_core_second": baked["rays"] / besides_export / usable_cores()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quality", default="medium", choices=sorted(preflight.QUALITY))
    parser.add_argument("--out", type=Path, help="write the results as JSON here")
    args = parser.parse_args(argv)
    bpy.ops.preferences.addon_enable(module="goral")
    results = []
    with tempfile.TemporaryDirectory() as folder:
        for name in SCENES:
            found = measure(name, args.quality, Path(folder))
            results.append(found)
            print(f"{name:16} patches {found['estimated_patches']:6d} estimated / {found['patches']:6d} "
                  f"({found['estimated_patches'] / found['patches']:.2f}); seconds {found['estimated_seconds']:5.1f} "
                  f"estimated / {found['seconds']:5.1f} (export {found['export_seconds']:.2f}); a pass cast "
                  f"{found['rays_per_pass_over_ff_and_gather']:.2f}× its form-factor and gather rays, "
                  f"{found['rays_per_core_second'] / 1e6:.2f} M rays per core-second", flush=True)
    record.write(args.out, "preflight.py", argv, cores=usable_cores(), results=results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
