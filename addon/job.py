"""A bake as Blender's UI runs it: the scene read on the main thread, the engine in a
worker thread, the colours written back on the main thread.

No thread but Blender's own touches ``bpy``: ``prepare`` exports the scene to arrays
before the work starts, ``BakeJob`` runs the engine on them (Embree and numpy release
the GIL, so the viewport stays usable) and speaks only through a queue, and ``apply``
writes the colours after it ends. A cancelled or failed job writes nothing.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import bpy

from ..core import bake as core_bake
from ..core.cache import FormFactorCache
from ..core.errors import GoralError
from .evaluation import as_rendered
from .export import Export, read_scene
from . import preferences
from .headless import BakeOptions, bake_settings, check_size, runner
from .hookup import hooks_lifted, refresh_exports
from .writeback import backlit_warnings, write_back

# The stages a bake reports, in order, with their share of a typical bake's time (for
# one progress bar and its estimate; form factors dominate, as in the paper).
STAGES = {"export": 0.05, "patches": 0.05, "form_factors": 0.5, "solve": 0.1, "gather": 0.25, "writeback": 0.05}
LABELS = {"export": "Exporting", "patches": "Cutting patches", "form_factors": "Form factors", "solve": "Solving",
          "gather": "Final gather", "writeback": "Writing colours", "render": "Rendering"}


class Cancelled(Exception):
    """The user stopped the bake."""


@dataclass
class Prepared:
    """Everything a bake needs, read from Blender on the main thread.

    exported : the scene as arrays and the objects colours go back to
    options : what was asked (the CLI's options: the farm among them)
    settings : the engine's settings; aa : render samples per pixel side
    receivers : names of the objects that get colours (None: all)
    cache : the form-factor cache to use (None: none)
    """

    exported: Export
    options: BakeOptions
    settings: core_bake.BakeSettings
    aa: int
    receivers: set | None = None
    cache: FormFactorCache | None = None


def options_of(scene: bpy.types.Scene) -> BakeOptions:
    """The CLI's options for what the Radiosity panel (``Scene.goral``) and the add-on's
    preferences (the farm) ask."""
    goral = scene.goral
    patch = goral.patch_size * scene.unit_settings.scale_length if goral.patch_size > 0 else None
    return BakeOptions(input=Path(bpy.data.filepath or "untitled.blend"), quality=goral.quality.lower(),
                       patch_size=patch, use_cache=goral.use_cache, **preferences.farm_options())


def prepare(context: bpy.types.Context) -> Prepared:
    """Reads the scene to bake (main thread). Raises GoralError for a scene that cannot be baked."""
    scene = context.scene
    options = options_of(scene)                     # first: a farm that cannot be used stops here

    def read(depsgraph):                            # the scene as its render evaluates it
        check_size(depsgraph, options)              # before exporting what could never be baked
        return read_scene(scene, depsgraph)

    # The reading switches render settings to and fro, and reads the materials with Goral's
    # own hook-ups taken out (Goral never reads its colours back), put back after.
    with own_writes(), hooks_lifted():
        reading = as_rendered(scene, read, context.view_layer)
        exported = reading.finish()
    settings, aa = bake_settings(options, exported.scene, scene.unit_settings.scale_length)
    receivers = None
    if scene.goral.selected_only:
        receivers = {obj.name for obj in context.selected_objects}
        if not receivers:
            raise GoralError("nothing is selected: select the objects to bake, or untick Selected Only")
        if not any(o.original is not None and o.original.name in receivers for o in exported.objects):
            raise GoralError(_no_mesh_selected(context.selected_objects))
    if scene.goral.changed_only:
        from .messages import changed_only_note

        note = changed_only_note(scene)          # every object, said in the bake's warnings
        if note is not None:
            exported.warnings.append(note)
        edited_ones = changed_receivers(scene)
        if edited_ones is not None:
            receivers = edited_ones if receivers is None else receivers & edited_ones
    cache = FormFactorCache(**preferences.cache_options()) if options.use_cache else None
    return Prepared(exported, options, settings, aa, receivers, cache)


def _no_mesh_selected(selected) -> str:
    """Selected Only with none of the baked meshes selected (a light, say): what is, and the fix."""
    from ..core.errors import name_list

    return (f"Selected Only: no mesh to bake is selected, only {name_list([repr(o.name) for o in selected])}: "
            "select the meshes to bake, or untick Selected Only")


def apply(prepared: Prepared, result: core_bake.Bake) -> tuple[int, list[str]]:
    """Writes the colours back (main thread); returns how many objects got them, and warnings."""
    warnings = (list(prepared.exported.warnings) + list(result.warnings)
                + backlit_warnings(prepared.exported.objects, result.backlit))
    scale = exposure_scale(bpy.context.scene)
    with own_writes():
        count = write_back(receiving(prepared), scale * result.corner_radiance, result.corner_irradiance, warnings)
        refresh_exports(bpy.context.scene, bpy.context.scene.goral.exposure)   # Light × Albedo's COLOR_0
    return count, warnings


@contextlib.contextmanager
def own_writes():
    """Goral writing colours: the depsgraph updates that causes are not the artist's edits.
    They are evaluated here, before leaving, so the handler sees them now and lets them by."""
    global writing
    writing = True
    try:
        yield
        bpy.context.evaluated_depsgraph_get()
    finally:
        writing = False


def exposure_scale(scene: bpy.types.Scene) -> float:
    """2^exposure of the Radiosity panel: what the shown colours are scaled by."""
    return 2.0 ** scene.goral.exposure


def receiving(prepared: Prepared) -> list:
    """The exported objects that get colours: all, or the selected ones."""
    objects = prepared.exported.objects
    if prepared.receivers is None:
        return objects
    return [o for o in objects if o.original is not None and o.original.name in prepared.receivers]


@dataclass
class Progress:
    """Where a running bake is, as the panel and the status bar show it."""

    stage: str = "export"
    done: int = 0
    total: int = 1
    started: float = field(default_factory=time.perf_counter)

    @property
    def fraction(self) -> float:
        """Share of the whole bake done, from the stages' typical shares."""
        names = list(STAGES)
        index = names.index(self.stage) if self.stage in STAGES else len(names) - 1
        before = sum(STAGES[name] for name in names[:index])
        within = STAGES.get(self.stage, 0.0) * (self.done / max(self.total, 1))
        return min(before + within, 1.0)

    def text(self) -> str:
        elapsed = time.perf_counter() - self.started
        fraction = self.fraction
        left = f", about {elapsed * (1 - fraction) / fraction:.0f} s left" if fraction > 0.05 else ""
        return f"{LABELS.get(self.stage, self.stage)} {self.done}/{self.total}{left}"


class BakeJob:
    """The engine on a prepared scene, in a worker thread.

    Messages come back through ``poll()``: ("progress", Progress) and ("preview", (what,
    corner radiance)) for the live preview, then one of
    ("done", Bake), ("cancelled", None), ("error", one-line message) or
    ("crash", (summary, traceback)). ``cancel()`` makes the engine stop at its next
    job boundary: jobs already running finish, no later one starts.
    """

    def __init__(self, prepared: Prepared, reuse: core_bake.Bake | None = None, live: bool = True):
        self.prepared = prepared
        self.reuse = reuse
        self.live = live                    # send the live preview (a script's bake has no viewport to show it)
        self.showing = ""                   # what the live preview shows now
        self.progress = Progress()
        self.result: core_bake.Bake | None = None
        self.scene_name = ""
        self.preview_saved: dict = {}       # what the live preview changed, to restore
        self._messages: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="goral-bake", daemon=True)

    def start(self) -> BakeJob:
        self._thread.start()
        return self

    def cancel(self) -> None:
        self._stop.set()

    @property
    def cancelling(self) -> bool:
        """Asked to stop: the thread may still be finishing the job it is in."""
        return self._stop.is_set()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> bool:
        """Waits for the worker thread to end; whether it has."""
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def poll(self) -> list[tuple]:
        """Messages since the last poll (main thread)."""
        messages = []
        while True:
            try:
                messages.append(self._messages.get_nowait())
            except queue.Empty:
                return messages

    def _tick(self, stage: str, done: int, total: int) -> None:
        if self._stop.is_set():
            raise Cancelled
        self._messages.put(("progress", Progress(stage, done, total, self.progress.started)))

    def _preview(self, what: str, radiance) -> None:
        if self._stop.is_set():
            raise Cancelled
        self._messages.put(("preview", (what, radiance)))

    def _run(self) -> None:
        try:
            self._tick("patches", 0, 1)
            notes: list[str] = []                               # a farm lost mid-bake, say
            with runner(self.prepared.options, announce=notes.append) as run:   # this process, or the farm
                result = core_bake.bake(self.prepared.exported.scene, self.prepared.settings, run=run,
                                        progress=self._tick, cache=self.prepared.cache, reuse=self.reuse,
                                        preview=self._preview if self.live else None)
            result.warnings.extend(notes)
            self.farm_skipped = getattr(run, "started", None) is False     # Local Workers that would not pay
            if self._stop.is_set():
                raise Cancelled
            self._messages.put(("done", result))
        except Cancelled:
            self._messages.put(("cancelled", None))
        except GoralError as error:
            self._messages.put(("error", str(error)))
        except Exception as error:                                  # a bug: summary in the UI, trace in the console
            self._messages.put(("crash", (f"{type(error).__name__}: {error}", traceback.format_exc())))


