"""The Radiosity panel's settings: one PropertyGroup at ``Scene.goral``."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, PointerProperty

from .headless import QUALITY

QUALITIES = [
    ("DRAFT", "Draft", "Large patches, few rays: seconds, for blocking out light "
     f"(patches 1/{round(1 / QUALITY['draft']['patch_fraction'])} of the scene's size)"),
    ("MEDIUM", "Medium", "The default: patches 1/24 of the scene's size, one round of refinement"),
    ("HIGH", "High", "Small patches, many rays, two rounds of refinement: for final bakes"),
]


def _retone(settings, context) -> None:
    """Exposure changed: the colours of the last bake written again, scaled (no re-solve)."""
    from . import job

    if job.reusable(context.scene) is not None:
        job.apply(job.last.prepared, job.last.result)


class GoralSettings(bpy.types.PropertyGroup):
    """What a Radiosity bake of this scene is asked to do."""

    quality: EnumProperty(name="Quality", items=QUALITIES, default="MEDIUM",
                          description="Preset of patch size, rays and refinement (the CLI's --quality)")
    patch_size: FloatProperty(name="Patch Size", subtype="DISTANCE", unit="LENGTH", default=0.0, min=0.0,
                              soft_max=10.0, precision=3,
                              description="Largest patch edge; 0 takes it from the quality preset "
                                          "(a share of the scene's size)")
    selected_only: BoolProperty(name="Selected Only", default=False,
                                description="Write colours to the selected objects only; the rest of the "
                                            "scene still casts and receives light")
    changed_only: BoolProperty(name="Changed Only", default=False,
                               description="Write colours only to the objects edited since the last bake "
                                           "(all of them after a light or world edit); the rest still "
                                           "casts and receives light")
    use_cache: BoolProperty(name="Cache Form Factors", default=True,
                            description="Keep form factors on disk, so bakes of the same geometry skip them")
    exposure: FloatProperty(name="Exposure", default=0.0, soft_min=-10.0, soft_max=10.0, precision=2,
                            update=_retone,
                            description="Stops by which the baked colours and Render View are scaled "
                                        "(2^exposure), applied without solving again; 0 keeps Cycles' units")
    show_colours: BoolProperty(name="Show in Viewport", default=True,
                               description="After a bake, switch Solid shading to Attribute colour")


classes = (GoralSettings,)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    _register_classes()
    bpy.types.Scene.goral = PointerProperty(type=GoralSettings, name="Goral",
                                            description="Settings of Goral's radiosity bake")


def unregister() -> None:
    del bpy.types.Scene.goral
    _unregister_classes()
