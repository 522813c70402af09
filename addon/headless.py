"""The headless bake: .blend in; colour attributes, images and a report out.

Every output is computed before the first one is written, and each is written to a
temporary name then moved into place, so a failed bake leaves no user file behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import bpy
import numpy as np

from .. import __version__
from ..progress import quiet_stdout
from ..core import bake as core_bake
from ..core import images, render
from ..core.cache import FormFactorCache
from ..core.errors import SceneError
from ..core.formfactors import FormFactorSettings
from ..core.check.baseline import SETTINGS
from .evaluation import as_rendered
from .export import read_scene
from .hookup import hooks_lifted, refresh_exports
from .lights import check_camera, export_camera
from . import outputs
from .outputs import Output, UsageError, check_input, move_into_place, prepare
from .writeback import backlit_warnings, write_back, write_copies

# Quality presets. Patch size is a fraction of the scene's bounding-box diagonal, so a
# preset suits a room and a tabletop alike; --patch-size gives metres instead.
# samples: analytic points per patch edge (dense); rays: per patch (sparse); gather:
# rays per shading node of the final gather; refine: rounds of adaptive refinement.
# A preset's patch size (not one named with --patch-size, which is the artist's own) cuts
# a face's side longer than half a patch in two (core/patches.py ``pieces``): small
# objects' faces (a box on a shelf) are then never one patch whose nodes all sit on its
# rim. +3.6 % patches and +3 % time on the furnished room.
SPLIT_OVER = 0.5


def split_over(named_patch_size) -> float:
    return 0.0 if named_patch_size else SPLIT_OVER
QUALITY = {
    "draft": {"patch_fraction": 1 / 12, "samples": 1, "rays": 64, "gather": 64, "refine": 0,
              "tolerance": 1e-3, "aa": 1},
    "medium": {"patch_fraction": 1 / 24, "samples": 2, "rays": 256, "gather": 256, "refine": 1,
               "tolerance": 1e-4, "aa": 4, "pixel_emitters": True},
    "high": {"patch_fraction": 1 / 48, "samples": 3, "rays": 1024, "gather": 1024, "refine": 2,
             "tolerance": 1e-6, "aa": 4, "pixel_emitters": True},
}


@dataclass
class BakeOptions:
    """What ``python -m goral bake`` was asked to do (see its --help)."""

    input: Path
    output: Path | None = None
    renders: list[Path] = field(default_factory=list)
    resolution: tuple[int, int] | None = None
    quality: str = "medium"
    patch_size: float | None = None
    aa: int | None = None
    method: str = "auto"
    rays: int | None = None
    gather_rays: int | None = None
    memory_budget: int | None = None
    refine: int | None = None
    element_budget: int | None = None
    form_factors: str = "analytic"
    solver: str | None = None
    seed: int = 0
    frame: int | None = None
    cache: Path | None = None
    use_cache: bool = True
    report: Path | None = None
    bake_copies: bool = False
    autoexec: bool = False                         # run the file's Python drivers (a trusted file)
    scheduler: str | None = None
    workers: int | None = None
    tls_dir: Path | None = None
    timeout: float = 60.0
    worker_memory: str = "4GiB"                    # per worker of a local farm
    farm_always: bool | None = None                # None: a farm for every stage once --workers or --scheduler is given
    on_farm_loss: str = "local"                    # finish here when the farm is lost, or "fail"
    quiet: bool = False                            # Blender's own lines on stdout kept out too


MAX_FRAME = 1_048_574           # Blender's MAXFRAME


def check_values(options: BakeOptions) -> None:
    """Refuse numbers no bake takes, by the flag that gives them (for `goral check`, the
    baseline's settings give most of them)."""
    if options.aa is not None and options.aa < 1:
        raise UsageError(f"--aa must be at least 1, got {options.aa}")
    if options.patch_size is not None and not options.patch_size > 0:
        raise UsageError(f"--patch-size must be a positive number of metres, got {options.patch_size}")
    for key, least in (("rays", 1), ("gather_rays", 0), ("refine", 0), ("element_budget", 1), ("workers", 0),
                       ("seed", 0)):
        value = getattr(options, key)
        if value is not None and value < least:
            raise UsageError(f"--{key.replace('_', '-')} must be at least {least}, got {value}")
    if not options.timeout > 0:
        raise UsageError(f"--timeout must be more than 0 seconds, got {options.timeout}")
    if options.frame is not None and abs(options.frame) > MAX_FRAME:
        raise UsageError(f"--frame must be between -{MAX_FRAME} and {MAX_FRAME} (Blender's frame range), "
                         f"got {options.frame}")


def check_paths(options: BakeOptions) -> Path:
    """Refuse bad inputs and outputs before any work (unwritable, too long, a folder, the
    input or each other: see outputs.py); returns the .blend to write."""
    check_input(options.input)
    for path in options.renders:
        if path.suffix.lower() not in {".exr", ".png"} and not path.is_dir():   # a folder: said below
            raise UsageError(f"--render {path}: use a .exr (linear radiance) or .png (display) path")
    files = output_files(options)
    prepare(options.input, files)
    return files[0].path


def output_files(options: BakeOptions) -> list[Output]:
    """Every file the bake writes, the .blend first."""
    source = options.input
    blend = Output("-o", options.output or source.with_name(f"{source.stem}_baked.blend"), blend=True,
                   default=options.output is None)
    return [blend, *(Output("--render", path) for path in options.renders),
            *([Output("--report", options.report)] if options.report else [])]


def check_size(depsgraph, options: BakeOptions) -> None:
    """Refuse, before the export, a bake that cannot fit the memory budget: first from the
    meshes' faces alone (a patch is never coarser than a face; counting them costs
    nothing, exporting ten million of them costs gigabytes), then from the patches the
    faces are cut into at the patch size (the pre-flight's count), refined up to the
    element budget, with the camera render and its outputs on top. The add-on's Bake
    calls it too (job.prepare)."""
    import math

    from ..core import methods
    from ..core.render import RenderSize
    from .lights import hidden_from_render
    from .preflight import face_sizes

    faces = sum(len(instance.object.data.polygons) for instance in depsgraph.object_instances
                if instance.object.type == "MESH" and not hidden_from_render(instance))
    preset = QUALITY[options.quality]
    settings = FormFactorSettings(samples=preset["samples"], rays=options.rays or preset["rays"])
    gather = preset["gather"] if options.gather_rays is None else options.gather_rays
    try:
        methods.plan(options.method, max(faces, 1), settings, options.memory_budget, gather, options.solver)
    except SceneError as error:
        raise SceneError(f"the scene has {faces:,} faces, each at least one patch: {error}") from None
    scene = depsgraph.scene
    unit = scene.unit_settings.scale_length
    sizes = face_sizes(depsgraph)
    metres = (options.patch_size if options.patch_size is not None
              else sizes.patch_size(None, preset) * unit)
    if not (math.isfinite(metres) and metres > 0):
        return                                         # coordinates not finite: the export names them

    def count_at(size: float) -> float:                # patches at a patch size in metres
        return sizes.count(size / unit, split_over(options.patch_size))

    render = None
    if options.renders:
        percent = scene.render.resolution_percentage / 100
        width, height = options.resolution or (max(1, int(scene.render.resolution_x * percent)),
                                               max(1, int(scene.render.resolution_y * percent)))
        render = RenderSize(width, height, options.aa or preset["aa"],
                            png=any(path.suffix.lower() == ".png" for path in options.renders))
    methods.plan(options.method, max(count_at(metres), 1), settings, options.memory_budget, gather, options.solver,
                 refine_passes=preset["refine"] if options.refine is None else options.refine,
                 element_budget=options.element_budget, render=render, count_at=count_at, patch_size=metres)


def open_blend(path: Path, autoexec: bool = False) -> None:
    """Open the scene to bake; a file Blender cannot read is a bad input, named with why.
    ``autoexec`` trusts the file to run its Python (drivers, registered scripts); without
    it, what the preferences say holds (off in a fresh Blender and in the bpy module)."""
    trust = {"use_scripts": True} if autoexec else {}
    try:
        bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, **trust)
    except RuntimeError as error:
        # Blender's message is "Error: <why>" plus context lines; the first says it.
        why = next((line.strip() for line in str(error).splitlines() if line.strip()), "unreadable")
        why = why.removeprefix("Error:").strip().rstrip(".")
        raise UsageError(f"{path} is not a .blend Blender can open ({why}): it may be damaged or cut short; "
                         "open it in Blender, or give another file") from None


