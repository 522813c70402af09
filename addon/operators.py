"""Goral's operators: Bake (modal from the UI, synchronous from scripts), Cancel, Render
View and Clear. They stay thin: the work is in job.py, export.py and writeback.py."""

from __future__ import annotations

import time
from pathlib import Path

import bpy
import numpy as np
from bpy.props import StringProperty

from ..core import images, render
from ..core.errors import GoralError
from . import hookup, job, modes
from .headless import view_settings
from .lights import export_camera
from .messages import in_panel_words, render_view_unavailable, resolve_unavailable
from . import writeback
from .writeback import IRRADIANCE, RADIANCE

RENDER_IMAGE = "Goral Render"
# How often the modal bake looks at its worker (seconds): what the UI waits at most.
POLL_SECONDS = 0.1
# The status bar between Esc and the worker thread's end (the job it is in finishes first).
CANCELLING = "Cancelling…"


class BakeSteps:
    """What Bake and Re-solve share: synchronous from scripts, modal from the UI; they
    differ only in the earlier bake they reuse."""

    def reuse(self, context):
        return None

    def execute(self, context):
        """Synchronous: for scripts and batch runs (a failure raises RuntimeError with its message)."""
        prepared = _prepare(self, context)
        if prepared is None:
            return {"CANCELLED"}
        work = job.BakeJob(prepared, self.reuse(context), live=False)
        work._run()                     # the same code path as the worker thread, here
        return _finish(self, context, work, work.poll())

    def invoke(self, context, event):
        if not start(self, context, self.reuse(context)):
            return {"CANCELLED"}
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        work = job.running
        if work is None:
            return {"CANCELLED"}
        if event.type == "ESC":
            work.cancel()                   # said once the thread has stopped: the polls below wait for it
            _status(context, CANCELLING)
            return {"RUNNING_MODAL"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        alive = work.running                # looked at first: a thread that has ended has sent all it will
        messages = work.poll()
        self._ended = getattr(self, "_ended", []) + [m for m in messages if m[0] not in ("progress", "preview")]
        if not alive:
            return _finish(self, context, work, self._ended)
        if work.cancelling or self._ended:  # its last message is in, or it was asked to stop: wait for it
            _status(context, CANCELLING if work.cancelling else work.progress.text())
            _redraw(context)
            return {"RUNNING_MODAL"}
        for kind, value in messages:
            if kind == "progress":
                work.progress = value
        previews = [value for kind, value in messages if kind == "preview"]
        if previews:                                   # the newest only: what the light looks like now
            work.showing, radiance = previews[-1]
            with job.own_writes():
                writeback.show_preview(job.receiving(work.prepared), radiance, work.preview_saved)
        _status(context, work.progress.text() + (f" · viewport: {work.showing}" if work.showing else ""))
        _redraw(context)
        return {"RUNNING_MODAL"}


class GORAL_OT_bake(BakeSteps, bpy.types.Operator):
    """Bake diffuse light into the Goral colour attribute of every mesh, by radiosity"""

    bl_idname = "goral.bake"
    bl_label = "Bake Radiosity"
    bl_options = {"REGISTER", "UNDO"}


class GORAL_OT_resolve(BakeSteps, bpy.types.Operator):
    """Solve again after colour, emission or light edits, keeping the last bake's form factors"""

    bl_idname = "goral.resolve"
    bl_label = "Re-solve"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        why = resolve_unavailable(context.scene)
        if why is not None:
            cls.poll_message_set(why)
        return why is None and job.reusable(context.scene) is not None

    def reuse(self, context):
        return job.reusable(context.scene)


class GORAL_OT_cancel(bpy.types.Operator):
    """Stop the running bake; nothing in the scene changes"""

    bl_idname = "goral.cancel"
    bl_label = "Cancel Bake"

    def execute(self, context):
        if job.running is None:
            self.report({"WARNING"}, "no bake is running")
            return {"CANCELLED"}
        job.running.cancel()
        return {"FINISHED"}


class GORAL_OT_render_view(bpy.types.Operator):
    """Render the scene camera with the last bake's light into the "Goral Render" image"""

    bl_idname = "goral.render_view"
    bl_label = "Render View"

    filepath: StringProperty(name="File Path", subtype="FILE_PATH", default="",
                             description="Also save the image here: .exr (linear) or .png (view transform)")

    @classmethod
    def poll(cls, context):
        why = render_view_unavailable(context.scene)
        if why is not None:
            cls.poll_message_set(why)
        return why is None

    def execute(self, context):
        work = job.last
        scene = context.scene
        try:
            camera = export_camera(scene, context.evaluated_depsgraph_get())
            view = view_settings(scene)
            path = Path(bpy.path.abspath(self.filepath)) if self.filepath else None
            if path is not None and path.suffix.lower() not in {".exr", ".png"}:
                raise GoralError(f"{path}: save the render as .exr (linear) or .png (view transform)")
            if path is not None and path.suffix.lower() == ".png":
                images.check_display(view["view"], view["look"], view["display"])
            result = work.result
            clock = time.perf_counter()
            image = render.render(result.geometry, result.node_irradiance, result.checked.scene.sky, camera,
                                  aa=work.prepared.aa, direct=result.pixel_direct()) * job.exposure_scale(scene)
        except GoralError as error:
            self.report({"ERROR"}, in_panel_words(str(error)))
            return {"CANCELLED"}
        shown = _image_datablock(image)
        for area in context.screen.areas if context.screen else ():
            if area.type == "IMAGE_EDITOR":
                area.spaces.active.image = shown
        if path is not None:
            if path.suffix.lower() == ".exr":
                images.write_exr(path, image, half=False)
            else:
                images.write_png(path, image, **view)
        self.report({"INFO"}, f"rendered {image.shape[1]}×{image.shape[0]} in {time.perf_counter() - clock:.1f} s"
                              + (f", saved {path}" if path else ""))
        return {"FINISHED"}


class GORAL_OT_clear(bpy.types.Operator):
    """Remove Goral's colour attributes and render image, and take the bake out of materials
    (restored as they were); your own colour attributes stay"""

    bl_idname = "goral.clear"
    bl_label = "Clear Bake"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        with job.own_writes():           # the materials first: none may read an attribute that is gone
            unhooked = hookup.unhook_all()
        cleared = 0
        for mesh in bpy.data.meshes:
            if mesh.library is not None:
                continue
            for name in (RADIANCE, IRRADIANCE, hookup.EXPORT):
                attribute = mesh.color_attributes.get(name)
                if attribute is not None:
                    mesh.color_attributes.remove(attribute)
                    cleared += name == RADIANCE
        image = bpy.data.images.get(RENDER_IMAGE)
        if image is not None:
            bpy.data.images.remove(image)
        job.last = None
        restored = f" and took it out of {unhooked} materials, restored as they were" if unhooked else ""
        self.report({"INFO"}, f"cleared the bake from {cleared} meshes{restored}")
        return {"FINISHED"}


class GORAL_OT_before_after(bpy.types.Operator):
    """Switch the viewport between the scene's own colours and the bake (Solid shading)"""

    bl_idname = "goral.before_after"
    bl_label = "Before / After"

    def execute(self, context):
        spaces = list(_viewports(context))
        if not spaces:
            self.report({"WARNING"}, "no 3D viewport to switch")
            return {"CANCELLED"}
        back = all(_shows_bake(space.shading) for space in spaces)
        for space in spaces:
            shading = space.shading
            if back:            # exactly what it showed before, Material Preview and Texture colour too
                shading.type, shading.color_type = _before.pop(space.as_pointer(), ("SOLID", "MATERIAL"))
            elif not _shows_bake(shading):
                _show_bake(space)
        self.report({"INFO"}, "showing the scene's own colours" if back else "showing the bake")
        return {"FINISHED"}


# What each 3D viewport showed before Before / After (or a finished bake) switched it to
# the bake, by its space: (shading type, colour type), to switch back to exactly that.
_before: dict[int, tuple[str, str]] = {}


def _viewports(context):
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                yield area.spaces.active


def _shows_bake(shading) -> bool:
    return shading.type == "SOLID" and shading.color_type == "VERTEX"


def _show_bake(space) -> None:
    """Solid shading in attribute colours, what it showed remembered for Before / After."""
    _before[space.as_pointer()] = (space.shading.type, space.shading.color_type)
    space.shading.type, space.shading.color_type = "SOLID", "VERTEX"


def start(operator, context, reuse=None) -> bool:
    """The modal bake's start: the scene read, the worker thread started, a timer to poll it."""
    prepared = _prepare(operator, context)
    if prepared is None:
        return False
    job.running = job.BakeJob(prepared, reuse).start()
    operator._timer = context.window_manager.event_timer_add(POLL_SECONDS, window=context.window)
    _status(context, job.running.progress.text())
    return True


def _prepare(operator, context) -> job.Prepared | None:
    """The scene read for a bake, or None with the reason reported."""
    if job.running is not None and job.running.running:
        operator.report({"ERROR"}, "a bake is already running: wait for it, or cancel it (Esc)")
        return None
    try:
        with modes.object_mode(context):    # read in Object Mode: Edit Mode's edits flushed to the meshes
            return job.prepare(context)
    except GoralError as error:
        operator.report({"ERROR"}, in_panel_words(str(error)))
        return None


def _finish(operator, context, work: job.BakeJob, messages: list) -> set:
    """Ends a bake on the main thread: colours applied on success, nothing touched otherwise."""
    if getattr(operator, "_timer", None) is not None:
        context.window_manager.event_timer_remove(operator._timer)
        operator._timer = None
    if job.running is work:
        job.running = None
    _status(context, None)
    operator._ended = []
    with modes.object_mode(context):        # written in Object Mode: Edit Mode's mesh would overwrite it
        return _ended(operator, context, work, messages)


def _ended(operator, context, work: job.BakeJob, messages: list) -> set:
    """What a bake's end does in Object Mode: the preview gone, the outcome reported, the
    colours written if it succeeded."""
    with job.own_writes():
        writeback.end_preview(work.preview_saved)
    outcome = next(((kind, value) for kind, value in messages if kind not in ("progress", "preview")),
                   ("cancelled", None))
    kind, value = outcome
    if kind == "cancelled":
        operator.report({"WARNING"}, "bake cancelled: nothing in the scene was changed")
        return {"CANCELLED"}
    if kind == "error":
        operator.report({"ERROR"}, in_panel_words(value))
        return {"CANCELLED"}
    if kind == "crash":
        summary, trace = value
        print(trace)                                         # the system console keeps the traceback
        operator.report({"ERROR"}, f"internal error, details in the system console: {summary}")
        return {"CANCELLED"}
    work.result = value
    work.scene_name = context.scene.name
    count, warnings = job.apply(work.prepared, value)
    for message in warnings:
        operator.report({"WARNING"}, in_panel_words(message))
    job.last = work
    job.forget_changes()
    if context.scene.goral.show_colours:
        _show_attribute_colours(context)
    seconds = time.perf_counter() - work.progress.started
    reused = " (form factors kept)" if value.cache_status == "reused" else ""
    if getattr(work, "farm_skipped", False):
        reused += " (ran in Blender: too small for Local Workers to pay for their start)"
    operator.report({"INFO"}, f"baked {len(value.patches)} patches into {count} objects in {seconds:.1f} s{reused}")
    return {"FINISHED"}


def _image_datablock(image: np.ndarray) -> bpy.types.Image:
    """The "Goral Render" image, (re)made at the render's size, linear float."""
    height, width, _ = image.shape
    shown = bpy.data.images.get(RENDER_IMAGE)
    if shown is not None and tuple(shown.size) != (width, height):
        bpy.data.images.remove(shown)
        shown = None
    if shown is None:
        shown = bpy.data.images.new(RENDER_IMAGE, width, height, alpha=True, float_buffer=True)
    rgba = np.ones((height, width, 4), np.float32)
    rgba[..., :3] = image[::-1]                           # Blender keeps the bottom row first
    shown.pixels.foreach_set(rgba.ravel())
    shown.update()
    return shown


def _show_attribute_colours(context) -> None:
    for space in _viewports(context):
        if space.shading.type == "SOLID" and not _shows_bake(space.shading):
            _show_bake(space)


def _status(context, text: str | None) -> None:
    workspace = getattr(context, "workspace", None)
    if workspace is not None:
        workspace.status_text_set(text)


def _redraw(context) -> None:
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type in {"PROPERTIES", "VIEW_3D"}:
                area.tag_redraw()


classes = (GORAL_OT_bake, GORAL_OT_resolve, GORAL_OT_cancel, GORAL_OT_render_view, GORAL_OT_clear,
           GORAL_OT_before_after)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    _register_classes()
    bpy.app.handlers.depsgraph_update_post.append(job.notice_edits)


def unregister() -> None:
    handlers = bpy.app.handlers.depsgraph_update_post
    while job.notice_edits in handlers:
        handlers.remove(job.notice_edits)
    _unregister_classes()
