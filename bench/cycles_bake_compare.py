"""Error against time for baked vertex colours: Cycles' colour-attribute bake and Goral, per mesh corner.

Usage::

    .venv/bin/python bench/cycles_bake_compare.py [--scene sample_scenes/cornell_box.blend] [--cuts 31]
        [--samples 16 64 256] [--reference-samples 1024] [--qualities draft medium]
        [--goral-args="--workers 0"] [--subdivide-emitters] [--gap 0.001] [--keep-blends]
        [--irradiance] [--reference-seeds 2] [--reference-cache DIR] [--goral-runs 3]
        [--out out/bench/cycles_bake] [--quick]

What runs:

- The scene is pre-subdivided so that its corners can carry the lighting: every mesh
  object's modifiers are applied, then ``bmesh.ops.subdivide_edges`` cuts every edge
  ``--cuts`` times with grid fill (a quad becomes (cuts + 1)² quads: 4096 corners per
  Cornell wall at the default 31). Objects with an emissive material are left as they
  are unless ``--subdivide-emitters``: they are not compared, and Goral integrates
  emissive faces exactly only up to ``goral.core.lighting.EXACT_EMITTER_TRIANGLES``
  triangles (64) — past that their light goes through the form factors and the
  gather's rays (a Cornell light cut into 256 quads raised Goral draft's error on the
  walls from about 0.05 to 0.6, at 15 cuts).
  The result is saved as one .blend, and both renderers bake that file.
- Cycles, in this process, on that file: a ``Cycles Bake`` FLOAT_COLOR corner attribute
  on every mesh, active, as the target of one ``bpy.ops.object.bake(type='DIFFUSE',
  pass_filter={'DIRECT', 'INDIRECT', 'COLOR'}, target='VERTEX_COLORS')`` over all mesh
  objects at once, set up by ``tests/scenes/cycles_reference.py``'s
  ``configure_reference`` (no denoiser or adaptive sampling, no clamping, ``--bounces``)
  on ``--threads`` fixed threads. The reference bakes first at ``--reference-samples``
  with seed 1 (so Cycles' one-off start-up is in no timed bake), then each of
  ``--samples`` with seed 0. A bake's time is that one operator call (scene sync, BVH,
  path tracing, write-back into the attribute).
- Goral: ``python -m goral bake SCENE.blend -o OUT.blend --quality Q --report R.json
  --no-cache --quiet`` plus ``--goral-args``, once per quality; its time is the
  subprocess' wall time (Python and Blender start-up, .blend load and save included),
  with the report's seconds per stage beside it. The ``Goral`` attribute is then read
  from OUT.blend; it must be one value per corner of the baked file's mesh (Goral's
  refinement splits patches, not the mesh), or the quality is reported as failed.

What Cycles writes (measured, bpy 5.0.1): with DIRECT + INDIRECT + COLOR the DIFFUSE
bake is (diffuse direct + indirect) × diffuse colour, i.e. outgoing diffuse radiance,
linear, in the units of Goral's ``Goral`` attribute; the COLOR pass alone is the base
colour, and DIRECT + INDIRECT alone is that radiance divided by it. The bake holds no
emission: an emitter's corners hold only the light it reflects, and an EMIT bake (done
here once, for the emitters only) gives its emission. Corners that share a vertex come
out nearly equal (Cycles samples them alike), so Cycles' noise is per vertex.

Errors, per object that has no emissive material, over its kept corners K::

    relative L1 = Σ_{k ∈ K} Σ_c |x_kc − r_kc|  /  Σ_{k ∈ K} Σ_c r_kc

``x`` the baked corner colour, ``r`` the reference bake's, the three bands pooled.
"pooled" is the same sum over the kept corners of all those objects at once (so an
object weighs by its corner count), "median" the median of the objects' errors. Kept
corners are all but those hidden in a thin gap against an emitter: within ``--gap``
metres of an emissive object's triangle plane, either side, and inside the triangle. There the two
renderers model different things on purpose — the Cornell light hangs 0.1 mm under the
ceiling, Cycles lights the ceiling from the light's back (emission is two-sided, and
the 0.1 mm gap inter-reflects to ρ_c·L/(1 − ρ_c·ρ_l) ≈ 28), while Goral makes faces
whose material has Backface Culling one-sided and leaves that ceiling black. The
errors on all corners are kept too (``error_all_corners``). The reference's own noise
is in every error: Cycles' curve flattens as its samples approach the reference's.

``--irradiance`` compares light without the surface's colour instead: Cycles' DIFFUSE bake
with DIRECT + INDIRECT only (radiance over diffuse colour, E/π) against Goral's
``Goral Irradiance`` (H/π), so a texture's sampling at the corners is in neither.
``--reference-seeds 2`` bakes the reference twice (seeds 1 and 2) and compares against
their mean; ``reference_noise`` is then the mean's own noise, estimated as half the relative
L1 between the two (for independent noise |r₁ − r₂| is √2 times one bake's, the mean's
1/√2 of one), and every Goral error gets ``less_reference_noise``, √(e² − n²): the error
that would remain against a noise-free reference if the two add in quadrature (an
estimate, named as one). ``--reference-cache DIR`` keeps reference bakes between runs,
keyed by the scene file's hash, the cuts, samples, seed, bounces, passes and Blender.
Emitters get their own figures (``emitters``): Goral's corners against the reference
bake plus the EMIT bake.

Equal-error speed-up of a Goral bake, as in ``bench/cycles_compare.py``: Cycles' seconds
at Goral's error on Cycles' error/time polyline in log-log (the end segments extended
past the measured points, flagged "extrapolated"), divided by Goral's wall time.
``speedup_sqrt_line`` reads Cycles' time off its 1/√samples line instead, as issue 18
asks: error = c/√s with c the geometric mean of error·√s over Cycles' bakes, seconds a
least-squares line in s, and Goral's error put in. With ``--reference-seeds 2`` also
``speedup_noise_corrected``: the same with the reference's noise n taken out of both
sides in quadrature (Cycles' errors √(e² − n²) for c, Goral's √(e² − n²) put in). The
reference's noise flattens Cycles' measured curve at high sample counts and is in
Goral's error too, so the line against Goral's raw error understates the speed-up and
the corrected one is the like-for-like figure (as far as quadrature holds for L1).

Writes to ``--out``: results.json (every figure, the command line, machine and load
average), error_vs_time.png, and Goral's reports and logs; with ``--keep-blends`` also
the subdivided scene and Goral's baked files.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

import bpy  # first: Blender's own modules, and the Cycles add-on, come with it
import bmesh
import numpy as np

import cycles_compare  # bench/cycles_compare.py: the image benchmark; its Cycles helpers and speed-up
import run  # bench/run.py: the machine and code facts every benchmark records
from goral.addon.preflight import emits  # the add-on's test of "this material lights the scene"
from goral.core import lighting

ROOT = Path(__file__).resolve().parents[1]
cr = cycles_compare.cr

FULL = {"cuts": 31, "samples": [16, 64, 256], "reference_samples": 1024, "qualities": ["draft", "medium"]}
QUICK = {"cuts": 7, "samples": [4, 16], "reference_samples": 64, "qualities": ["draft"]}
MEASURES = ("pooled", "median")
BAKE = "Cycles Bake"
GORAL, GORAL_IRRADIANCE = "Goral", "Goral Irradiance"
PASS_FILTER = {"DIRECT", "INDIRECT", "COLOR"}
IRRADIANCE_PASS_FILTER = {"DIRECT", "INDIRECT"}


def pass_filter(args: argparse.Namespace) -> set[str]:
    return IRRADIANCE_PASS_FILTER if args.irradiance else PASS_FILTER


# ---------------------------------------------------------------------------
# The pre-subdivided scene
# ---------------------------------------------------------------------------

def mesh_objects(scene: bpy.types.Scene) -> list[bpy.types.Object]:
    """The scene's mesh objects that render, by name."""
    return sorted((o for o in scene.objects if o.type == "MESH" and not o.hide_render), key=lambda o: o.name)


