"""Benchmark of a Cornell box bake: seconds per stage, and form-factor rays against raw Embree.

Usage: .venv/bin/python bench/run.py [--out out/bench] [--quick] [--repeats N]
Writes results.json and results.md to --out; docs/benchmarks.md explains the numbers.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import rays
import stages
from goral.core import samples
from goral.core.formfactors import FormFactorSettings
from goral.core.scene import check

# Baranoski & Garcia's parallel radiosity paper, Table 1: a 992-patch Cornell box on one
# workstation of the 1990s, rendered at 1152×900. Seconds.
PAPER = {"form_factors": 176 * 60 + 36, "solve": 35 * 60 + 56, "render": 4 * 60 + 43}
PAPER_PATCHES = 992

FULL = {"patches": PAPER_PATCHES, "resolution": (1152, 900), "repeats": 5}
QUICK = {"patches": 240, "resolution": (288, 225), "repeats": 2}


def machine() -> dict:
    """What the timings ran on: CPU, cores, libraries, thread settings, load, code version."""
    cpuinfo = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    field = lambda name: next(iter(re.findall(rf"^{name}\s*:\s*(.*)$", cpuinfo, re.M)), "unknown")
    blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
    return {
        "cpu": field("model name"),
        "cpu_mhz": field("cpu MHz"),
        "logical_cpus": os.cpu_count(),
        "usable_cpus": len(os.sched_getaffinity(0)),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "blas": f"{blas.get('name')} {blas.get('version')} ({blas.get('openblas configuration', '')})",
        "embreex": importlib.metadata.version("embreex"),
        "thread_env": {k: v for k, v in sorted(os.environ.items())
                       if re.search(r"THREAD|BLAS|OMP|MKL|NVPL|TBB", k)},
        "load_average_start": os.getloadavg(),
        "code_start": code_version(),
    }


def code_version() -> dict:
    """HEAD and the files changed beside it (bench/, docs/ aside): others commit while this runs."""
    git = lambda *args: subprocess.run(["git", *args], capture_output=True, text=True,
                                       cwd=Path(__file__).parent).stdout
    changed = [line[3:] for line in git("status", "--porcelain").splitlines()
               if not line[3:].startswith(("bench/", "docs/"))]
    return {"commit": git("rev-parse", "HEAD").strip(), "changed": changed}


def minutes(seconds: float) -> str:
    return f"{int(seconds // 60)} min {seconds % 60:.0f} s" if seconds >= 60 else f"{seconds:.3f} s"


def secs(seconds: float) -> str:
    """Four significant digits: stages here span 1 ms to 10 s."""
    return f"{seconds:.4g}"


def markdown(results: dict) -> str:
    """The run and machine, the stage table beside the paper, and the ray tables."""
    return "\n\n".join([run_text(results), stage_table(results), ray_tables(results["rays"])]) + "\n"


def run_text(results: dict) -> str:
    m = results["machine"]
    start, end = m["code_start"], m["code_end"]
    code = start["commit"][:10] + (f" with changes to {', '.join(start['changed'])}"
                                   if start["changed"] else "")
    if start != end:
        code += f" (changed during the run: {end['commit'][:10]} {', '.join(end['changed'])})"
    return (f"`{results['command']}` took {results['total_seconds']:.0f} s.\n\n"
            f"Machine: {m['cpu']} at {m['cpu_mhz']} MHz, {m['usable_cpus']} of "
            f"{m['logical_cpus']} CPUs usable; Python {m['python']}, numpy {m['numpy']} "
            f"({m['blas']}), embreex {m['embreex']}; thread variables {m['thread_env'] or 'none'}; "
            f"load average {m['load_average_start'][0]:.2f} at start, "
            f"{m['load_average_end'][0]:.2f} at end. Code: {code}.")


def stage_table(results: dict) -> str:
    scene = results["scene"]
    # The paper's figures only mean something beside a scene of the paper's size.
    comparable = abs(scene["patches"] - PAPER_PATCHES) <= 0.1 * PAPER_PATCHES
    lines = [f"Cornell box, {scene['patches']} patches (patch_size {scene['patch_size']} m); "
             f"seconds are median and min of {results['repeats']} runs."
             + ("" if comparable else " Too small a scene to set beside the paper."), "",
             "| stage | variant | median s | min s | paper (1990s) | paper / ours | notes |",
             "|---|---|---:|---:|---:|---:|---|"]
    for row in results["stages"]:
        s, paper = row["seconds"], PAPER.get(row["paper"]) if comparable else None
        theirs = minutes(paper) if paper else ""
        ratio = f"{paper / s['median']:,.0f}×" if paper else ""
        lines.append(f"| {row['stage']} | {row['variant']} | {secs(s['median'])} | "
                     f"{secs(s['min'])} | {theirs} | {ratio} | {row['detail']} |")
    return "\n".join(lines)


def ray_tables(ff: dict) -> str:
    lines = [f"Analytic form-factor stage vs the same {ff['rays']:,} rays cast straight through "
             f"embreex ({ff['segment_rays']:,} segments + {ff['sky_rays']:,} sky rays, "
             f"{ff['embree_calls']} run() calls; answers identical: {ff['same_answers']}).", "",
             "| | median s | min s | rays/s (median) | rays/s (best) |", "|---|---:|---:|---:|---:|"]
    for label, key in (("form-factor stage", "stage"), ("raw Embree, same rays", "raw")):
        s, rate = ff[f"{key}_seconds"], ff[f"{key}_rays_per_second"]
        lines.append(f"| {label} | {secs(s['median'])} | {secs(s['min'])} | "
                     f"{rate['median']:,.0f} | {rate['best']:,.0f} |")
    lines += ["", f"Stage / raw Embree, per repetition: median {ff['ratio']['median']:.1f}×, "
              f"min {ff['ratio']['min']:.1f}× (BVH build {ff['bvh_build_seconds'] * 1e3:.2f} ms, "
              "not in the raw time).", "",
              f"Where the stage's time goes (one instrumented run, "
              f"{secs(ff['instrumented_wall_seconds'])} s wall):", "",
              "| part | seconds | share |", "|---|---:|---:|"]
    lines += [f"| {'&emsp;' if p['inner'] else ''}{p['part']} | {secs(p['seconds'])} | "
              f"{100 * p['share']:.1f} % |" for p in ff["breakdown"]]
    lines += ["", f"{ff['point_to_polygon_evaluations']:,} point-to-polygon evaluations (n² × "
              f"samples²); {ff['segment_rays'] / ff['point_to_polygon_evaluations']:.0%} of them "
              "are non-zero and cast a visibility ray."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench"), help="directory for results")
    parser.add_argument("--quick", action="store_true", help="small scene and image, for smoke tests")
    parser.add_argument("--repeats", type=int, help="runs of each timing (default 5, quick 2)")
    args = parser.parse_args(argv)
    config = dict(QUICK if args.quick else FULL)
    config["repeats"] = args.repeats or config["repeats"]

    started = time.perf_counter()
    facts = machine()
    scene = samples.cornell_box()
    size, count, tried = stages.patch_size_for(check(scene), config["patches"])
    print(f"patch_size {size} m gives {count} patches (target {config['patches']})", flush=True)
    baked, rows = stages.measure(scene, size, config["resolution"], config["repeats"])
    ff = rays.measure(baked.patches, FormFactorSettings(), config["repeats"])
    rows.insert(1, stages.row("form factors", "analytic, default settings", ff["stage_seconds"],
                              "form_factors", f"{ff['rays']:,} rays; timed alternately with raw Embree"))
    facts["load_average_end"] = os.getloadavg()
    facts["code_end"] = code_version()

    results = {
        "command": shlex.join([os.path.relpath(sys.executable), *sys.argv]),
        "quick": args.quick,
        "repeats": config["repeats"],
        "machine": facts,
        "scene": {"patches": count, "patch_size": size, "target": config["patches"],
                  "sizes_tried": tried, "triangles": len(baked.geometry.triangles),
                  "resolution": config["resolution"]},
        "paper_seconds": PAPER,
        "bake_once_seconds": baked.seconds,
        "stages": rows,
        "rays": ff,
        "total_seconds": time.perf_counter() - started,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    table = markdown(results)
    (args.out / "results.md").write_text(table)
    print(table)
    print(f"{results['total_seconds']:.0f} s in all; wrote {args.out / 'results.json'} and results.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
