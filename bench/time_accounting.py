"""Where a whole `python -m goral bake` command's time goes, and whether the local farm pays.

Usage::

    .venv/bin/python bench/time_accounting.py [--scene sample_scenes/everyday_room.blend] [--cuts 13]
        [--runs 3] [--quality medium] [--out docs/results/time_accounting.json]

The scene's meshes are cut ``--cuts`` times per edge (as bench/cycles_bake_compare.py does,
so the corners carry the light) and saved once. Then, in turn (A B A B …, so a drift of the
machine's speed touches both alike), ``--runs`` times each:

- A: ``python -m goral bake SCENE -o OUT --report R.json --no-cache --quiet`` (the default
  runner: jobs here, a local farm where it measures that one pays);
- B: the same with ``--workers 0`` (every job in the bake's own process).

Each run's wall time is measured from outside (process start to exit), beside the report's
stages; "covered" is the stages' sum over that wall time. The ratio A/B is taken pair by pair.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import bpy

sys.path.insert(0, str(Path(__file__).resolve().parent))
import cycles_bake_compare  # noqa: E402
import record  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def prepare(scene_path: Path, cuts: int, folder: Path) -> tuple[Path, int]:
    """The scene with every mesh cut ``cuts`` times, saved in ``folder``; its corner count."""
    bpy.ops.wm.open_mainfile(filepath=str(scene_path), load_ui=False)
    scene = bpy.context.scene
    cycles_bake_compare.subdivide(scene, cuts, emitters_too=False)
    corners = sum(len(o.data.loops) for o in cycles_bake_compare.mesh_objects(scene))
    path = folder / f"{scene_path.stem}_cut{cuts}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path, corners


def bake(scene: Path, folder: Path, quality: str, extra: list[str]) -> dict:
    report = folder / "report.json"
    command = [sys.executable, "-m", "goral", "bake", str(scene), "-o", str(folder / "out.blend"),
               "--report", str(report), "--quality", quality, "--no-cache", "--quiet", *extra]
    clock = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    wall = time.perf_counter() - clock
    if done.returncode != 0:
        raise SystemExit(f"bench: {' '.join(command)} failed: {done.stderr.strip()}")
    facts = json.loads(report.read_text())
    stages = facts["stages"]
    return {"wall": wall, "stages": stages, "covered": sum(stages.values()) / wall, "patches": facts["patches"],
            "farm": facts.get("farm"), "passes": len(facts.get("passes", []))}


def median(runs: list[dict], key) -> float:
    return statistics.median(key(run) for run in runs)


def summary(runs: dict, corners: int) -> str:
    names = [s for s in runs["A"][0]["stages"] if s != "render"]     # no camera render here
    lines = [f"{corners:,} corners, {runs['A'][0]['patches']:,} patches (last pass)", "",
             "| runner | wall s | stages s | covered | " + " | ".join(s.replace("_", " ") for s in names) + " |",
             "|---|" + "---:|" * (3 + len(names))]
    for name, label in (("A", "default (farm where it pays)"), ("B", "--workers 0")):
        mine = runs[name]
        stages = [median(mine, lambda r, s=s: r["stages"][s]) for s in names]
        lines.append(f"| {label} | {median(mine, lambda r: r['wall']):.2f} | "
                     f"{median(mine, lambda r: sum(r['stages'].values())):.2f} | "
                     f"{median(mine, lambda r: r['covered']):.0%} | " + " | ".join(f"{s:.2f}" for s in stages) + " |")
    ratios = [a["wall"] / b["wall"] for a, b in zip(runs["A"], runs["B"])]
    lines += ["", f"wall A/B pair by pair: {', '.join(f'{r:.3f}' for r in ratios)} "
              f"(median {statistics.median(ratios):.3f})",
              f"farm decisions (A, first run): {runs['A'][0]['farm']}"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", type=Path, default=ROOT / "sample_scenes" / "everyday_room.blend")
    parser.add_argument("--cuts", type=int, default=13)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--quality", default="medium")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="goral-time-") as temporary:
        folder = Path(temporary)
        scene, corners = prepare(args.scene, args.cuts, folder)
        runs = {"A": [], "B": []}
        for _ in range(args.runs):
            runs["A"].append(bake(scene, folder, args.quality, []))
            runs["B"].append(bake(scene, folder, args.quality, ["--workers", "0"]))
    text = summary(runs, corners)
    print(text)
    record.write(args.out, "time_accounting.py", argv, corners=corners, runs=runs, summary=text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