def is_emitter(obj: bpy.types.Object) -> bool:
    return any(emits(slot.material) for slot in obj.material_slots)


def subdivide(scene: bpy.types.Scene, cuts: int, emitters_too: bool) -> list[str]:
    """Apply modifiers and cut every edge ``cuts`` times on the scene's meshes; the names subdivided."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    done, names = set(), []
    for obj in mesh_objects(scene):
        if is_emitter(obj) and not emitters_too:
            continue
        if obj.modifiers:
            # Goral and Cycles both bake the evaluated mesh; applied, its corners are the file's.
            obj.data = bpy.data.meshes.new_from_object(obj.evaluated_get(depsgraph))
            obj.modifiers.clear()
        if cuts == 0:
            continue
        names.append(obj.name)
        if obj.data.name in done:
            continue
        done.add(obj.data.name)
        mesh = bmesh.new()
        mesh.from_mesh(obj.data)
        bmesh.ops.subdivide_edges(mesh, edges=mesh.edges[:], cuts=cuts, use_grid_fill=True)
        mesh.to_mesh(obj.data)
        mesh.free()
        obj.data.update()
    return names


def world_corners(obj: bpy.types.Object) -> np.ndarray:
    """(c, 3) float64 world position of every corner (loop) of the object's mesh."""
    mesh = obj.data
    vertices = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", vertices)
    loop_vertex = np.empty(len(mesh.loops), np.int64)
    mesh.loops.foreach_get("vertex_index", loop_vertex)
    matrix = np.array(obj.matrix_world)
    return vertices.reshape(-1, 3)[loop_vertex] @ matrix[:3, :3].T + matrix[:3, 3]


