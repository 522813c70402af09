"""Blender side of Goral: UI, export of scenes to core arrays, write-back."""

import bpy

# Submodules, each with its own register/unregister; registered in this order
# and unregistered in reverse, so later modules may rely on earlier ones.
modules = ()

classes = ()

_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register() -> None:
    _register_classes()
    for module in modules:
        module.register()


def unregister() -> None:
    for module in reversed(modules):
        module.unregister()
    _unregister_classes()