def bake_file(options: BakeOptions, progress=None, warn=print, started: float | None = None) -> dict:
    """Bake one .blend headlessly; returns the report (also written with --report).

    ``started`` is when the process began (``time.time()``): the report's "start" stage
    is the time until here (Python, bpy and Goral's imports)."""
    seconds = {"start": 0.0 if started is None else max(0.0, time.time() - started)}
    check_values(options)
    output = check_paths(options)
    clock = time.perf_counter()
    with quiet_stdout(options.quiet):    # Blender's "Read blend: …"
        open_blend(options.input, options.autoexec)
    seconds["open"] = time.perf_counter() - clock
    clock = time.perf_counter()
    scene = bpy.context.scene
    if options.frame is not None:
        scene.frame_set(options.frame)
    if options.renders:
        check_camera(scene)

    def read(depsgraph):                  # the scene as its render evaluates it
        check_size(depsgraph, options)
        camera = export_camera(scene, depsgraph, options.resolution) if options.renders else None
        return read_scene(scene, depsgraph), camera

    with hooks_lifted():                  # a file saved with Use Bake in Materials: never read back
        reading, camera = as_rendered(scene, read)
        exported = reading.finish()
    view = view_settings(scene)
    if any(p.suffix.lower() == ".png" for p in options.renders):
        images.check_display(view["view"], view["look"], view["display"])
    settings, aa = bake_settings(options, exported.scene, scene.unit_settings.scale_length)
    seconds["export"] = time.perf_counter() - clock
    _stage_done(progress, "export")

    cache = FormFactorCache(options.cache) if options.use_cache else None
    with runner(options, announce=warn) as run:
        farm = getattr(run, "seconds", None)        # a farm's start and stop (None: jobs run here)
        if getattr(run, "always", False):
            run.start()                             # a farm the bake was told to use: a stage of its own
        result = core_bake.bake(exported.scene, settings, run=run, progress=progress, cache=cache,
                                announce=getattr(progress, "note", None))
        for stage in ("patches", "form_factors", "solve", "gather", "refine"):
            seconds[stage] = result.seconds.get(stage, 0.0)           # form factors of a cache hit: its load
        if farm is not None:
            seconds["farm_start"] = farm["start"]
            within = FARM_STARTED_IN.get(run.started_for)           # started on demand, inside that stage
            if within is not None:
                seconds[within] = max(0.0, seconds[within] - farm["start"])
        _stage_done(progress, "solve")

        clock = time.perf_counter()
        image = None
        if camera is not None:
            image = render.render(result.geometry, result.node_irradiance, result.checked.scene.sky, camera,
                                  aa=aa, seed=options.seed, run=run, progress=progress,
                                  direct=result.pixel_direct())
        seconds["render"] = time.perf_counter() - clock
        clock = time.perf_counter()
    if farm is not None:
        seconds["farm_stop"] = time.perf_counter() - clock

    clock = time.perf_counter()
    warnings = exported.warnings + result.warnings + backlit_warnings(exported.objects, result.backlit)
    if options.bake_copies:
        write_copies(exported.objects, result.patches, result.node_radiance, result.node_irradiance, result.shown)
    else:
        write_back(exported.objects, result.corner_radiance, result.corner_irradiance, warnings)
        refresh_exports(scene)            # Light × Albedo's COLOR_0, at the exposure it was hooked up with
    seconds["writeback"] = time.perf_counter() - clock
    _stage_done(progress, "writeback")
    for message in warnings:
        warn(message)
    report = _report(result, exported, seconds, scene.unit_settings.scale_length)
    report["settings"] = recorded_settings(options, image)
    if options.report is not None:          # where `goral check` finds them, wherever it runs
        report["renders"] = [_relative(path, options.report.parent) for path in options.renders]
    if farm is not None:                  # where the jobs ran, and each measured choice
        report["farm"] = {"started": bool(run.started), "started_for": run.started_for,
                          "decisions": run.decisions}
    _write_outputs(output, options, image, view, report)
    return report


