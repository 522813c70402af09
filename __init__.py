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
    _forget_goral_name()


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

    finder = GoralFinder()
    finder.goral_folder = folder
    sys.meta_path.append(finder)


def _forget_goral_name() -> None:
    """Undo ``_importable_as_goral``: its finder off ``sys.meta_path``, and the modules it
    loaded under the name ``goral`` out of ``sys.modules`` (a disabled or removed
    extension leaves nothing behind, and a newer one installed after loads afresh)."""
    import sys
    from pathlib import Path

    folder = Path(__file__).resolve().parent
    sys.meta_path[:] = [f for f in sys.meta_path if getattr(f, "goral_folder", None) != folder]
    for name in [n for n in sys.modules if n == "goral" or n.startswith("goral.")]:
        module_file = getattr(sys.modules[name], "__file__", None) or ""
        if __name__ != "goral" and Path(module_file).resolve().is_relative_to(folder):
            del sys.modules[name]