def world_triangles(obj: bpy.types.Object) -> np.ndarray:
    """(t, 3, 3) float64 world corners of the object's loop triangles."""
    mesh = obj.data
    mesh.calc_loop_triangles()
    corners = np.empty(len(mesh.loop_triangles) * 3, np.int64)
    mesh.loop_triangles.foreach_get("vertices", corners)
    vertices = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", vertices)
    matrix = np.array(obj.matrix_world)
    return (vertices.reshape(-1, 3) @ matrix[:3, :3].T + matrix[:3, 3])[corners].reshape(-1, 3, 3)


def behind_emitters(points: np.ndarray, triangles: np.ndarray, gap: float) -> np.ndarray:
    """(c,) bool: points within ``gap`` of a triangle's plane whose projection falls inside it.

    points (c, 3), triangles (t, 3, 3). One pass per emitter triangle: emitters have few.
    """
    hidden = np.zeros(len(points), bool)
    for a, b, c in triangles:
        normal = np.cross(b - a, c - a)
        length = np.linalg.norm(normal)
        if length == 0:
            continue
        normal /= length
        height = (points - a) @ normal
        near = np.abs(height) < gap
        projected = points[near] - height[near, None] * normal
        inside = np.ones(len(projected), bool)
        for start, end in ((a, b), (b, c), (c, a)):
            inside &= np.cross(end - start, projected - start) @ normal >= -1e-12
        hidden[np.flatnonzero(near)[inside]] = True
    return hidden


def prepare(args: argparse.Namespace, path: Path) -> dict:
    """Subdivide ``--scene`` and save it to ``path``; what was done, and each mesh's corners."""
    bpy.ops.wm.open_mainfile(filepath=str(args.scene.resolve()), load_ui=False)
    scene = bpy.context.scene
    emitters = [o.name for o in mesh_objects(scene) if is_emitter(o)]
    # The emitters' surfaces, before any cut: subdivision moves no point of a flat face.
    triangles = np.concatenate([world_triangles(bpy.data.objects[name]) for name in emitters] or
                               [np.zeros((0, 3, 3))])
    subdivided = subdivide(scene, args.cuts, args.subdivide_emitters)
    path.parent.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True, compress=True)
    objects = {}
    for obj in mesh_objects(scene):
        corners = world_corners(obj)
        objects[obj.name] = {
            "corners": len(corners), "faces": len(obj.data.polygons), "emitter": obj.name in emitters,
            "subdivided": obj.name in subdivided,
            "hidden": behind_emitters(corners, triangles, args.gap) if obj.name not in emitters else None}
    return {"objects": objects, "emitters": emitters,
            "emitter_triangles": sum(len(world_triangles(bpy.data.objects[name])) for name in emitters)}


# ---------------------------------------------------------------------------
# Cycles
# ---------------------------------------------------------------------------

def read_corners(mesh: bpy.types.Mesh, name: str) -> np.ndarray:
    """(c, 3) float32 RGB of the mesh's corner colour attribute ``name``."""
    attribute = mesh.color_attributes.get(name)
    if attribute is None:
        raise KeyError(f"mesh {mesh.name!r} has no colour attribute {name!r} "
                       f"(it has {list(mesh.color_attributes.keys())})")
    if attribute.domain != "CORNER" or len(attribute.data) != len(mesh.loops):
        raise ValueError(f"{name!r} on mesh {mesh.name!r} holds {len(attribute.data)} values on the "
                         f"{attribute.domain} domain, but the mesh has {len(mesh.loops)} corners")
    rgba = np.empty(len(mesh.loops) * 4, np.float32)
    attribute.data.foreach_get("color", rgba)
    return rgba.reshape(-1, 4)[:, :3].copy()


def bake_targets(objects: list[bpy.types.Object]) -> None:
    """A FLOAT_COLOR corner attribute ``Cycles Bake`` on every mesh, active: the bake writes there."""
    for obj in objects:
        attributes = obj.data.color_attributes
        target = attributes.get(BAKE) or attributes.new(BAKE, "FLOAT_COLOR", "CORNER")
        attributes.active_color = target