# The report's stages, in the order a bake runs them: spans of the command's wall time that
# do not overlap, so together they account for it (refinement passes summed; "passes"
# has each one's own).
STAGES = ("start", "open", "export", "farm_start", "patches", "form_factors", "solve", "gather", "refine",
          "render", "farm_stop", "writeback", "save")
# The stage a farm started on demand falls in, by the job it was started for: its start
# is taken out of that stage and counted as "farm_start".
FARM_STARTED_IN = {"compute_block": "form_factors", "gather_block": "gather"}


def runner(options: BakeOptions, announce=None):
    """Where jobs run: here (--workers 0), a local farm on demand, or the given scheduler;
    ``announce`` hears, in one line, a farm lost mid-bake and the bake finishing here."""
    if options.workers == 0 and options.scheduler is None:
        return contextlib.nullcontext(core_bake.run_here)
    from ..farm.session import OnDemandFarm

    return OnDemandFarm(options.scheduler, options.workers, options.tls_dir, options.timeout,
                        options.worker_memory, options.on_farm_loss, announce, always=options.farm_always)


def _stage_done(progress, stage: str) -> None:
    """Stages that are not split into jobs report once, when they end."""
    if progress is not None:
        progress(stage, 1, 1)


def bake_settings(options: BakeOptions, scene, unit_scale: float):
    """The engine's settings, and render samples per pixel side, for these options and scene."""
    preset = QUALITY[options.quality]
    if options.patch_size is not None:
        patch_size = options.patch_size / unit_scale   # metres → scene units
    else:
        extent = np.ptp(scene.vertices, axis=0)
        patch_size = float(np.linalg.norm(extent)) * preset["patch_fraction"]
    ff = FormFactorSettings(method=options.form_factors, samples=preset["samples"],
                            rays=options.rays or preset["rays"], seed=options.seed)
    gather_rays = preset["gather"] if options.gather_rays is None else options.gather_rays
    settings = core_bake.BakeSettings(patch_size=patch_size, split_over=split_over(options.patch_size),
                                      method=options.method,
                                      form_factors=ff,
                                      solver=options.solver, tolerance=preset["tolerance"],
                                      gather_rays=gather_rays, memory_budget=options.memory_budget,
                                      refine_passes=preset["refine"] if options.refine is None else options.refine,
                                      element_budget=options.element_budget,
                                      pixel_emitters=preset.get("pixel_emitters", False))
    return settings, options.aa or preset["aa"]