# The bake running now (one at a time), and the last one that finished: Render View and
# Re-solve use what it keeps (geometry, form factors, node light).
running: BakeJob | None = None
last: BakeJob | None = None
# Whether materials, lights or the world changed since ``last`` (Re-solve lights up);
# which objects were edited since then, and whether a light or the world was (Changed Only).
edited = False
changed: set = set()
lights_changed = False
writing = False


def reusable(scene: bpy.types.Scene) -> core_bake.Bake | None:
    """The last bake's result, if it was of this scene: a re-solve keeps its form factors
    when the geometry is the same (the engine checks that itself)."""
    if last is None or last.result is None or last.scene_name != scene.name:
        return None
    return last.result


@bpy.app.handlers.persistent
def notice_edits(scene, depsgraph) -> None:
    """Depsgraph handler: the panel's pre-flight looks again; the bake is marked stale when
    shading changes (it never re-bakes by itself); edited objects are noted for Changed Only."""
    global edited, lights_changed
    from . import preflight

    preflight.forget()
    if last is None or writing:
        return
    for update in depsgraph.updates:
        block = getattr(update.id, "original", update.id)
        if isinstance(block, (bpy.types.Light, bpy.types.World)) or (
                isinstance(block, bpy.types.Object) and block.type == "LIGHT"):
            lights_changed = edited = True
        elif isinstance(block, bpy.types.Object):
            changed.add(block.name)
        elif isinstance(block, bpy.types.Mesh):
            changed.update(o.name for o in scene.objects if o.data == block)
        elif isinstance(block, (bpy.types.Material, bpy.types.NodeTree)):
            edited = True
            changed.update(o.name for o in scene.objects
                           if any(slot.material is not None and (slot.material == block or slot.material.node_tree
                                                                 == block) for slot in o.material_slots))


def changed_receivers(scene: bpy.types.Scene) -> set | None:
    """The objects Changed Only gives colours to (None: all, after a light or world edit)."""
    if last is None or lights_changed:
        return None
    if not changed:
        raise GoralError("nothing changed since the last bake: edit an object, or untick Changed Only")
    return set(changed)


def forget_changes() -> None:
    global edited, lights_changed
    edited = lights_changed = False
    changed.clear()
