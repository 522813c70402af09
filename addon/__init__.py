"""Blender side of Goral: UI, export of scenes to core arrays, write-back."""

from . import commands, hookup, operators, panels, preferences, properties

# Submodules, each with its own register/unregister; registered in this order
# and unregistered in reverse, so later modules may rely on earlier ones.
modules = (properties, preferences, operators, hookup, panels, commands)


def register() -> None:
    for module in modules:
        module.register()


def unregister() -> None:
    from . import job

    if job.running is not None:           # disabling mid-bake: stop it, write nothing
        job.running.cancel()
        job.running.wait(timeout=5.0)
        job.running = None
    job.last = None
    for module in reversed(modules):
        module.unregister()
