"""Error against time for Cycles and Goral on one camera view, measured against a Cycles reference.

Usage::

    .venv/bin/python bench/cycles_compare.py [--scene sample_scenes/cornell_box.blend]
        [--resolution 320x240] [--samples 16 64 256 1024] [--reference-samples 2048]
        [--qualities draft medium high] [--goral-args="--method sparse"] [--out out/bench/cycles_compare]
        [--diffuse-part] [--denoised-samples 1 4 16] [--quick]

What runs:

- Cycles, in this process through ``tests/scenes/cycles_reference.py``
  (``configure_reference``: diffuse bounces, no denoiser, no adaptive sampling, no
  clamping, box filter of width 1), on ``--threads`` fixed threads: the reference at
  ``--reference-samples`` with seed 1, then each of ``--samples`` with seed 0, so a
  render does not share its first samples with the reference. A render's time is the
  ``render_passes`` call (scene sync, BVH, path tracing, writing and reading its EXR);
  the reference renders first, so Cycles' one-off start-up is not in any timed render.
- Goral, as ``python -m goral bake SCENE --render goral_Q.exr --quality Q --resolution WxH
  --no-cache --report ... -o <temporary>.blend --quiet`` plus ``--goral-args``, once per
  quality. Its time is the subprocess' wall time, Python and Blender start-up and the
  .blend load and save included; the report's seconds per stage are kept beside it.

Errors, over the mask M of pixels that see lit geometry: pixels whose reference
radiance (summed over R, G, B) is above 0, whose object index is a mesh (not the world
or a light), and that are neither on nor next to (3×3 neighbourhood) an object with an
emissive material (Principled BSDF Emission Strength and Colour above 0, or an Emission
node)::

    relative L1 per pixel = Σ_{p ∈ M} Σ_c |x_pc − r_pc|  /  Σ_{p ∈ M} Σ_c r_pc

that is mean |x − r| over mean r, the three colour bands pooled; ``x`` the image, ``r``
the reference. The block error is the same formula on 8×8-pixel block means of x and r,
over the blocks whose 64 pixels are all in M (an image that is not a whole number of
blocks is cropped at its right and bottom). The reference's own noise is in every error:
Cycles' curve flattens as its samples approach the reference's.

Equal-error speed-up of a Goral bake: the time Cycles would take to reach Goral's error,
read off Cycles' error/time polyline in log-log (straight lines between measured
points, the end segments extended past them, flagged "extrapolated"), divided by
Goral's wall time. A least-squares line through Cycles' points gives the slope
d log t / d log error (−2 for pure Monte Carlo noise).

Writes to ``--out``: results.json (every figure and the command line), error_vs_time.png,
the EXRs (cycles_reference.exr, cycles_NNNN.exr, goral_Q.exr) and Goral's reports and logs.
Needs matplotlib (not in requirements.lock): ``.venv/bin/python -m pip install matplotlib``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import bpy  # first: Blender's own modules, and the Cycles add-on, come with it
import numpy as np
import OpenImageIO as oiio

import run  # bench/run.py: the machine and code facts every benchmark records
from goral.addon.preflight import emits  # the add-on's test of "this material lights the scene"

ROOT = Path(__file__).resolve().parents[1]

FULL = {"resolution": (320, 240), "samples": [16, 64, 256, 1024], "reference_samples": 2048,
        "qualities": ["draft", "medium", "high"]}
QUICK = {"resolution": (64, 48), "samples": [16, 64], "reference_samples": 256, "qualities": ["draft"]}


def load_scene_helper(name: str):
    """tests/scenes/NAME.py, imported by path (tests/ is not a package)."""
    path = ROOT / "tests" / "scenes" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


cr = load_scene_helper("cycles_reference")


# ---------------------------------------------------------------------------
# Cycles
# ---------------------------------------------------------------------------

def render_cycles(scene: bpy.types.Scene, samples: int, seed: int, resolution: tuple[int, int],
                  bounces: int, threads: int, path: Path, diffuse: bool = False,
                  denoise: bool = False) -> tuple[dict, float]:
    """One Cycles render of the scene camera; its passes (see ``render_passes``) and wall
    seconds. ``diffuse``: glossy paths bounce too, and the radiance is the diffuse part
    (``cycles_reference.diffuse_part``), timed as the one render it would take with passes.
    ``denoise``: as artists render a frame, OpenImageDenoise on the CPU with albedo and
    normal and the accurate prefilter (its time is in the render's)."""
    cr.configure_reference(scene, samples=samples, resolution=resolution, bounces=bounces, seed=seed,
                           glossy_bounces=bounces if diffuse else 0)
    if denoise:
        cycles = scene.cycles
        cycles.use_denoising, cycles.denoiser = True, "OPENIMAGEDENOISE"
        cycles.denoising_input_passes, cycles.denoising_prefilter = "RGB_ALBEDO_NORMAL", "ACCURATE"
        if hasattr(cycles, "denoising_use_gpu"):
            cycles.denoising_use_gpu = False
        if hasattr(cycles, "denoising_quality"):
            cycles.denoising_quality = "HIGH"
    scene.render.threads_mode = "FIXED"
    scene.render.threads = threads
    if diffuse:
        passes = cr.diffuse_part(scene, path)
        return passes, passes["seconds"]
    clock = time.perf_counter()
    passes = cr.render_passes(scene, path)
    return passes, time.perf_counter() - clock


def emitter_names(names: dict[int, str]) -> list[str]:
    """The objects of the index map that have an emissive material in any slot."""
    emitters = []
    for name in names.values():
        obj = bpy.data.objects[name]
        if any(emits(slot.material) for slot in obj.material_slots):
            emitters.append(name)
    return sorted(emitters)


def lit_mask(reference: dict, emitters: list[str]) -> np.ndarray:
    """(h, w) bool: pixels that see lit geometry (see the module docstring)."""
    index = reference["object_index"]
    emitter_indices = [k for k, name in reference["names"].items() if name in emitters]
    emitter = np.isin(index, emitter_indices).astype(np.int32)
    # interior_mask of "0 = not an emitter": pixels whose whole 3×3 neighbourhood is not an emitter.
    clear = cr.interior_mask(emitter, 0, erode=1)
    return (index > 0) & (reference["radiance"].sum(axis=-1) > 0) & clear


# ---------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------

def relative_l1(image: np.ndarray, reference: np.ndarray, mask: np.ndarray) -> float:
    """Σ_mask Σ_c |image − reference| / Σ_mask Σ_c reference; (h, w, 3) images, (h, w) mask."""
    if not mask.any():
        return math.nan
    x, r = np.asarray(image, np.float64)[mask], np.asarray(reference, np.float64)[mask]
    return float(np.abs(x - r).sum() / r.sum())


def full_blocks(mask: np.ndarray, block: int) -> np.ndarray:
    """(h // block, w // block) bool: the blocks all of whose pixels are in the mask."""
    h, w = (n - n % block for n in mask.shape)
    return cr.block_means(mask[:h, :w].astype(np.float64), block) == 1.0


def errors(image: np.ndarray, reference: np.ndarray, mask: np.ndarray, block: int) -> dict:
    """Relative L1 per pixel and on ``block``×``block`` means over the blocks inside the mask."""
    if image.shape != reference.shape:
        raise ValueError(f"image is {image.shape}, the reference {reference.shape}: render both at one size")
    inside = full_blocks(mask, block)
    h, w = (n * block for n in inside.shape)
    return {"pixel": relative_l1(image, reference, mask),
            "block": relative_l1(cr.block_means(image[:h, :w], block),
                                 cr.block_means(reference[:h, :w], block), inside)}


def cycles_seconds_at(error: float, points: list[tuple[float, float]]) -> tuple[float, bool]:
    """Cycles' seconds at ``error`` on its log-log polyline of (error, seconds) points.

    Returns the seconds and whether they were extrapolated past the measured errors.
    """
    points = sorted((math.log(e), math.log(t)) for e, t in points if e > 0 and t > 0)
    if len(points) < 2 or not error > 0:
        return math.nan, False
    x = math.log(error)
    # The segment around x, or the end segment nearest to it.
    i = next((k for k in range(len(points) - 1) if x <= points[k + 1][0]), len(points) - 2)
    (e0, t0), (e1, t1) = points[i], points[i + 1]
    if e1 == e0:
        return math.nan, False
    seconds = math.exp(t0 + (x - e0) * (t1 - t0) / (e1 - e0))
    return seconds, not points[0][0] <= x <= points[-1][0]


def log_log_fit(points: list[tuple[float, float]]) -> dict | None:
    """Least-squares log t = a + b·log error through Cycles' points."""
    points = [(e, t) for e, t in points if e > 0 and t > 0]
    if len(points) < 2:
        return None
    slope, intercept = np.polyfit(np.log([e for e, _ in points]), np.log([t for _, t in points]), 1)
    return {"slope": float(slope), "intercept": float(intercept)}


# ---------------------------------------------------------------------------
# Goral
# ---------------------------------------------------------------------------

def read_exr(path: Path) -> np.ndarray:
    """(h, w, 3) float32 linear RGB of an EXR, row 0 at the top."""
    buf = oiio.ImageBuf(str(path))
    pixels = buf.get_pixels(oiio.FLOAT)
    if buf.has_error or pixels is None:
        raise OSError(f"cannot read {path}: {buf.geterror()}")
    return np.asarray(pixels, np.float32)[..., :3]


def run_goral(command: list[str], quality: str, report: Path, log: Path) -> tuple[dict, dict | None]:
    """Run a Goral command, timed whole, its output kept in ``log``: the result's figures,
    and the facts of its report (None, and a ``failure`` line in the result, if it failed)."""
    clock = time.perf_counter()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - clock
    log.write_text(f"$ {shlex.join(command)}\n{done.stdout}{done.stderr}")
    result = {"quality": quality, "command": shlex.join(command), "wall_seconds": wall,
              "exit_code": done.returncode, "log": str(log)}
    if done.returncode != 0:
        lines = done.stderr.strip().splitlines()
        result["failure"] = lines[-1] if lines else f"exit code {done.returncode}"
        return result, None
    facts = json.loads(report.read_text())
    stages = facts.get("stages", {})
    result.update(report=str(report), patches=facts.get("patches"), elements=facts.get("elements"),
                  method=facts.get("method"), rays=facts.get("rays"), stage_seconds=stages,
                  stage_seconds_total=sum(stages.values()))
    return result, facts


def bake_goral(scene: Path, quality: str, resolution: tuple[int, int], extra: list[str], out: Path) -> dict:
    """Bake and render with Goral's CLI; wall seconds, the report, and the image (or the failure)."""
    exr, report, log = (out / f"goral_{quality}{suffix}" for suffix in (".exr", "_report.json", ".log"))
    for path in (exr, report):
        path.unlink(missing_ok=True)
    with tempfile.TemporaryDirectory(prefix="goral_compare_") as scratch:
        command = [sys.executable, "-m", "goral", "bake", str(scene), "--render", str(exr),
                   "--quality", quality, "--resolution", "{}x{}".format(*resolution), "--no-cache",
                   "--report", str(report), "-o", str(Path(scratch, "baked.blend")), "--quiet", *extra]
        result, facts = run_goral(command, quality, report, log)
    if facts is None:
        return result
    result["exr"] = str(exr)
    result["image"] = read_exr(exr)
    return result


# ---------------------------------------------------------------------------
# Plot and summary
# ---------------------------------------------------------------------------

def plot(results: dict, path: Path) -> None:
    """Error against seconds, log-log, one panel per error measure."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    for axis, measure, title in zip(axes, ("pixel", "block"), ("per pixel", "8×8-pixel block means")):
        cycles = results["cycles"]
        axis.plot([c["seconds"] for c in cycles], [c["error"][measure] for c in cycles], "o-",
                  color="tab:blue", label="Cycles")
        for c in cycles:
            axis.annotate(f"{c['samples']} spp", (c["seconds"], c["error"][measure]),
                          textcoords="offset points", xytext=(5, 5), fontsize=8)
        baked = [g for g in results["goral"] if "failure" not in g]
        axis.plot([g["wall_seconds"] for g in baked], [g["error"][measure] for g in baked], "s",
                  color="tab:red", label="Goral (process wall time)")
        axis.plot([g["stage_seconds_total"] for g in baked], [g["error"][measure] for g in baked], "s",
                  mfc="none", color="tab:red", label="Goral (sum of report stages)")
        for g in baked:
            speedup = g["speedup"][measure]["speedup"]
            axis.annotate(f"{g['quality']} ({speedup:.2g}×)", (g["wall_seconds"], g["error"][measure]),
                          textcoords="offset points", xytext=(5, -12), fontsize=8, color="tab:red")
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.set_xlabel("seconds")
        axis.set_ylabel("relative L1 error")
        axis.set_title(f"Relative L1, {title}")
        axis.grid(True, which="both", alpha=0.3)
        axis.legend(fontsize=8)
    figure.suptitle(f"{Path(results['scene']).name} at {results['resolution'][0]}×{results['resolution'][1]}, "
                    f"against Cycles at {results['reference']['samples']} samples")
    figure.savefig(path, dpi=100)
    plt.close(figure)


def summary(results: dict) -> str:
    """The figures as a small text table."""
    lines = [f"{'renderer':<10} {'setting':>8} {'seconds':>9} {'err pixel':>10} {'err block':>10}  notes"]
    for c in results["cycles"]:
        lines.append(f"{'Cycles':<10} {str(c['samples']) + ' spp':>8} {c['seconds']:9.2f} "
                     f"{c['error']['pixel']:10.4f} {c['error']['block']:10.4f}")
    for c in results.get("cycles_denoised", []):
        lines.append(f"{'Cycles+OIDN':<11} {str(c['samples']) + ' spp':>7} {c['seconds']:9.2f} "
                     f"{c['error']['pixel']:10.4f} {c['error']['block']:10.4f}")
    for g in results["goral"]:
        if "failure" in g:
            lines.append(f"{'Goral':<10} {g['quality']:>8} {g['wall_seconds']:9.2f} {'':>10} {'':>10}  "
                         f"FAILED: {g['failure']}")
            continue
        notes = f"{g['patches']} patches, stages {g['stage_seconds_total']:.2f} s; equal-error speed-up " + \
            ", ".join(f"{m} {s['speedup']:.3g}×{' (extrapolated)' if s['extrapolated'] else ''}"
                      for m, s in g["speedup"].items())
        lines.append(f"{'Goral':<10} {g['quality']:>8} {g['wall_seconds']:9.2f} "
                     f"{g['error']['pixel']:10.4f} {g['error']['block']:10.4f}  {notes}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------

def resolution_type(text: str) -> tuple[int, int]:
    try:
        width, height = (int(n) for n in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"resolution must be WxH, like 320x240, got {text!r}") from None
    if min(width, height) < 8:
        raise argparse.ArgumentTypeError(f"resolution must be at least 8x8 (one error block), got {text!r}")
    return width, height


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", type=Path, default=ROOT / "sample_scenes" / "cornell_box.blend",
                        help="the .blend to render and bake (default: the Cornell box)")
    parser.add_argument("--resolution", type=resolution_type, metavar="WxH",
                        help=f"image size (default {'x'.join(map(str, FULL['resolution']))}, quick "
                        f"{'x'.join(map(str, QUICK['resolution']))})")
    parser.add_argument("--samples", type=int, nargs="+", metavar="N",
                        help=f"Cycles samples per pixel (default {FULL['samples']}, quick {QUICK['samples']})")
    parser.add_argument("--reference-samples", type=int, metavar="N",
                        help=f"samples of the reference (default {FULL['reference_samples']}, "
                        f"quick {QUICK['reference_samples']})")
    parser.add_argument("--qualities", nargs="+", choices=FULL["qualities"], metavar="Q",
                        help=f"Goral quality presets (default {FULL['qualities']}, quick {QUICK['qualities']})")
    parser.add_argument("--goral-args", default="", metavar="ARGS",
                        help="more flags for every 'goral bake', one shell-quoted string such as "
                        "'--method sparse'; a single flag without a space needs the '=' form: --goral-args=--quiet")
    parser.add_argument("--bounces", type=int, default=cr.DEFAULT_BOUNCES,
                        help="Cycles' diffuse bounce limit (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)),
                        help="Cycles render threads (default: the usable cores, %(default)s)")
    parser.add_argument("--denoised-samples", type=int, nargs="*", default=[], metavar="N",
                        help="also Cycles at these samples with OpenImageDenoise (CPU, albedo + normal, "
                        "accurate prefilter), as artists render a frame, e.g. 1 2 4 8 16 (default: none)")
    parser.add_argument("--block", type=int, default=8, help="block size of the block error (default: 8)")
    parser.add_argument("--diffuse-part", action="store_true",
                        help="compare with the diffuse part of Cycles' renders (glossy paths bounce; for "
                        "glossy materials such as the default Principled BSDF, docs/materials.md)")
    parser.add_argument("--out", type=Path, default=Path("out/bench/cycles_compare"),
                        help="folder for results.json, the plot and the images (default: %(default)s)")
    parser.add_argument("--quick", action="store_true",
                        help="a smoke test: 64x48, 16 and 64 samples, a 256-sample reference, draft only")
    args = parser.parse_args(argv)
    for key, value in (QUICK if args.quick else FULL).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if not args.scene.is_file():
        parser.error(f"--scene {args.scene} does not exist")
    if min(args.samples + [args.reference_samples]) < 1:
        parser.error("sample counts must be at least 1")
    if args.reference_samples <= max(args.samples):
        print(f"warning: the reference ({args.reference_samples} samples) is not above the largest "
              f"render ({max(args.samples)}); its noise dominates the errors", file=sys.stderr)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        import matplotlib  # noqa: F401  (checked now, not after minutes of rendering)
    except ImportError:
        sys.exit("cycles_compare: matplotlib is missing: .venv/bin/python -m pip install matplotlib")
    started = time.perf_counter()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    scene_path = args.scene.resolve()
    facts = run.machine()

    bpy.ops.wm.open_mainfile(filepath=str(scene_path), load_ui=False)
    scene = bpy.context.scene
    render = lambda samples, seed, name: render_cycles(scene, samples, seed, args.resolution, args.bounces,
                                                       args.threads, out / name, args.diffuse_part)
    print(f"Cycles reference: {args.reference_samples} samples at {args.resolution[0]}x{args.resolution[1]}",
          flush=True)
    reference, reference_seconds = render(args.reference_samples, 1, "cycles_reference.exr")
    emitters = emitter_names(reference["names"])
    mask = lit_mask(reference, emitters)
    if not mask.any():
        sys.exit("cycles_compare: no pixel of the reference sees lit geometry; check the scene's camera and lights")
    measure = lambda image: errors(image, reference["radiance"], mask, args.block)

    cycles = []
    for samples in args.samples:
        passes, seconds = render(samples, 0, f"cycles_{samples:04d}.exr")
        cycles.append({"samples": samples, "seconds": seconds, "error": measure(passes["radiance"]),
                       "exr": passes["path"]})
        print(f"Cycles {samples} samples: {seconds:.2f} s, error {cycles[-1]['error']}", flush=True)
    points = {m: [(c["error"][m], c["seconds"]) for c in cycles] for m in ("pixel", "block")}
    denoised = []
    for samples in args.denoised_samples:
        passes, seconds = render_cycles(scene, samples, 0, args.resolution, args.bounces, args.threads,
                                        out / f"cycles_oidn_{samples:04d}.exr", args.diffuse_part, denoise=True)
        denoised.append({"samples": samples, "seconds": seconds, "error": measure(passes["radiance"]),
                         "exr": passes["path"]})
        print(f"Cycles {samples} samples + OpenImageDenoise: {seconds:.2f} s, error {denoised[-1]['error']}",
              flush=True)

    goral = []
    for quality in args.qualities:
        baked = bake_goral(scene_path, quality, args.resolution, shlex.split(args.goral_args), out)
        image = baked.pop("image", None)
        if image is not None:
            baked["error"] = measure(image)
            baked["speedup"] = {}
            for m, error in baked["error"].items():
                seconds, extrapolated = cycles_seconds_at(error, points[m])
                baked["speedup"][m] = {"cycles_seconds": seconds, "extrapolated": extrapolated,
                                       "speedup": seconds / baked["wall_seconds"],
                                       "speedup_stages_only": seconds / baked["stage_seconds_total"]}
            print(f"Goral {quality}: {baked['wall_seconds']:.2f} s, error {baked['error']}", flush=True)
        else:
            print(f"Goral {quality} failed: {baked['failure']} (log: {baked['log']})", file=sys.stderr, flush=True)
        goral.append(baked)

    facts["load_average_end"] = os.getloadavg()
    facts["code_end"] = run.code_version()
    results = {
        "command": shlex.join([os.path.relpath(sys.executable), *sys.argv]),
        "quick": args.quick,
        "scene": str(scene_path),
        "resolution": list(args.resolution),
        "settings": {"bounces": args.bounces, "threads": args.threads, "block": args.block,
                     "goral_args": args.goral_args, "blender": bpy.app.version_string},
        "machine": facts,
        "mask": {"pixels": int(mask.sum()), "fraction": float(mask.mean()), "excluded_emitters": emitters,
                 "full_blocks": int(full_blocks(mask, args.block).sum())},
        "reference": {"samples": args.reference_samples, "seed": 1, "seconds": reference_seconds,
                      "exr": reference["path"]},
        "cycles": cycles,
        "cycles_denoised": denoised,
        "cycles_fit": {m: log_log_fit(points[m]) for m in points},
        "goral": goral,
        "total_seconds": time.perf_counter() - started,
    }
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    plot(results, out / "error_vs_time.png")
    print(summary(results))
    print(f"reference {reference_seconds:.2f} s; mask {results['mask']['pixels']} pixels "
          f"({results['mask']['full_blocks']} full blocks), emitters left out: {emitters or 'none'}")
    print(f"{results['total_seconds']:.0f} s in all; wrote {out / 'results.json'} and error_vs_time.png")
    return 1 if any("failure" in g for g in goral) else 0


if __name__ == "__main__":
    sys.exit(main())
