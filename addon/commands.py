"""``blender -b [scene.blend] --command goral <command> …``: Goral's command line inside
Blender, registered with ``bpy.utils.register_cli_command``. The same parser, flags and
exit codes as ``python -m goral`` (cli.py), for render nodes that have only Blender."""

from __future__ import annotations

import bpy

COMMAND = "goral"
_handle = None


# dask-jobqueue writes a worker's command as "PYTHON -m WORKER_COMMAND …"; with PYTHON set
# to "blender -b --command goral" and WORKER_COMMAND to "goral worker" (docs/farm.md),
# Blender hands this command "-m goral worker …", which means just what "worker …" does.
AS_A_MODULE = ["-m", "goral"]


def execute(argv: list[str]) -> int:
    """What Blender calls with the arguments after ``--command goral``."""
    from .. import cli

    argv = list(argv)
    if argv[:2] == AS_A_MODULE:
        argv = argv[2:]
    return cli.main(argv)


def register() -> None:
    global _handle
    _handle = bpy.utils.register_cli_command(COMMAND, execute)


def unregister() -> None:
    global _handle
    if _handle is not None:
        bpy.utils.unregister_cli_command(_handle)
        _handle = None
