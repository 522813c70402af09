"""Goral: radiosity baking for Blender, as a Blender extension and a plain Python package.

Importing this package outside Blender imports nothing heavy (never ``bpy``), so
``goral.core`` and ``goral.farm`` run under plain Python; Blender calls
``register()``, which is when the Blender side is loaded.
"""

__version__ = "0.1.0"


def register() -> None:
    from . import addon

    addon.register()


def unregister() -> None:
    from . import addon

    addon.unregister()
