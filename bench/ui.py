"""Benchmark of the add-on as an artist uses it, through its operators (issue 7's targets).

- re-solve: the Cornell box at ~10k patches, baked, a colour changed, then Re-solve (form
  factors in memory): seconds from the click to colours applied, split into the scene's
  export, the engine and the write-back (both on Blender's main thread but the engine);
- cancel: Esc in the middle of the form factors to every job stopped, in Blender and on a
  2-worker local farm;
- main-thread stall: during a modal bake, the longest time Blender's main thread is held
  by Goral (the start with its export, each timer step, the end with its write-back), on
  the Cornell box and on the furnished room (17k faces).

    .venv/bin/python bench/ui.py --out out/bench/ui
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import bpy

import goral
from goral.addon import job, operators

ROOT = Path(__file__).resolve().parent.parent


class Operator(SimpleNamespace):
    """The operator instance Blender would make, for driving the modal bake by hand."""

    def __init__(self):
        super().__init__(reports=[], _timer=None)

    def report(self, kinds, message):
        self.reports.append(message)


def open_cornell(folder: Path, patch_size: float) -> bpy.types.Scene:
    """The sample Cornell box at the Medium preset and this patch size, form-factor cache
    off (every bake computes them, as the first bake of a scene does)."""
    path = folder / "cornell_box.blend"
    shutil.copy(ROOT / "sample_scenes" / "cornell_box.blend", path)
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    scene = bpy.context.scene
    scene.goral.quality, scene.goral.patch_size, scene.goral.use_cache = "MEDIUM", patch_size, False
    return scene


def timed(module, name: str, log: list):
    """Wraps module.name so each call's seconds go to log."""
    original = getattr(module, name)

    def wrapper(*args, **kwargs):
        clock = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            log.append(time.perf_counter() - clock)
    setattr(module, name, wrapper)
    return original


def resolve(folder: Path, patch_size: float, repeats: int) -> dict:
    scene = open_cornell(folder, patch_size)
    clock = time.perf_counter()
    bpy.ops.goral.bake()
    bake_seconds = time.perf_counter() - clock
    patches = len(job.last.result.patches)
    white = bpy.data.materials["White"].node_tree.nodes["Principled BSDF"].inputs["Base Color"]
    totals, prepares, applies = [], [], []
    originals = (timed(job, "prepare", prepares), timed(job, "apply", applies))
    try:
        for repeat in range(repeats):
            white.default_value = (0.3 + 0.1 * repeat, 0.3, 0.3, 1.0)
            clock = time.perf_counter()
            assert bpy.ops.goral.resolve() == {"FINISHED"}
            totals.append(time.perf_counter() - clock)
            assert job.last.result.cache_status == "reused"
    finally:
        job.prepare, job.apply = originals
    del scene
    return {"patches": patches, "bake_seconds": bake_seconds, "resolve_seconds": totals,
            "export_seconds": prepares, "writeback_seconds": applies,
            "engine_seconds": [t - p - a for t, p, a in zip(totals, prepares, applies)],
            "median": statistics.median(totals)}


def modal_bake(cancel_after_form_factors: bool) -> dict:
    """One modal bake driven as Blender's timer would; the main thread's longest hold and,
    when cancelled, Esc to the end of every job."""
    operator, steps = Operator(), []
    clock = time.perf_counter()
    assert operators.start(operator, bpy.context), operator.reports
    steps.append(("start", time.perf_counter() - clock))
    cancel = None
    while True:
        work = job.running
        escape = (cancel_after_form_factors and work is not None and work.progress.stage == "form_factors"
                  and work.progress.done > 0)
        clock = time.perf_counter()
        outcome = operators.GORAL_OT_bake.modal(operator, bpy.context,
                                                SimpleNamespace(type="ESC" if escape else "TIMER"))
        spent = time.perf_counter() - clock
        if escape:
            cancel = spent
        steps.append(("step" if outcome == {"RUNNING_MODAL"} else "end", spent))
        if outcome != {"RUNNING_MODAL"}:
            break
        time.sleep(operators.POLL_SECONDS)
    holds = [s for kind, s in steps if kind != "end" or not cancel_after_form_factors]
    return {"outcome": sorted(outcome), "cancel_seconds": cancel, "steps": len(steps),
            "start_seconds": steps[0][1], "longest_step_seconds": max(s for k, s in steps if k == "step"),
            "end_seconds": steps[-1][1], "longest_hold_seconds": max(holds)}


def stall_on(folder: Path, source: Path) -> dict:
    """The modal bake of another sample scene at Draft, for the main thread's holds when
    export and write-back handle many faces."""
    path = folder / source.name
    shutil.copy(source, path)
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    bpy.context.scene.goral.quality, bpy.context.scene.goral.use_cache = "DRAFT", False
    return modal_bake(cancel_after_form_factors=False)