def view_settings(scene) -> dict:
    view = scene.view_settings
    return {"view": view.view_transform, "look": view.look, "exposure": view.exposure,
            "gamma": view.gamma, "display": scene.display_settings.display_device}


def _report(result, exported, seconds: dict, unit_scale: float) -> dict:
    patches = result.patches
    front = result.shown
    owner = result.checked.scene.object_id[patches.face]
    radiance = result.patch_radiance
    objects = {}
    for index, exported_object in enumerate(exported.objects):
        mine = front & (owner == index)
        area = float(patches.areas[mine].sum())
        mean = (patches.areas[mine, None] * radiance[mine]).sum(axis=0) / max(area, 1e-300)
        objects[exported_object.key] = {"area_m2": area * unit_scale ** 2,
                                        "mean_radiance": [float(x) for x in mean]}
    return {
        "goral_version": __version__,
        "blender_version": bpy.app.version_string,
        "patches": len(patches),
        "elements": result.elements,
        "rays": int(result.rays),
        "method": result.method,
        "stages": {k: float(seconds.get(k, 0.0)) for k in STAGES},
        "passes": [{k: float(v) for k, v in one.items()} for one in result.passes],
        "solver": {"method": result.solution.method, "iterations": int(result.solution.iterations),
                   "residual": float(result.solution.residual)},
        "form_factor_cache": result.cache_status,
        "gather_cache": result.gather_cache_status,
        "bright_patches": 0 if result.bright is None else len(result.bright.columns),
        "skipped_faces": result.checked.skipped_faces,
        "objects": objects,
    }


def recorded_settings(options: BakeOptions, image) -> dict:
    """What the bake was asked for, as `goral check` bakes it again (core/check/baseline.py):
    None where the scene or the preset decided; the resolution as rendered."""
    settings = {key: getattr(options, key) for key in SETTINGS}
    if image is not None:
        settings["resolution"] = [image.shape[1], image.shape[0]]
    elif options.resolution is not None:
        settings["resolution"] = list(options.resolution)
    return settings


def _relative(path: Path, folder: Path) -> str:
    """``path`` relative to ``folder``, with forward slashes (a baseline made on Windows
    is read on Linux); absolute where there is no relative path (another drive)."""
    try:
        return Path(os.path.relpath(path.absolute(), folder.absolute())).as_posix()
    except ValueError:
        return path.absolute().as_posix()


def _write_outputs(output: Path, options: BakeOptions, image, view: dict, report: dict) -> None:
    """Write every output under a temporary name first; move them all into place at the end."""
    staged: list[tuple[Path, Path]] = []
    clock = time.perf_counter()

    def stage(final: Path) -> Path:
        """A temporary name for ``final``, noted before anything is written to it (a
        signal in between leaves nothing behind)."""
        staged.append((outputs.temporary(final), final))
        return staged[-1][0]

    try:
        for path in options.renders:
            temporary = stage(path)
            if path.suffix.lower() == ".exr":
                images.write_exr(temporary, image, half=False)
            else:
                images.write_png(temporary, image, **view)
        temporary = stage(output)
        temporary.unlink()                                    # Blender backs up a file it overwrites
        bpy.context.preferences.filepaths.save_version = 0    # and would leave .blend1 copies
        with quiet_stdout(options.quiet):    # Blender's "Info: Saved copy as …"
            bpy.ops.wm.save_as_mainfile(filepath=str(temporary), copy=True, compress=True)
        report["stages"]["save"] = time.perf_counter() - clock        # the renders and the .blend
        if options.report:
            stage(options.report).write_text(json.dumps(report, indent=2) + "\n")
        move_into_place(staged)
    finally:
        for temporary, _ in staged:
            temporary.unlink(missing_ok=True)
