"""``blender -b [scene.blend] --command goral <command> …``: Goral's command line inside
Blender, registered with ``bpy.utils.register_cli_command``. The same parser, flags and
exit codes as ``python -m goral`` (cli.py), for render nodes that have only Blender."""

from __future__ import annotations

import bpy

COMMAND = "goral"
_handle = None


def execute(argv: list[str]) -> int:
    """What Blender calls with the arguments after ``--command goral``."""
    from .. import cli

    return cli.main(list(argv))


def register() -> None:
    global _handle
    _handle = bpy.utils.register_cli_command(COMMAND, execute)


def unregister() -> None:
    global _handle
    if _handle is not None:
        bpy.utils.unregister_cli_command(_handle)
        _handle = None