def cancel_on_farm(folder: Path, patch_size: float) -> dict:
    """Esc with the jobs on a 2-worker local farm; then whether the farm still runs any."""

    from goral.addon import preferences
    from goral.farm.local import LocalFarm

    goral.unregister()
    bpy.ops.preferences.addon_enable(module="goral")
    try:
        with LocalFarm(workers=2) as farm:
            open_cornell(folder, patch_size)
            prefs = preferences.get()
            prefs.farm, prefs.scheduler, prefs.tls_dir = "REMOTE", farm.address, str(farm.tls_dir)
            result = modal_bake(cancel_after_form_factors=True)
            with farm.client() as client:
                result["tasks_left"] = sum(len(t) for t in client.processing().values())
            prefs.farm = "HERE"
    finally:
        bpy.ops.preferences.addon_disable(module="goral")
        goral.register()
    return result


def local_workers(folder: Path, patch_size: float) -> dict:
    """Local Workers (issue 23): a 2-worker farm's start to its first job's result, and a
    ~6k-patch Medium bake of the Cornell box In Blender, with Local Workers (a farm only
    where it pays: here it does not) and with a farm forced for every stage (as before)."""
    from goral.addon import preferences
    from goral.core.bake import usable_cores
    from goral.farm.session import farm_runner

    starts = []
    for _ in range(3):
        clock = time.perf_counter()
        with farm_runner(workers=usable_cores(), memory_limit="1GiB") as run:
            run(abs, [(-1,)])
            starts.append(time.perf_counter() - clock)
    goral.unregister()
    bpy.ops.preferences.addon_enable(module="goral")
    seconds = {}
    try:
        prefs = preferences.get()
        kept = preferences.farm_options
        for name, farm, always in (("in_blender", "HERE", None), ("local_workers", "LOCAL", None),
                                   ("farm_every_stage", "LOCAL", True)):
            open_cornell(folder, patch_size)
            prefs.farm, prefs.local_workers, prefs.worker_memory = farm, 0, 1.0
            if always:
                preferences.farm_options = lambda context=None: {**kept(context), "farm_always": True}
            try:
                operator = Operator()
                clock = time.perf_counter()
                result = modal_bake(cancel_after_form_factors=False)
                seconds[name] = time.perf_counter() - clock
                assert result["outcome"] == ["FINISHED"], operator.reports
            finally:
                preferences.farm_options = kept
        patches = len(job.last.result.patches)
        prefs.farm = "HERE"
    finally:
        bpy.ops.preferences.addon_disable(module="goral")
        goral.register()
    return {"farm_start_to_first_job_seconds": starts, "patches": patches, "bake_seconds": seconds}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "bench" / "ui")
    parser.add_argument("--patch-size", type=float, default=0.0141, help="metres (0.0141: ~10k patches)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--local-workers", action="store_true",
                        help="measure Local Workers only (their start, and a ~6k-patch bake with and without)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    goral.register()
    results = {"command": " ".join([Path(sys.executable).name, *sys.argv]), "blender": bpy.app.version_string}
    if args.local_workers:
        with tempfile.TemporaryDirectory() as folder:
            results["local_workers"] = found = local_workers(Path(folder), 0.018)
        print(f"farm start to first job: {', '.join(f'{s:.2f}' for s in found['farm_start_to_first_job_seconds'])} s; "
              f"{found['patches']} patches: " + ", ".join(f"{k} {v:.1f} s" for k, v in found["bake_seconds"].items()))
        (args.out / "local_workers.json").write_text(json.dumps(results, indent=2) + "\n")
        goral.unregister()
        return 0
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        results["resolve"] = resolve(folder, args.patch_size, args.repeats)
        print(f"re-solve of {results['resolve']['patches']} patches: median {results['resolve']['median']:.3f} s "
              f"(bake {results['resolve']['bake_seconds']:.1f} s)", flush=True)
        open_cornell(folder, args.patch_size)
        results["modal"] = modal_bake(cancel_after_form_factors=False)
        print(f"modal bake: longest main-thread hold {results['modal']['longest_hold_seconds'] * 1e3:.0f} ms "
              f"(start {results['modal']['start_seconds'] * 1e3:.0f}, step "
              f"{results['modal']['longest_step_seconds'] * 1e3:.1f}, end {results['modal']['end_seconds'] * 1e3:.0f})",
              flush=True)
        results["modal_furnished_room"] = stall_on(folder, ROOT / "sample_scenes" / "furnished_room.blend")
        print(f"modal bake of the furnished room (17k faces): longest main-thread hold "
              f"{results['modal_furnished_room']['longest_hold_seconds'] * 1e3:.0f} ms (start "
              f"{results['modal_furnished_room']['start_seconds'] * 1e3:.0f}, end "
              f"{results['modal_furnished_room']['end_seconds'] * 1e3:.0f})", flush=True)
        open_cornell(folder, args.patch_size)
        results["cancel_here"] = modal_bake(cancel_after_form_factors=True)
        print(f"cancel in Blender: {results['cancel_here']['cancel_seconds']:.3f} s", flush=True)
        results["cancel_farm"] = cancel_on_farm(folder, args.patch_size)
        print(f"cancel on a 2-worker farm: {results['cancel_farm']['cancel_seconds']:.3f} s, "
              f"{results['cancel_farm']['tasks_left']} tasks left", flush=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    goral.unregister()
    return 0


if __name__ == "__main__":
    sys.exit(main())
