"""What the add-on says in the UI: the engine's messages in the panel's words, and why a
greyed-out button is unavailable.

The engine speaks to the command line ("raise --patch-size"); an artist in Blender has
the Radiosity panel and the preferences instead. ``in_panel_words`` is applied to every
error and warning the add-on reports (operators, the pre-flight, Test Connection)."""

from __future__ import annotations

import re

PREFERENCES = "Preferences > Add-ons > Goral"
RADIOSITY = "the Radiosity panel (Properties > Render)"

# Whole phrases first (their fix differs in the UI), then each flag by its setting's name.
# A flag with no setting in the add-on says what to do in the UI instead.
PHRASES = [
    (r"\s*or bake copies \(python -m goral bake --bake-copies\)",
     " (the command line's bake copies option is not in the add-on)"),
    (r"raise --memory-budget if the machine has the memory",
     "lower the Quality (the add-on's memory budget is the command line's default)"),
    (r"use --method sparse, ", ""),
    (r"pass --cache DIR to use another folder, or --no-cache",
     f"set Cache Folder in {PREFERENCES} to another folder, or untick Cache Form Factors in the Radiosity "
     "panel's Output"),
    (r"pass --tls-dir with the farm's certificates",
     f"set Certificates in {PREFERENCES} to the farm's folder"),
    (r"pass --tls-dir DIR, the farm's folder from python -m goral farm-certs",
     f"set Certificates in {PREFERENCES} to the farm's folder from goral farm-certs"),
    (r"run python -m goral farm-certs DIR and pass\s+--tls-dir DIR",
     f"make certificates with goral farm-certs and set Certificates in {PREFERENCES}"),
    (r"python -m goral worker --scheduler (\S+?)(\)?)(,|$| )", r"goral worker on the farm's machines, given \1\2\3"),
    (r"python -m goral scheduler", "goral scheduler"),
    (r",? or bake without --render", ""),
    (r"lower --resolution", "lower the Resolution (Output Properties > Format)"),
    (r"\(--resolution (\S+)\)", r"(Output Properties > Format > Resolution)"),
    (r"bake with --enable-autoexec \(Blender: ([^)]*)\)", r"turn on \1"),
    (r"\s*\(--death-timeout\)", ""),
]
FLAGS = {
    "--patch-size": "Patch Size (Radiosity panel)",
    "--quality": "Quality (Radiosity panel)",
    "--tls-dir": f"Certificates ({PREFERENCES})",
    "--timeout": f"Timeout ({PREFERENCES})",
    "--scheduler": f"Scheduler ({PREFERENCES})",
    "--workers": f"Workers ({PREFERENCES})",
    "--cache": f"Cache Folder ({PREFERENCES})",
    "--no-cache": "Cache Form Factors (Radiosity > Output) off",
    "--frame": "the current frame",
    "--render": "Render View",
    "--memory-budget": "the memory budget",
}
_FLAG = re.compile(r"--([a-z][a-z0-9-]*)")


def in_panel_words(message: str) -> str:
    """``message`` with every command-line flag replaced by the add-on's setting for it,
    or by what to do in Blender where the add-on has none."""
    for pattern, words in PHRASES:
        message = re.sub(pattern, words, message)
    for flag, words in sorted(FLAGS.items(), key=lambda item: -len(item[0])):
        message = re.sub(re.escape(flag) + r"(?![a-z-])", words, message)
    return _FLAG.sub(lambda match: f"the command line's {match.group(1).replace('-', ' ')} option", message)


def resolve_unavailable(scene) -> str | None:
    """Why Re-solve is greyed out for ``scene`` (None: it is not)."""
    from . import job

    if job.running is not None:
        return "Re-solve waits for the running bake to end"
    if job.last is None or job.last.result is None:
        return ("Re-solve needs a bake made since the file was opened (its form factors live in memory "
                "only): Bake first")
    if job.last.scene_name != scene.name:
        return f"Re-solve reuses the last bake, which was of scene {job.last.scene_name!r}: Bake this scene first"
    return None


def render_view_unavailable(scene) -> str | None:
    """Why Render View is greyed out (None: it is not)."""
    from . import job

    if job.last is None or job.last.result is None:
        return ("Render View needs a bake made since the file was opened (it renders the light kept in "
                "memory): Bake first")
    return None


def changed_only_note(scene) -> str | None:
    """What Changed Only will do when it cannot pick the changed objects (None: it can)."""
    from . import job

    if not scene.goral.changed_only:
        return None
    if job.last is None or job.last.result is None:
        return "Changed Only: no bake since the file was opened, so every object is baked"
    if job.lights_changed:
        return "Changed Only: a light or the world changed since the last bake, so every object is baked"
    return None
