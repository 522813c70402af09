"""The Radiosity panel in Properties → Render: it lays out settings and calls operators."""

from __future__ import annotations

import bpy

from . import job, preflight
from .messages import changed_only_note, render_view_unavailable, resolve_unavailable

# A problem's icon by its level, as Blender's own reports show them.
ICONS = {"ERROR": "CANCEL", "WARNING": "ERROR", "INFO": "INFO"}


class RenderPanel:
    """Where Goral's panels live (Properties → Render), laid out as Blender's own are."""

    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "render"


def split(layout):
    """Labels left, values right, no animation dots: Blender's property panels' layout."""
    layout.use_property_split = True
    layout.use_property_decorate = False
    return layout


class GORAL_PT_radiosity(RenderPanel, bpy.types.Panel):
    bl_label = "Radiosity"

    def draw(self, context):
        layout = split(self.layout)
        settings = context.scene.goral
        work = job.running
        if work is not None:
            row = layout.row(align=True)
            row.progress(factor=work.progress.fraction, type="BAR", text=work.progress.text())
            row.operator("goral.cancel", text="", icon="CANCEL")
            if work.showing:
                layout.label(text=f"Preview: {work.showing}", icon="SHADING_SOLID")
        else:
            row = layout.row(align=True)
            row.scale_y = 1.5
            row.operator("goral.bake", icon="RENDER_STILL")
            resolve = row.row(align=True)
            why = resolve_unavailable(context.scene)
            resolve.enabled = why is None
            resolve.alert = why is None and job.edited     # lights up after colour or light edits
            resolve.operator("goral.resolve", icon="FILE_REFRESH")
            if why is not None:
                layout.label(text=why, icon="INFO")
        column = layout.column()
        column.enabled = work is None
        column.prop(settings, "quality")
        column.prop(settings, "patch_size")
        column.prop(settings, "selected_only")
        column.prop(settings, "changed_only")
        note = changed_only_note(context.scene)
        if note is not None:
            column.label(text=note, icon="ERROR")
        if work is None:
            found = preflight.check(context)
            box = layout.box()
            box.label(text=f"About {found.patches:,} patches, {_size(found.memory)}, {found.seconds:.0f} s "
                           f"({found.method})", icon="INFO")
            for level, message in found.problems:
                box.label(text=message, icon=ICONS.get(level, "INFO"))


def _size(size: int) -> str:
    return f"{size / 2 ** 30:.1f} GiB" if size >= 2 ** 30 else f"{size / 2 ** 20:.0f} MiB"


class GORAL_PT_radiosity_output(RenderPanel, bpy.types.Panel):
    bl_label = "Output"
    bl_parent_id = "GORAL_PT_radiosity"

    def draw(self, context):
        layout = split(self.layout)
        settings = context.scene.goral
        layout.prop(settings, "exposure")
        layout.prop(settings, "show_colours")
        layout.prop(settings, "use_cache")
        layout.operator("goral.before_after", icon="SPLIT_HORIZONTAL")
        row = layout.row(align=True)
        view = row.row(align=True)
        why = render_view_unavailable(context.scene)
        view.enabled = why is None
        view.operator("goral.render_view", icon="IMAGE")
        row.operator("goral.clear", icon="TRASH")
        if why is not None:
            layout.label(text=why, icon="INFO")
        row = layout.row(align=True)
        row.operator_menu_enum("goral.hook_up", "mode", icon="NODE_MATERIAL")
        row.operator("goral.unhook", text="", icon="X")


classes = (GORAL_PT_radiosity, GORAL_PT_radiosity_output)
register, unregister = bpy.utils.register_classes_factory(classes)
