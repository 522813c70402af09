"""Goral: radiosity baking for Blender, as a Blender extension and a plain Python package.

Importing this package outside Blender imports nothing heavy (never ``bpy``), so
``goral.core`` and ``goral.farm`` run under plain Python; Blender calls
``register()``, which is when the Blender side is loaded.
"""

__version__ = "0.1.0"


def register() -> None:
    _importable_as_goral()
    from . import addon

    addon.register()


def unregister() -> None:
    from . import addon

    addon.unregister()


def _importable_as_goral() -> None:
    """Let these files import as ``goral`` too, inside Blender.

    Blender loads the extension as ``bl_ext.<repo>.goral``, a name that exists nowhere
    else; jobs sent to a farm are pickled by module name, and workers (and the Dask
    scheduler, which unpickles task graphs) know Goral only as ``goral``. A finder for
    that one name makes ``import goral`` load these same files under it, and the bake
    submits jobs from that copy.
    """
    import importlib.abc
    import importlib.util
    import sys
    from pathlib import Path

    if __name__ == "goral" or importlib.util.find_spec("goral") is not None:
        return
    folder = Path(__file__).resolve().parent

    class GoralFinder(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name != "goral":
                return None
            return importlib.util.spec_from_file_location(
                "goral", folder / "__init__.py", submodule_search_locations=[str(folder)])

    sys.meta_path.append(GoralFinder())
