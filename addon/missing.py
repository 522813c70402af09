"""What Blender could not give of a scene as its author made it: linked libraries whose
files are gone, and drivers whose Python Blender would not run.

Blender opens such a file anyway and says so on its own console only; a render of it
lacks the linked objects or uses the drivers' stale values, and so would a bake. Goral
names them: a missing library stops the bake, drivers not run are a warning.
"""

from __future__ import annotations

import bpy

from ..core.errors import SceneError, name_list

# The data whose drivers change what a bake sees: shading, lights, the world, geometry.
DRIVEN = ("materials", "node_groups", "lights", "worlds", "objects", "meshes", "shape_keys", "scenes")


def check_libraries() -> None:
    """A SceneError naming each linked library whose file is missing, with what it held."""
    missing = [library for library in bpy.data.libraries if library.is_missing]
    if not missing:
        return
    lost = [block.name for collection in (bpy.data.objects, bpy.data.collections, bpy.data.meshes)
            for block in collection if block.is_missing and block.library in missing]
    libraries = name_list(f"{library.name!r} ({library.filepath})" for library in missing)
    held = f", which held {name_list(lost)}" if lost else ""
    raise SceneError(f"linked library {libraries} is missing{held}: find it (File > External Data > Find "
                     "Missing Files, or Relocate in the Outliner's Blender File view), or remove the link")


def drivers_not_run() -> list[str]:
    """``"material 'Glow' (Emission Strength)"`` for each driver Blender could not evaluate:
    in a file not trusted to run Python, a driver with a Python expression keeps its last
    saved value."""
    found = []
    for kind in DRIVEN:
        for block in getattr(bpy.data, kind):
            for owner in (block, getattr(block, "node_tree", None)):
                animation = getattr(owner, "animation_data", None) if owner is not None else None
                if animation is None:
                    continue
                for curve in animation.drivers:
                    if not curve.driver.is_valid:
                        found.append(f"{kind.rstrip('s').replace('_', ' ')} {block.name!r} ({_what(owner, curve)})")
    return found


def drivers_warning(found: list[str]) -> str:
    return (f"drivers Blender did not run, so their values are the ones last saved: {name_list(found)}; a "
            "Python expression runs only in a trusted file: bake with --enable-autoexec (Blender: Preferences > "
            "Save & Load > Auto Run Python Scripts) if you trust it, or use a simple expression")


def _what(owner, curve) -> str:
    """The driven property by its name in the UI where it can be found, else its path."""
    try:
        socket = owner.path_resolve(curve.data_path.rsplit(".", 1)[0])
        return getattr(socket, "name", None) or curve.data_path
    except (ValueError, AttributeError):
        return curve.data_path
