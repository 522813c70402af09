"""Goral: radiosity baking for Blender, as a Blender extension and a plain Python package.

Importing this package outside Blender imports nothing heavy (never ``bpy``), so
``goral.core`` and ``goral.farm`` run under plain Python; Blender calls
``register()``, which is when the Blender side is loaded.
"""

__version__ = "0.1.0"
# The name Blender knows the add-on by ("bl_ext.<repo>.goral" for an installed extension):
# what its preferences are filed under. The copy loaded as ``goral`` is told it.
addon_name = __name__


def register() -> None:
    import importlib

    _importable_as_goral()
    goral = importlib.import_module("goral")
    goral.addon_name = __name__
    importlib.import_module("goral.addon").register()


def unregister() -> None:
    import sys

    sys.modules["goral.addon"].unregister()
    _forget_goral_name()


def _importable_as_goral() -> None:
    """Let these files import as ``goral`` too, inside Blender, and run the add-on from there.

    Blender loads the extension as ``bl_ext.<repo>.goral``, a name that exists nowhere
    else; jobs and the scene sent to a farm are pickled by module name, and workers (and
    the Dask scheduler, which unpickles task graphs) know Goral only as ``goral``. A
    finder for that one name, ahead of any other, makes ``import goral`` load these same
    files under it; ``register`` then registers the add-on from that copy, so every
    module it uses is a ``goral.*`` one.
    """
    import importlib.abc
    import importlib.util
    import sys
    from pathlib import Path

    if __name__ == "goral":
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
    sys.meta_path.insert(0, finder)


def _forget_goral_name() -> None:
    """Undo ``_importable_as_goral``: its finder off ``sys.meta_path``, and the modules it
    loaded under the name ``goral`` out of ``sys.modules`` (a disabled or removed
    extension leaves nothing behind, and a newer one installed after loads afresh)."""
    import sys
    from pathlib import Path

    folder = Path(__file__).resolve().parent
    if __name__ == "goral":
        return
    sys.meta_path[:] = [f for f in sys.meta_path if getattr(f, "goral_folder", None) != folder]
    for name in [n for n in sys.modules if n == "goral" or n.startswith("goral.")]:
        module_file = getattr(sys.modules[name], "__file__", None) or ""
        if Path(module_file).resolve().is_relative_to(folder):
            del sys.modules[name]