def bake_cycles(scene: bpy.types.Scene, objects: list[bpy.types.Object], kind: str, samples: int,
                seed: int, args: argparse.Namespace) -> tuple[dict[str, np.ndarray], float]:
    """One Cycles bake of ``kind`` over all ``objects``; (c, 3) colours per object and its seconds."""
    cr.configure_reference(scene, samples=samples, bounces=args.bounces, seed=seed)
    scene.render.threads_mode = "FIXED"
    scene.render.threads = args.threads
    scene.cycles.bake_type = kind
    bake = scene.render.bake
    bake.target = "VERTEX_COLORS"
    bake.use_pass_direct = bake.use_pass_indirect = True
    bake.use_pass_color = "COLOR" in pass_filter(args)
    bake.use_selected_to_active = False
    for obj in scene.objects:
        obj.select_set(obj in objects)
    bpy.context.view_layer.objects.active = objects[0]
    clock = time.perf_counter()
    done = bpy.ops.object.bake(type=kind, pass_filter=pass_filter(args) if kind == "DIFFUSE" else set(),
                               target="VERTEX_COLORS")
    seconds = time.perf_counter() - clock
    if done != {"FINISHED"}:
        raise RuntimeError(f"Cycles' {kind} bake at {samples} samples returned {done}")
    return {obj.name: read_corners(obj.data, BAKE) for obj in objects}, seconds


# ---------------------------------------------------------------------------
# Goral
# ---------------------------------------------------------------------------

def sqrt_line_seconds(error: float, cycles: list[dict], measure: str, noise: float = 0.0) -> float:
    """Cycles' seconds at ``error`` on its 1/√samples line, errors less ``noise`` in quadrature."""
    def clean(e):
        return math.sqrt(max(e * e - noise * noise, 0.0))
    samples = np.array([c["samples"] for c in cycles], float)
    errors_ = np.array([clean(c["error"][measure]) for c in cycles])
    seconds = np.array([c["seconds"] for c in cycles])
    target = clean(error)
    if len(cycles) < 2 or target <= 0 or not np.all(errors_ > 0):
        return math.nan
    c = math.exp(float(np.mean(np.log(errors_ * np.sqrt(samples)))))
    slope, intercept = np.polyfit(samples, seconds, 1)
    return float(intercept + slope * (c / target) ** 2)


def reference_bake(scene: bpy.types.Scene, objects: list[bpy.types.Object], seed: int,
                   args: argparse.Namespace) -> tuple[dict[str, np.ndarray], float]:
    """The reference DIFFUSE bake with ``seed``, from ``--reference-cache`` when it holds it."""
    if args.reference_cache is None:
        return bake_cycles(scene, objects, "DIFFUSE", args.reference_samples, seed, args)
    key = hashlib.sha256(args.scene.read_bytes()).hexdigest()[:16]
    settings = (f"{key}_c{args.cuts}{'e' if args.subdivide_emitters else ''}_s{args.reference_samples}_"
                f"seed{seed}_b{args.bounces}_{'-'.join(sorted(pass_filter(args)))}_{bpy.app.version_string}")
    cached = args.reference_cache / f"reference_{settings.replace(' ', '')}.npz"
    if cached.exists():
        data = np.load(cached)
        print(f"  (reference seed {seed} from {cached})", flush=True)
        return {name: data[name] for name in data.files if name != "__seconds"}, float(data["__seconds"])
    colours, seconds = bake_cycles(scene, objects, "DIFFUSE", args.reference_samples, seed, args)
    args.reference_cache.mkdir(parents=True, exist_ok=True)
    np.savez(cached, __seconds=seconds, **colours)
    return colours, seconds


def bake_goral(blend: Path, quality: str, extra: list[str], out: Path, baked: Path,
               expected: dict[str, int], attribute: str = GORAL) -> dict:
    """Goral's CLI on ``blend``; wall seconds, the report and the ``attribute`` corners (or the failure)."""
    report, log = out / f"goral_{quality}_report.json", out / f"goral_{quality}.log"
    report.unlink(missing_ok=True)
    command = [sys.executable, "-m", "goral", "bake", str(blend), "-o", str(baked), "--quality", quality,
               "--report", str(report), "--no-cache", "--quiet", *extra]
    result, facts = cycles_compare.run_goral(command, quality, report, log)
    if facts is None:
        return result
    bpy.ops.wm.open_mainfile(filepath=str(baked), load_ui=False)
    colours = {}
    for name, corners in expected.items():
        obj = bpy.data.objects.get(name)
        try:
            if obj is None or obj.type != "MESH":
                raise ValueError(f"object {name!r} is missing from {baked.name}")
            if len(obj.data.loops) != corners:
                raise ValueError(f"{name!r} has {len(obj.data.loops)} corners after Goral's bake, "
                                 f"{corners} before: the write-back changed the mesh")
            colours[name] = read_corners(obj.data, attribute)
        except (KeyError, ValueError) as error:
            result["failure"] = f"{quality}: {error}"
            return result
    result["colours"] = colours
    return result


