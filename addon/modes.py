"""Edit Mode around a bake: the scene is read and the colours written in Object Mode, as
Blender's own bake does, and the artist is put back in Edit Mode after.

In Edit Mode a mesh's edits live in its edit-mesh: the mesh itself has the corners it had
when Edit Mode began (reading it gives the old shape, writing colours of the new one to it
fails for a length), and leaving Edit Mode writes the edit-mesh over it (colours written
meanwhile are lost). Leaving Edit Mode first flushes the edits; coming back loads the
written colours into the edit-mesh.
"""

from __future__ import annotations

import contextlib

import bpy


def _editing(context) -> bool:
    obj = getattr(context, "active_object", None) or context.view_layer.objects.active
    return obj is not None and obj.mode == "EDIT"


@contextlib.contextmanager
def object_mode(context):
    """Object Mode for the body (reading the scene, writing colours), then Edit Mode again
    if the active object was in it; nothing changes outside Edit Mode."""
    if not _editing(context):
        yield
        return
    bpy.ops.object.mode_set(mode="OBJECT")
    try:
        yield
    finally:
        obj = context.view_layer.objects.active
        if obj is not None and obj.name in context.view_layer.objects and bpy.ops.object.mode_set.poll():
            bpy.ops.object.mode_set(mode="EDIT")
