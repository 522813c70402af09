"""Command line of Goral: ``python -m goral <command>``, one subcommand per table entry."""

from __future__ import annotations

import argparse
import platform
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata

from . import __version__
from .core.errors import GoralError

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


@dataclass(frozen=True)
class Command:
    """One subcommand: its name, one-line help, its arguments and what it runs."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def _no_arguments(parser: argparse.ArgumentParser) -> None:
    del parser


def _dependency_versions() -> list[tuple[str, str]]:
    # Versions come from the libraries as loaded, not from pip metadata alone,
    # so a broken install shows up here rather than in the middle of a bake.
    versions = []
    try:
        import numpy

        versions.append(("numpy", numpy.__version__))
    except ImportError:
        versions.append(("numpy", "not installed"))
    try:
        import embreex  # noqa: F401  (no __version__; importing proves it loads)

        versions.append(("embreex", metadata.version("embreex")))
    except ImportError:
        versions.append(("embreex", "not installed"))
    try:
        import OpenImageIO

        versions.append(("OpenImageIO", OpenImageIO.VERSION_STRING))
    except ImportError:
        versions.append(("OpenImageIO", "not installed"))
    return versions


def _run_version(args: argparse.Namespace) -> int:
    del args
    print(f"goral {__version__}")
    print(f"python {platform.python_version()}")
    for name, version in _dependency_versions():
        print(f"{name} {version}")
    return EXIT_OK


def _demo_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="out", help="folder for the images (default: %(default)s)")
    parser.add_argument("--patch-size", type=float, default=0.04,
                        help="largest patch edge in metres (default: %(default)s)")
    parser.add_argument("--resolution", default="512x512", help="WxH (default: %(default)s)")
    parser.add_argument("--aa", type=int, default=3, help="anti-aliasing samples per pixel edge "
                        "(default: %(default)s)")
    parser.add_argument("--view", default="Standard", help="OpenColorIO view transform of the PNG, "
                        "e.g. Standard, AgX, Filmic (default: %(default)s)")


def _run_demo(args: argparse.Namespace) -> int:
    """Bake the built-in Cornell box (given as arrays) and write its EXR and PNG."""
    from pathlib import Path

    from .core import bake, images, render, samples

    width, height = _resolution(args.resolution)
    images.check_display(view=args.view)  # a typo fails now, not after the bake
    result = bake.bake(samples.cornell_box(), bake.BakeSettings(patch_size=args.patch_size),
                       progress=_print_progress)
    image = render.render(result.geometry, result.node_irradiance, result.checked.scene.sky,
                          samples.cornell_camera(width, height), aa=args.aa,
                          progress=_print_progress)
    out = Path(args.out)
    exr = images.write_exr(out / "cornell_box.exr", image)
    png = images.write_png(out / "cornell_box.png", image, view=args.view)
    solution = result.solution
    print(f"{len(result.patches)} patches, {result.rays} rays; form factors "
          f"{result.seconds['form_factors']:.1f} s, solve ({solution.method}) "
          f"{result.seconds['solve']:.2f} s, residual {solution.residual:.1e}", file=sys.stderr)
    print(exr)
    print(png)
    return EXIT_OK


def _resolution(text: str) -> tuple[int, int]:
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise GoralError(f"resolution must look like 1920x1080, got {text!r}") from None
    return width, height


def _print_progress(stage: str, done: int, total: int) -> None:
    if done == total or done % max(1, total // 10) == 0:
        print(f"{stage}: {done}/{total} ({100 * done // total}%)", file=sys.stderr)


COMMANDS: tuple[Command, ...] = (
    Command(
        name="version",
        help="print the versions of Goral and of the libraries it runs on",
        add_arguments=_no_arguments,
        run=_run_version,
    ),
    Command(
        name="demo",
        help="bake the built-in Cornell box and write out/cornell_box.exr and .png",
        add_arguments=_demo_arguments,
        run=_run_demo,
    ),
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="goral", description="Radiosity baking for Blender scenes, outside Blender."
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in COMMANDS:
        sub = subparsers.add_parser(command.name, help=command.help, description=command.help)
        command.add_arguments(sub)
        sub.set_defaults(run=command.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; return 0 on success, 2 on a usage error or a GoralError."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:
        # argparse has already printed usage or help; return its code instead of
        # exiting so callers (tests, __main__) decide what to do with it.
        return EXIT_OK if exit_.code is None else int(exit_.code)
    try:
        return args.run(args)
    except GoralError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{parser.prog}: error: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