# ---------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------

def relative_l1(x: np.ndarray, r: np.ndarray) -> float:
    """Σ Σ_c |x − r| / Σ Σ_c r over (c, 3) corners; nan without reference light."""
    total = float(np.sum(r, dtype=np.float64))
    return float(np.abs(x.astype(np.float64) - r).sum() / total) if total > 0 else math.nan


def errors(colours: dict[str, np.ndarray], reference: dict[str, np.ndarray], objects: dict) -> dict:
    """Per-object, pooled and median relative L1 over the kept corners of the non-emitters."""
    compared = [name for name, facts in objects.items() if not facts["emitter"]]
    keep = {name: ~objects[name]["hidden"] for name in compared}
    per_object = {}
    for name in compared:
        x, r, k = colours[name], reference[name], keep[name]
        per_object[name] = {"error": relative_l1(x[k], r[k]), "error_all_corners": relative_l1(x, r),
                            "bias": float(x[k].sum(dtype=np.float64) / r[k].sum(dtype=np.float64) - 1)}
    x = np.concatenate([colours[name][keep[name]] for name in compared])
    r = np.concatenate([reference[name][keep[name]] for name in compared])
    every = [e["error"] for e in per_object.values() if not math.isnan(e["error"])]
    return {"pooled": relative_l1(x, r), "median": float(np.median(every)) if every else math.nan,
            "pooled_all_corners": relative_l1(np.concatenate([colours[n] for n in compared]),
                                              np.concatenate([reference[n] for n in compared])),
            "bias": float(x.sum(dtype=np.float64) / r.sum(dtype=np.float64) - 1), "objects": per_object}


def emitter_figures(colours: dict[str, np.ndarray], diffuse: dict[str, np.ndarray],
                    emission: dict[str, np.ndarray], emitters: list[str]) -> dict:
    """An emitter's Goral corners against the reference bake plus Cycles' EMIT bake."""
    return {name: {"goral_mean": colours[name].mean(axis=0).tolist(),
                   "cycles_diffuse_mean": diffuse[name].mean(axis=0).tolist(),
                   "cycles_emit_mean": emission[name].mean(axis=0).tolist(),
                   "error_against_diffuse_plus_emit": relative_l1(colours[name], diffuse[name] + emission[name])}
            for name in emitters}


# ---------------------------------------------------------------------------
# Plot and summary
# ---------------------------------------------------------------------------

