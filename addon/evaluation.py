"""The scene as a render sees it: a depsgraph evaluated in render mode, not the viewport's.

Modifiers keep separate viewport and render settings (a Subdivision modifier's Levels
Viewport and Render, Simplify's two levels, Show in Viewport against Show in Render) and
objects are shown in the viewport and in renders by separate switches (the eye, the
monitor, an excluded collection, against Disable in Renders). Cycles renders what the
render-mode evaluation gives; ``context.evaluated_depsgraph_get()`` is the viewport's.
Python has no constructor for a render-mode depsgraph: Blender hands one to a render
engine's ``render()``. So a render engine of Goral's, registered only while it reads,
is asked to "render" the scene, and reads it there. It draws nothing, and no pixel
buffer is made: its render returns before asking for one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

import bpy

from ..core.errors import GoralError

T = TypeVar("T")


class GORAL_RE_read_scene(bpy.types.RenderEngine):
    """Reads the render-mode depsgraph for ``as_rendered``; never shown as an engine."""

    bl_idname = "GORAL_READ_SCENE"
    bl_label = "Goral (reading the scene)"
    reader: Callable | None = None
    outcome: list = []

    def render(self, depsgraph):
        cls = type(self)
        try:
            cls.outcome = [True, cls.reader(depsgraph)]
        except BaseException as error:        # Blender would print it and carry on: keep it to raise
            cls.outcome = [False, error]


def as_rendered(scene: bpy.types.Scene, read: Callable[[bpy.types.Depsgraph], T],
                view_layer: bpy.types.ViewLayer | None = None) -> T:
    """``read(depsgraph)`` on the scene evaluated as its render evaluates it (the active
    view layer, the current frame); returns what ``read`` returns, raises what it raises.

    The depsgraph and its evaluated data live only during ``read``: copy what is needed.
    The scene's settings changed to get there (render engine, camera, compositing) are
    put back, whatever happens.
    """
    if bpy.app.is_job_running("RENDER"):
        raise GoralError("a render is running: wait for it to finish (or stop it), then bake")
    layer = view_layer or bpy.context.view_layer
    if layer.name not in scene.view_layers:
        layer = scene.view_layers[0]
    render = scene.render
    kept = {"engine": render.engine, "use_compositing": render.use_compositing,
            "use_sequencer": render.use_sequencer}
    camera, layer_used = scene.camera, layer.use
    images = set(bpy.data.images)                  # the render leaves a Render Result image
    registered = not GORAL_RE_read_scene.is_registered
    if registered:
        bpy.utils.register_class(GORAL_RE_read_scene)
    GORAL_RE_read_scene.reader, GORAL_RE_read_scene.outcome = read, []
    try:
        # A render needs a camera to start; any object will do for reading (it is put back).
        if scene.camera is None and len(scene.objects):
            scene.camera = scene.objects[0]
        render.engine = GORAL_RE_read_scene.bl_idname
        render.use_compositing = render.use_sequencer = False     # nothing to composite
        layer.use = True
        if scene.camera is None:                   # an empty scene: nothing a render would see
            return read(bpy.context.evaluated_depsgraph_get())
        bpy.ops.render.render(layer=layer.name, scene=scene.name)
    finally:
        scene.camera, layer.use = camera, layer_used
        for name, value in kept.items():
            setattr(render, name, value)
        GORAL_RE_read_scene.reader = None
        for image in set(bpy.data.images) - images:
            bpy.data.images.remove(image)
        if registered:
            bpy.utils.unregister_class(GORAL_RE_read_scene)
    outcome, GORAL_RE_read_scene.outcome = GORAL_RE_read_scene.outcome, []
    if not outcome:
        raise GoralError(f"Blender did not evaluate scene {scene.name!r} for render: check that view layer "
                         f"{layer.name!r} can render")
    succeeded, value = outcome
    if not succeeded:
        raise value
    return value