def plot(results: dict, path: Path) -> None:
    """Error against seconds, log-log, one panel per error measure."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    titles = {"pooled": "pooled over corners", "median": "median over objects"}
    for axis, measure in zip(axes, MEASURES):
        cycles = results["cycles"]
        axis.plot([c["seconds"] for c in cycles], [c["error"][measure] for c in cycles], "o-",
                  color="tab:blue", label="Cycles bake")
        for c in cycles:
            axis.annotate(f"{c['samples']} spp", (c["seconds"], c["error"][measure]),
                          textcoords="offset points", xytext=(5, 5), fontsize=8)
        baked = [g for g in results["goral"] if "failure" not in g]
        axis.plot([g["wall_seconds"] for g in baked], [g["error"][measure] for g in baked], "s",
                  color="tab:red", label="Goral (process wall time)")
        axis.plot([g["stage_seconds_total"] for g in baked], [g["error"][measure] for g in baked], "s",
                  mfc="none", color="tab:red", label="Goral (sum of report stages)")
        for g in baked:
            speedup = g["speedup"][measure]
            axis.annotate(f"{g['quality']} ({speedup['speedup']:.2g}×{'?' if speedup['extrapolated'] else ''})",
                          (g["wall_seconds"], g["error"][measure]), textcoords="offset points",
                          xytext=(5, -12), fontsize=8, color="tab:red")
        axis.set_xscale("log")
        axis.set_yscale("log")
        axis.margins(0.15)   # room for the labels of the outermost points
        axis.set_xlabel("seconds")
        axis.set_ylabel("relative L1 error")
        axis.set_title(f"Relative L1 per corner, {titles[measure]}")
        axis.grid(True, which="both", alpha=0.3)
        axis.legend(fontsize=8)
    figure.suptitle(f"{Path(results['scene']).name}, {results['corners']['compared']} corners compared "
                    f"(cuts {results['settings']['cuts']}), against a {results['reference']['samples']}-sample "
                    "Cycles bake; ? = extrapolated")
    figure.savefig(path, dpi=100)
    plt.close(figure)


def summary(results: dict) -> str:
    """The figures as a small text table, then the per-object errors."""
    lines = [f"{'baker':<7} {'setting':>8} {'seconds':>9} {'pooled':>8} {'median':>8} {'bias':>8}  notes"]
    row = lambda who, setting, seconds, e: (f"{who:<7} {setting:>8} {seconds:9.2f} {e['pooled']:8.4f} "
                                            f"{e['median']:8.4f} {e['bias']:+8.4f}")
    for c in results["cycles"]:
        lines.append(row("Cycles", f"{c['samples']} spp", c["seconds"], c["error"]))
    for g in results["goral"]:
        if "failure" in g:
            lines.append(f"{'Goral':<7} {g['quality']:>8} {g['wall_seconds']:9.2f}  FAILED: {g['failure']}")
            continue
        notes = f"{g['patches']} patches, stages {g['stage_seconds_total']:.2f} s; equal-error speed-up " + \
            ", ".join(f"{m} {s['speedup']:.3g}×{' (extrapolated)' if s['extrapolated'] else ''}"
                      f" ({s['speedup_sqrt_line']:.3g}× on the 1/√s line"
                      + (f", {s['speedup_noise_corrected']:.3g}× less the reference's noise"
                         if "speedup_noise_corrected" in s else "") + ")"
                      for m, s in g["speedup"].items())
        if "less_reference_noise" in g["error"]:
            notes += "; less the reference's noise " + ", ".join(
                f"{m} {v:.4f}" for m, v in g["error"]["less_reference_noise"].items())
        lines.append(row("Goral", g["quality"], g["wall_seconds"], g["error"]) + "  " + notes)
    runs = [(f"{c['samples']}spp", c["error"]) for c in results["cycles"]] + \
        [(g["quality"], g["error"]) for g in results["goral"] if "failure" not in g]
    lines.append("")
    lines.append(f"{'object':<14} {'corners':>7} {'hidden':>6} " + " ".join(f"{name:>8}" for name, _ in runs))
    for name, facts in results["objects"].items():
        if facts["emitter"]:
            continue
        lines.append(f"{name:<14} {facts['corners']:7d} {facts['hidden_corners']:6d} "
                     + " ".join(f"{e['objects'][name]['error']:8.4f}" for _, e in runs))
    return "\n".join(lines)


# ---------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------

def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", type=Path, default=ROOT / "sample_scenes" / "cornell_box.blend",
                        help="the .blend to subdivide and bake (default: the Cornell box)")
    parser.add_argument("--cuts", type=int, metavar="N",
                        help=f"cuts per edge: a quad becomes (N+1)² quads (default {FULL['cuts']}, "
                        f"quick {QUICK['cuts']})")
    parser.add_argument("--subdivide-emitters", action="store_true",
                        help="cut the emissive objects too (by default they are left as they are)")
    parser.add_argument("--samples", type=int, nargs="+", metavar="N",
                        help=f"samples of the timed Cycles bakes (default {FULL['samples']}, quick {QUICK['samples']})")
    parser.add_argument("--reference-samples", type=int, metavar="N",
                        help=f"samples of the reference bake (default {FULL['reference_samples']}, "
                        f"quick {QUICK['reference_samples']})")
    parser.add_argument("--qualities", nargs="+", choices=("draft", "medium", "high"), metavar="Q",
                        help=f"Goral quality presets (default {FULL['qualities']}, quick {QUICK['qualities']})")
    parser.add_argument("--goral-args", default="", metavar="ARGS",
                        help="more flags for every 'goral bake', one shell-quoted string such as "
                        "'--workers 0'; a single flag without a space needs the '=' form: --goral-args=--quiet")
    parser.add_argument("--bounces", type=int, default=cr.DEFAULT_BOUNCES,
                        help="Cycles' diffuse bounce limit (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=2, help="Cycles bake threads (default: %(default)s)")
    parser.add_argument("--gap", type=float, default=1e-3, metavar="METRES",
                        help="corners this close behind or in front of an emitter's face are not compared "
                        "(default: %(default)s)")
    parser.add_argument("--keep-blends", action="store_true",
                        help="keep the subdivided scene and Goral's baked files in --out")
    parser.add_argument("--out", type=Path, default=Path("out/bench/cycles_bake"),
                        help="folder for results.json, the plot, Goral's reports and logs (default: %(default)s)")
    parser.add_argument("--goral-runs", type=int, default=1, metavar="N",
                        help="bake each quality N times and keep the run of median wall time (default: %(default)s)")
    parser.add_argument("--irradiance", action="store_true",
                        help="compare light without colour: DIRECT + INDIRECT against 'Goral Irradiance'")
    parser.add_argument("--reference-seeds", type=int, default=1, metavar="N",
                        help="bake the reference N times (seeds 1..N) and compare against their mean; "
                        "with 2 or more the reference's own noise is estimated (default: %(default)s)")
    parser.add_argument("--reference-cache", type=Path, metavar="DIR",
                        help="keep reference bakes here between runs")
    parser.add_argument("--quick", action="store_true",
                        help=f"a smoke test: {QUICK['cuts']} cuts, {QUICK['samples']} samples, a "
                        f"{QUICK['reference_samples']}-sample reference, draft only")
    args = parser.parse_args(argv)
    for key, value in (QUICK if args.quick else FULL).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if not args.scene.is_file():
        parser.error(f"--scene {args.scene} does not exist")
    if args.cuts < 0:
        parser.error(f"--cuts must be 0 or more, got {args.cuts}")
    if min(args.samples + [args.reference_samples]) < 1:
        parser.error("sample counts must be at least 1")
    if args.goral_runs < 1:
        parser.error(f"--goral-runs must be at least 1, got {args.goral_runs}")
    if args.reference_seeds < 1:
        parser.error(f"--reference-seeds must be at least 1, got {args.reference_seeds}")
    if args.threads < 1:
        parser.error(f"--threads must be at least 1, got {args.threads}")
    if args.reference_samples <= max(args.samples):
        print(f"warning: the reference ({args.reference_samples} samples) is not above the largest "
              f"bake ({max(args.samples)}); its noise dominates the errors", file=sys.stderr)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    try:
        import matplotlib  # noqa: F401  (checked now, not after minutes of baking)
    except ImportError:
        sys.exit("cycles_bake_compare: matplotlib is missing: .venv/bin/python -m pip install matplotlib")
    started = time.perf_counter()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    facts = run.machine()
    scratch = tempfile.TemporaryDirectory(prefix="goral_bake_compare_")
    blends = out if args.keep_blends else Path(scratch.name)
    blend = blends / "subdivided.blend"

    prepared = prepare(args, blend)
    objects, emitters = prepared["objects"], prepared["emitters"]
    limit = getattr(lighting, "EXACT_EMITTER_TRIANGLES", None)
    if limit is not None and prepared["emitter_triangles"] > limit:
        print(f"warning: the emitters have {prepared['emitter_triangles']} triangles, over the {limit} Goral "
              "integrates exactly: their light goes through its form factors and gather rays instead",
              file=sys.stderr)
    compared = sum(f["corners"] - int(f["hidden"].sum()) for f in objects.values() if not f["emitter"])
    print(f"subdivided {args.scene.name} with {args.cuts} cuts: {sum(f['corners'] for f in objects.values())} "
          f"corners, {compared} compared", flush=True)

    bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
    scene = bpy.context.scene
    meshes = mesh_objects(scene)
    bake_targets(meshes)
    print(f"Cycles reference bake: {args.reference_samples} samples, {args.reference_seeds} seed(s)", flush=True)
    references = [reference_bake(scene, meshes, seed, args) for seed in range(1, args.reference_seeds + 1)]
    reference_seconds = references[0][1]
    reference = {name: np.mean([r[name] for r, _ in references], axis=0) for name in references[0][0]}
    noise = None
    if len(references) > 1:
        # Half the L1 between two bakes is the noise of their mean (see the module's text).
        noise = {m: v / 2 for m, v in errors(references[0][0], references[1][0], objects).items()
                 if m in MEASURES}
        print(f"reference noise (mean of {len(references)}): pooled {noise['pooled']:.4f}, "
              f"median {noise['median']:.4f}", flush=True)
    emission = {}
    if emitters:
        emission, _ = bake_cycles(scene, [bpy.data.objects[name] for name in emitters], "EMIT", 1, 0, args)
    cycles = []
    for samples in args.samples:
        colours, seconds = bake_cycles(scene, meshes, "DIFFUSE", samples, 0, args)
        cycles.append({"samples": samples, "seconds": seconds, "error": errors(colours, reference, objects)})
        print(f"Cycles {samples} samples: {seconds:.2f} s, error pooled {cycles[-1]['error']['pooled']:.4f}",
              flush=True)
    points = {m: [(c["error"][m], c["seconds"]) for c in cycles] for m in MEASURES}

    goral = []
    expected = {name: f["corners"] for name, f in objects.items()}
    for quality in args.qualities:
        runs = [bake_goral(blend, quality, shlex.split(args.goral_args), out, blends / f"goral_{quality}.blend",
                           expected, GORAL_IRRADIANCE if args.irradiance else GORAL)
                for _ in range(args.goral_runs)]
        # The run of median wall time stands for the quality (this machine's noise is ±15 %).
        baked = sorted(runs, key=lambda run: run["wall_seconds"])[len(runs) // 2]
        baked["wall_seconds_runs"] = [run["wall_seconds"] for run in runs]
        colours = baked.pop("colours", None)
        if colours is not None:
            baked["error"] = errors(colours, reference, objects)
            baked["emitters"] = emitter_figures(colours, reference, emission, emitters)
            if noise is not None:
                baked["error"]["less_reference_noise"] = {
                    m: math.sqrt(max(baked["error"][m] ** 2 - noise[m] ** 2, 0.0)) for m in MEASURES}
            baked["speedup"] = {}
            for m in MEASURES:
                seconds, extrapolated = cycles_compare.cycles_seconds_at(baked["error"][m], points[m])
                line = sqrt_line_seconds(baked["error"][m], cycles, m)
                baked["speedup"][m] = {"cycles_seconds": seconds, "extrapolated": extrapolated,
                                       "speedup": seconds / baked["wall_seconds"],
                                       "speedup_stages_only": seconds / baked["stage_seconds_total"],
                                       "cycles_seconds_sqrt_line": line,
                                       "speedup_sqrt_line": line / baked["wall_seconds"]}
                if noise is not None:
                    corrected = sqrt_line_seconds(baked["error"][m], cycles, m, noise[m])
                    baked["speedup"][m]["cycles_seconds_noise_corrected"] = corrected
                    baked["speedup"][m]["speedup_noise_corrected"] = corrected / baked["wall_seconds"]
            print(f"Goral {quality}: {baked['wall_seconds']:.2f} s, error pooled {baked['error']['pooled']:.4f}",
                  flush=True)
        else:
            print(f"Goral {quality} failed: {baked['failure']} (log: {baked['log']})", file=sys.stderr, flush=True)
        goral.append(baked)

    facts["load_average_end"] = os.getloadavg()
    facts["code_end"] = run.code_version()
    results = {
        "command": shlex.join([os.path.relpath(sys.executable), *sys.argv]),
        "quick": args.quick,
        "scene": str(args.scene.resolve()),
        "settings": {"cuts": args.cuts, "subdivide_emitters": args.subdivide_emitters, "gap_m": args.gap,
                     "bounces": args.bounces, "threads": args.threads, "goral_args": args.goral_args,
                     "bake": {"type": "DIFFUSE", "pass_filter": sorted(pass_filter(args)),
                              "target": "VERTEX_COLORS", "attribute": f"{BAKE} (FLOAT_COLOR, CORNER)",
                              "goral_attribute": GORAL_IRRADIANCE if args.irradiance else GORAL},
                     "blender": bpy.app.version_string},
        "machine": facts,
        "corners": {"all": sum(f["corners"] for f in objects.values()), "compared": compared,
                    "hidden_behind_emitters": sum(int(f["hidden"].sum()) for f in objects.values()
                                                  if not f["emitter"]),
                    "emitter_triangles": prepared["emitter_triangles"]},
        "objects": {name: {"corners": f["corners"], "faces": f["faces"], "emitter": f["emitter"],
                           "subdivided": f["subdivided"],
                           "hidden_corners": 0 if f["emitter"] else int(f["hidden"].sum()),
                           "reference_mean": reference[name].mean(axis=0).tolist()}
                    for name, f in objects.items()},
        "excluded_emitters": emitters,
        "reference": {"samples": args.reference_samples, "seeds": list(range(1, args.reference_seeds + 1)),
                      "seconds": reference_seconds, "noise": noise},
        "cycles": cycles,
        "cycles_fit": {m: cycles_compare.log_log_fit(points[m]) for m in MEASURES},
        "goral": goral,
        "total_seconds": time.perf_counter() - started,
    }
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    plot(results, out / "error_vs_time.png")
    scratch.cleanup()
    print(summary(results))
    print(f"reference {reference_seconds:.2f} s; not compared: the emitters ({', '.join(emitters) or 'none'}) "
          f"and {results['corners']['hidden_behind_emitters']} corners within {args.gap} m of their faces")
    print(f"{results['total_seconds']:.0f} s in all; wrote {out / 'results.json'} and error_vs_time.png")
    return 1 if any("failure" in g for g in goral) else 0


if __name__ == "__main__":
    sys.exit(main())
