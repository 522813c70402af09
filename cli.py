"""Command line of Goral: ``python -m goral <command>``, one subcommand per table entry."""

from __future__ import annotations

import argparse
import platform
import signal
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from . import __version__
from .core.errors import FarmError, GoralError
from .progress import ProgressPrinter, say
from .core.check import tolerances

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_FARM = 3
EXIT_DRIFTED = 4               # goral check: a bake changed past its tolerance
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143          # 128 + SIGTERM, as a shell reports a process it ended
EXIT_HUNG_UP = 129             # 128 + SIGHUP


class Terminated(BaseException):
    """SIGTERM (a render manager or ``kill``) or SIGHUP (its terminal or ssh session
    closed): unwinds like Ctrl-C, so every farm process and temporary file the bake made
    is gone before it exits."""

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(signum)
        self.signum = signum

    def __str__(self) -> str:
        return "hung up (SIGHUP)" if self.signum == getattr(signal, "SIGHUP", None) else "terminated (SIGTERM)"


_stopping: list[int] = []      # the stop signals a bake received, the one it is unwinding for first


def _terminate(signum, frame):
    """SIGINT, SIGTERM or SIGHUP during a bake: the first unwinds it; any later one, while
    that clean-up runs, is noted and let go (a second Ctrl-C used to cut the clean-up
    short and leave the farm's keys behind)."""
    _stopping.append(signum)
    if len(_stopping) > 1:
        return
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Terminated(signum)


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
    parser.add_argument("--resolution", type=_resolution, default="512x512",
                        help="WxH (default: %(default)s)")
    parser.add_argument("--aa", type=int, default=3, help="anti-aliasing samples per pixel edge "
                        "(default: %(default)s)")
    parser.add_argument("--view", default="Standard", help="OpenColorIO view transform of the PNG, "
                        "e.g. Standard, AgX, Filmic (default: %(default)s)")


def _run_demo(args: argparse.Namespace) -> int:
    """Bake the built-in Cornell box (given as arrays) and write its EXR and PNG."""
    from pathlib import Path

    from .core import bake, images, render, samples
    from .core.formfactors import FormFactorSettings

    width, height = args.resolution
    images.check_display(view=args.view)  # a typo fails now, not after the bake
    progress = ProgressPrinter()
    # The medium preset's light transport (see addon/headless.py QUALITY).
    settings = bake.BakeSettings(patch_size=args.patch_size, method="auto", tolerance=1e-4, gather_rays=256,
                                 refine_passes=1, form_factors=FormFactorSettings(rays=256))
    result = bake.bake(samples.cornell_box(), settings, progress=progress, announce=progress.note)
    image = render.render(result.geometry, result.node_irradiance, result.checked.scene.sky,
                          samples.cornell_camera(width, height), aa=args.aa, progress=progress,
                          direct=result.pixel_direct())
    out = Path(args.out)
    exr = images.write_exr(out / "cornell_box.exr", image)
    png = images.write_png(out / "cornell_box.png", image, view=args.view)
    solution = result.solution
    print(f"{len(result.patches)} patches ({result.method}), {result.rays} rays; form factors "
          f"{result.seconds['form_factors']:.1f} s, solve ({solution.method}) "
          f"{result.seconds['solve']:.2f} s, residual {solution.residual:.1e}", file=sys.stderr)
    print(exr)
    print(png)
    return EXIT_OK


_UNITS = {"": 1, "b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "kib": 2**10, "mib": 2**20, "gib": 2**30,
          "tb": 10**12, "tib": 2**40}


def _size(text: str) -> int:
    """A memory size such as 4GiB, 800MiB or 2.5GB, in bytes."""
    import re

    found = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([a-zA-Z]*)\s*", text)
    if not found or found.group(2).lower() not in _UNITS or float(found.group(1)) <= 0:
        raise argparse.ArgumentTypeError(f"memory size must look like 4GiB or 800MiB, got {text!r}")
    return int(float(found.group(1)) * _UNITS[found.group(2).lower()])


def _resolution(text: str) -> tuple[int, int]:
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"resolution must look like 1920x1080, got {text!r}") from None
    if width < 1 or height < 1:
        raise argparse.ArgumentTypeError(f"resolution must be at least 1x1, got {text!r}")
    return width, height


class _Parser(argparse.ArgumentParser):
    """Usage errors end with one line ``goral: error: …``, like every other error."""

    def error(self, message: str):
        self.print_usage(sys.stderr)
        self.exit(EXIT_USAGE, f"goral: error: {message}\n")


def _bake_arguments(parser: argparse.ArgumentParser) -> None:
    from pathlib import Path

    parser.add_argument("scene", type=Path, metavar="SCENE.blend", help="the Blender scene to bake")
    parser.add_argument("-o", "--output", type=Path, metavar="OUT.blend",
                        help="the baked .blend to write (default: SCENE_baked.blend beside the input; "
                        "the input is never changed: every output must be a file of its own)")
    parser.add_argument("--render", type=Path, action="append", default=[], metavar="PATH",
                        help="also render the scene camera: .exr writes linear radiance, .png the "
                        "display image through the scene's view transform; may be repeated")
    _settings_arguments(parser)
    _running_arguments(parser)
    parser.add_argument("--bake-copies", action="store_true",
                        help="instead of colouring the original meshes, write the baked geometry at full "
                        "detail into a 'Goral Baked' collection and hide the originals from render")
    parser.add_argument("--report", type=Path, metavar="REPORT.json", help="write a JSON report on success")
    _log_arguments(parser)


def _settings_arguments(parser: argparse.ArgumentParser) -> None:
    """What a bake computes: the settings its report records, which `goral check` repeats."""
    parser.add_argument("--resolution", type=_resolution, metavar="WxH",
                        help="render size (default: the scene's render settings)")
    parser.add_argument("--quality", choices=("draft", "medium", "high"), default="medium",
                        help="sets patch size, form-factor samples, solver tolerance and anti-aliasing; "
                        "the flags below override it (default: medium)")
    parser.add_argument("--patch-size", type=float, metavar="METRES",
                        help="largest patch edge in world metres, after the scene's unit scale "
                        "(default: from --quality, 1/24 of the scene's diagonal for medium)")
    parser.add_argument("--aa", type=int, metavar="N",
                        help="anti-aliasing: N×N samples per pixel (default: from --quality, 4 for medium)")
    parser.add_argument("--method", choices=("auto", "dense", "sparse"), default="auto",
                        help="light transport: dense is the full form-factor matrix (n² memory), sparse "
                        "samples each row with rays (memory and time about linear in the scene); auto "
                        "chooses from the patch count and the memory budget (default: auto)")
    parser.add_argument("--rays", type=int, metavar="N",
                        help="rays per patch of the sparse method (default: from --quality, 256 for medium)")
    parser.add_argument("--gather-rays", type=int, metavar="N",
                        help="rays per shading point of the final gather that colours corners and pixels; "
                        "0 shows patch values averaged instead (default: from --quality, 256 for medium)")
    parser.add_argument("--refine", type=int, metavar="N",
                        help="rounds of adaptive refinement: patches whose light varies across them split "
                        "2×2 and the bake runs again on them (default: from --quality, 1 for medium)")
    parser.add_argument("--element-budget", type=int, metavar="N",
                        help="most elements (patches) refinement may make (default: 4× the initial patches)")
    parser.add_argument("--form-factors", choices=("analytic", "hemisphere"), default="analytic",
                        help="form-factor method of the dense method (default: analytic)")
    parser.add_argument("--solver", choices=("lu", "jacobi", "gauss_seidel", "progressive"),
                        help="radiosity solver of the dense method (default: lu; sparse uses jacobi)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of every job (default: 0)")
    parser.add_argument("--frame", type=int, help="frame to bake (default: the scene's current frame)")


def _running_arguments(parser: argparse.ArgumentParser) -> None:
    """Where and how a bake runs, which never changes what it computes."""
    parser.add_argument("--memory-budget", type=_size, metavar="SIZE",
                        help="memory the bake may take, e.g. 4GiB or 800MiB; a bigger bake is refused "
                        "before it starts (default: half of the memory free now)")
    cache = parser.add_mutually_exclusive_group()
    cache.add_argument("--cache", type=Path, metavar="DIR",
                       help="form-factor cache folder (default: the per-user cache, see 'goral cache --info')")
    cache.add_argument("--no-cache", action="store_true", help="neither read nor write cached form factors")
    farm = parser.add_argument_group("farm")
    farm.add_argument("--scheduler", metavar="ADDRESS",
                      help="bake on a farm: tls://HOST:PORT with --tls-dir, or tcp://HOST:PORT with HOST on "
                      "this machine (a bare HOST:PORT is tcp://, as in Dask) (default: a local farm)")
    farm.add_argument("--workers", type=int, metavar="N",
                      help="size of the local farm (default: one worker per core; 0 runs jobs in this process)")
    farm.add_argument("--tls-dir", type=Path, metavar="DIR", help="client certificates from 'goral farm-certs DIR'")
    farm.add_argument("--on-farm-loss", choices=("local", "fail"), default="local",
                      help="when the farm's scheduler or every worker is lost mid-bake: finish the bake "
                           "in this process (local, the default; same result) or stop with exit 3 (fail)")
    farm.add_argument("--timeout", type=float, default=60.0, metavar="SECONDS",
                      help="give up (exit 3) when no worker answers for this long (default: %(default)s)")
    parser.add_argument("--enable-autoexec", action="store_true",
                        help="run the scene's Python drivers and scripts, as 'blender --enable-autoexec' does: "
                        "only for files you trust (default: off, and drivers that need Python keep their saved "
                        "values, with a warning)")


def _log_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true", help="no progress, only warnings and errors")
    parser.add_argument("--verbose", action="store_true", help="also show the farm's (Dask's) own log lines")


def _start_baking(args: argparse.Namespace) -> None:
    """Set this process up to bake: freed memory kept, stop signals unwinding the bake."""
    from .farm.services import keep_freed_memory

    keep_freed_memory()  # this process does the in-process stages
    import threading

    if threading.current_thread() is threading.main_thread():
        _stopping.clear()
        for name in ("SIGINT", "SIGTERM", "SIGHUP"):       # no SIGHUP on Windows
            if hasattr(signal, name):
                signal.signal(getattr(signal, name), _terminate)
    from .farm import session

    session.quiet_logs = not args.verbose


def _running_options(args: argparse.Namespace) -> dict:
    """BakeOptions fields of where and how the bake runs (_running_arguments)."""
    return dict(cache=args.cache, use_cache=not args.no_cache, autoexec=args.enable_autoexec,
                scheduler=_bake_scheduler(args.scheduler, args.tls_dir), workers=args.workers,
                tls_dir=args.tls_dir, timeout=args.timeout, on_farm_loss=args.on_farm_loss, quiet=args.quiet,
                memory_budget=args.memory_budget)


def _run_bake(args: argparse.Namespace) -> int:
    from .progress import quiet_stdout

    with quiet_stdout(args.quiet):              # bpy's import prints "Using config from OCIO: …" when $OCIO is set
        from .addon.headless import BakeOptions, bake_file
    _start_baking(args)
    options = BakeOptions(input=args.scene, output=args.output, renders=args.render,
                          resolution=args.resolution, quality=args.quality, patch_size=args.patch_size,
                          aa=args.aa, method=args.method, rays=args.rays, gather_rays=args.gather_rays,
                          refine=args.refine, element_budget=args.element_budget, form_factors=args.form_factors,
                          solver=args.solver, seed=args.seed, frame=args.frame, report=args.report,
                          bake_copies=args.bake_copies, **_running_options(args))
    progress = ProgressPrinter(quiet=args.quiet)
    report = bake_file(options, progress=progress, warn=progress.warn, started=_process_started())
    _summary(progress, report)
    return EXIT_OK


def _summary(progress: ProgressPrinter, report: dict) -> None:
    """A bake's last two lines: what it made, and where its time went."""
    progress.note(f"baked {report['patches']} patches ({report['method']}), {report['rays']} rays; form-factor cache "
                  f"{report['form_factor_cache']}; solve {report['solver']['method']} residual "
                  f"{report['solver']['residual']:.1e}")
    progress.note("time: " + ", ".join(f"{stage.replace('_', ' ')} {seconds:.1f} s"
                                       for stage, seconds in report["stages"].items() if seconds >= 0.05))


def _check_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", type=Path, metavar="SCENE.blend", help="the Blender scene to check")
    parser.add_argument("--baseline", type=Path, required=True, metavar="BASELINE.json",
                        help="the report of an earlier bake ('goral bake --report', or --update here); "
                        "a render it lists (an .exr, relative to it) is compared too")
    parser.add_argument("--update", action="store_true",
                        help="write BASELINE.json and its render BASELINE.exr from this bake instead of "
                        "comparing (exit 0); the bake settings below apply, over the old baseline's")
    parser.add_argument("--no-render", action="store_true",
                        help="with --update: a baseline without a render (a scene with no camera)")
    parser.add_argument("--tolerance", type=_limit(tolerances.object_limit), action="append", default=[],
                        metavar="LIMIT|OBJECT=LIMIT",
                        help="largest relative change of an object's mean radiance in any band, e.g. 0.02 "
                        "or 2%%; OBJECT=LIMIT is one object's own; repeatable")
    parser.add_argument("--image-tolerance", type=_limit(tolerances.image_limit), action="append", default=[],
                        metavar="pixels=LIMIT|blocks=LIMIT",
                        help="limits of the render: pixels, the mean over its pixels of their relative L1 "
                        "change; blocks, the same over the means of the blocks of an 8×8 grid, where pixel "
                        "noise cancels; repeatable. Both tolerances default to the baseline's quality's, above the "
                        f"noise measured between seeds (docs/ci.md): {tolerances.defaults_text().replace('%', '%%')}")
    parser.add_argument("--junit", type=Path, metavar="REPORT.xml",
                        help="write a JUnit XML report: a testcase per object and one for the render")
    parser.add_argument("--diff", type=Path, metavar="DIFF.png",
                        help="write the baseline render, the new one and a heat map of their change, side by side")
    settings = parser.add_argument_group(
        "bake settings", "a check bakes with the baseline's settings and takes only --seed (bake-to-bake "
        "noise must pass: docs/ci.md); --update takes them all, over the old baseline's")
    _settings_arguments(settings)
    # None: not given, so the baseline's setting holds (the help says bake's defaults).
    parser.set_defaults(quality=None, method=None, form_factors=None, seed=None)
    _running_arguments(parser)
    _log_arguments(parser)


def _limit(parse: Callable[[str], tuple]) -> Callable[[str], tuple]:
    """An argparse type of a tolerances parser: its message as the usage error."""
    def parsed(text: str) -> tuple:
        try:
            return parse(text)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None

    return parsed


def _run_check(args: argparse.Namespace) -> int:
    from .progress import quiet_stdout

    with quiet_stdout(args.quiet):
        from .addon.checking import CheckOptions, check_file
    from .core.check.baseline import SETTINGS

    _start_baking(args)
    given = {key: getattr(args, key) for key in SETTINGS}
    limits = tolerances.tolerances(args.tolerance, args.image_tolerance)
    options = CheckOptions(scene=args.scene, baseline=args.baseline, update=args.update, given=given,
                           render=not args.no_render, limits=limits, junit=args.junit, diff=args.diff)
    progress = ProgressPrinter(quiet=args.quiet)
    outcome = check_file(options, _running_options(args), progress=progress, warn=progress.warn,
                         started=_process_started())
    _summary(progress, outcome.report)
    if args.update:
        print(f"wrote the baseline {args.baseline}" + (f" and its render {outcome.render}" if outcome.render else ""))
        return EXIT_OK
    for line in outcome.lines():
        print(line)
    return EXIT_DRIFTED if outcome.drifted else EXIT_OK


def _process_started() -> float | None:
    """When this process began (time.time()): the bake's "start" stage counts from it.

    On Linux from the process's start in clock ticks since boot against the uptime (10 ms
    steps): psutil's create_time adds the boot time, which Linux gives in whole seconds."""
    import os
    import time

    try:
        with open("/proc/self/stat") as stat, open("/proc/uptime") as uptime:
            ticks = int(stat.read().rsplit(")", 1)[1].split()[19])          # field 22, starttime
            age = float(uptime.read().split()[0]) - ticks / os.sysconf("SC_CLK_TCK")
        return time.time() - max(0.0, age)
    except (OSError, ValueError, IndexError):
        pass
    try:
        import psutil

        return psutil.Process().create_time()
    except Exception:                           # no psutil, or a platform that will not say
        return None


def _bake_scheduler(address: str | None, tls_dir) -> str | None:
    """The farm a bake was pointed at, checked before the .blend is opened (farm/addresses.py)."""
    from .farm.addresses import check_scheduler

    if address is None:
        if tls_dir is not None:
            raise GoralError(f"--tls-dir {tls_dir} is for a remote farm's certificates, and no --scheduler "
                             "was given: add --scheduler tls://HOST:PORT, or drop --tls-dir (a local farm "
                             "makes its own)")
        return None
    return str(check_scheduler(address, tls_dir))


def _cache_arguments(parser: argparse.ArgumentParser) -> None:
    from pathlib import Path

    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--info", action="store_true", help="show where the cache is and what it holds")
    action.add_argument("--clear", action="store_true", help="remove every cached form-factor file")
    parser.add_argument("--cache", type=Path, metavar="DIR", help="the cache folder (default: per-user)")


def _run_cache(args: argparse.Namespace) -> int:
    from .core.cache import FormFactorCache

    cache = FormFactorCache(args.cache)
    if args.clear:
        print(f"removed {cache.clear()} cached form-factor files from {cache.folder}")
        return EXIT_OK
    info = cache.info()
    print(f"folder: {info['folder']}")
    print(f"entries: {info['entries']}")
    print(f"size: {info['bytes'] / 2**20:.1f} MiB of {info['limit_bytes'] / 2**30:.1f} GiB")
    print(f"last used: {info['newest_use'] or 'never'}")
    return EXIT_OK


def _scheduler_arguments(parser: argparse.ArgumentParser) -> None:
    from pathlib import Path

    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default: %(default)s, loopback only; any other "
                        "needs --tls-dir)")
    parser.add_argument("--port", type=int, default=8786, help="port (default: %(default)s; 0 picks one)")
    parser.add_argument("--tls-dir", type=Path, metavar="DIR",
                        help="certificates from 'goral farm-certs DIR': mutual TLS, tls:// addresses")
    parser.add_argument("--dashboard", action="store_true",
                        help="serve Dask's dashboard on 127.0.0.1:8787 (needs the bokeh extra)")
    parser.add_argument("--address-file", type=Path, help=argparse.SUPPRESS)
    # A local farm's (farm/local.py): end when stdin does, then remove the farm's folder.
    parser.add_argument("--lifeline", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--farm-folder", type=Path, help=argparse.SUPPRESS)


def _run_scheduler(args: argparse.Namespace) -> int:
    from .farm.services import run_scheduler

    security = _farm_security("scheduler", args.tls_dir, listen=args.host)
    run_scheduler(args.host, args.port, security, args.dashboard, args.address_file,
                  announce=lambda m: print(f"goral: {m}", file=sys.stderr, flush=True),
                  lifeline=args.lifeline, farm_folder=args.farm_folder)
    return EXIT_OK


def _worker_arguments(parser: argparse.ArgumentParser) -> None:
    from pathlib import Path

    # The address also comes first, unnamed, as dask-jobqueue's job scripts write it
    # ("PYTHON -m WORKER_COMMAND ADDRESS --name … --nthreads … --memory-limit …").
    parser.add_argument("address", nargs="?", metavar="ADDRESS", help=argparse.SUPPRESS)
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="tcp://host:port, or tls://host:port with --tls-dir")
    parser.add_argument("--nthreads", type=int, default=1, help="job threads (default: %(default)s; "
                        "one Embree scene per process scales better than threads)")
    parser.add_argument("--memory-limit", default="4GiB", metavar="SIZE",
                        help="memory this worker may use, e.g. 8GiB (default: %(default)s)")
    parser.add_argument("--tls-dir", type=Path, metavar="DIR", help="certificates from 'goral farm-certs DIR'")
    parser.add_argument("--name", help="worker name shown by the scheduler")
    parser.add_argument("--port", type=int, default=0,
                        help="port this worker listens on for the scheduler and its peers (default: any free one)")
    parser.add_argument("--death-timeout", type=float, metavar="SECONDS",
                        help="give up when no scheduler answers this long after starting (default: wait)")
    parser.add_argument("--local-directory", type=Path, metavar="DIR", help="where Dask keeps this worker's files")
    jobqueue = parser.add_argument_group("as dask-jobqueue writes them", "TLS files one by one, instead of --tls-dir")
    jobqueue.add_argument("--tls-ca-file", type=Path, metavar="FILE")
    jobqueue.add_argument("--tls-cert", type=Path, metavar="FILE")
    jobqueue.add_argument("--tls-key", type=Path, metavar="FILE")
    jobqueue.add_argument("--protocol", choices=("tcp", "tcp://", "tls", "tls://"), help=argparse.SUPPRESS)
    parser.add_argument("--lifeline", action="store_true", help=argparse.SUPPRESS)  # a local farm's: end with stdin


def _run_worker(args: argparse.Namespace) -> int:
    from .farm.security import InsecureAddress
    from .farm.services import run_worker

    address = _worker_scheduler_address(args)
    try:
        run_worker(address, args.nthreads, args.memory_limit, _worker_security(args), args.name,
                   port=args.port, death_timeout=args.death_timeout, local_directory=args.local_directory,
                   announce=lambda m: print(f"goral: {m}", file=sys.stderr, flush=True), lifeline=args.lifeline)
    except InsecureAddress as error:           # a set-up to correct (exit 2), not a farm failure
        raise GoralError(str(error)) from None
    return EXIT_OK


def _worker_scheduler_address(args: argparse.Namespace) -> str:
    if args.address and args.scheduler and args.address != args.scheduler:
        raise GoralError(f"two scheduler addresses, {args.address} and --scheduler {args.scheduler}: give one")
    address = args.scheduler or args.address
    if not address:
        raise GoralError("no scheduler to join: pass --scheduler tls://HOST:8786")
    if args.protocol and not address.startswith(args.protocol.rstrip(":/") + "://"):
        raise GoralError(f"--protocol {args.protocol} but the scheduler address is {address}: make them agree")
    return address


def _worker_security(args: argparse.Namespace):
    from .farm.security import security_from_files

    files = (args.tls_ca_file, args.tls_cert, args.tls_key)
    if not any(files):
        return _farm_security("worker", args.tls_dir)
    if args.tls_dir is not None or not all(files):
        raise GoralError("TLS files: pass --tls-dir DIR, or all three of --tls-ca-file, --tls-cert and --tls-key")
    try:
        return security_from_files("worker", *files)
    except FarmError as error:
        raise GoralError(str(error)) from None


def _certs_arguments(parser: argparse.ArgumentParser) -> None:
    from pathlib import Path

    parser.add_argument("folder", type=Path, metavar="DIR", help="where to write the CA, certificates and keys")
    parser.add_argument("--host", action="append", default=[], metavar="NAME",
                        help="a name or address the scheduler is reached by (repeatable; loopback always)")
    parser.add_argument("--overwrite", action="store_true", help="replace certificates already in DIR")


def _run_certs(args: argparse.Namespace) -> int:
    from .farm.certs import write_farm_certificates

    hosts = ["127.0.0.1", "localhost", *args.host]
    try:
        written = write_farm_certificates(args.folder, hosts=hosts, overwrite=args.overwrite)
    except FarmError as error:  # files in the way: the user's to sort out (exit 2)
        raise GoralError(str(error)) from None
    for path in written.values():
        print(path)
    return EXIT_OK


def _farm_security(role: str, tls_dir, listen: str | None = None):
    """TLS settings for a farm process; a bad set-up is a usage error (exit 2), not a farm failure."""
    from .farm.security import check_listen_address, security_for

    try:
        if listen is not None:
            check_listen_address(listen, tls_dir)
        return None if tls_dir is None else security_for(role, tls_dir)
    except FarmError as error:
        raise GoralError(str(error)) from None


COMMANDS: tuple[Command, ...] = (
    Command(
        name="version",
        help="print the versions of Goral and of the libraries it runs on",
        add_arguments=_no_arguments,
        run=_run_version,
    ),
    Command(
        name="bake",
        help="bake a .blend: colour attributes, optional renders and a report",
        add_arguments=_bake_arguments,
        run=_run_bake,
    ),
    Command(
        name="check",
        help="bake a .blend with a baseline's settings and compare: objects' radiance and the render",
        add_arguments=_check_arguments,
        run=_run_check,
    ),
    Command(
        name="cache",
        help="show or empty the form-factor cache",
        add_arguments=_cache_arguments,
        run=_run_cache,
    ),
    Command(
        name="scheduler",
        help="run a farm scheduler (loopback unless --tls-dir)",
        add_arguments=_scheduler_arguments,
        run=_run_scheduler,
    ),
    Command(
        name="worker",
        help="run a farm worker in this process",
        add_arguments=_worker_arguments,
        run=_run_worker,
    ),
    Command(
        name="farm-certs",
        help="write a CA and scheduler, worker and client certificates for mutual TLS",
        add_arguments=_certs_arguments,
        run=_run_certs,
    ),
    Command(
        name="demo",
        help="bake the built-in Cornell box and write out/cornell_box.exr and .png",
        add_arguments=_demo_arguments,
        run=_run_demo,
    ),
)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="goral", description="Radiosity baking for Blender scenes, outside Blender.")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                       parser_class=_Parser)
    for command in COMMANDS:
        sub = subparsers.add_parser(command.name, help=command.help, description=command.help)
        command.add_arguments(sub)
        sub.set_defaults(run=command.run)
    return parser


def leave(code: int) -> None:
    """End a process that imported bpy at once, with ``code``, once all is written.

    Blender's own teardown at exit frees every datablock and then Python's objects one by
    one: 0.6-1 s after a 30k-corner bake, the time of its solve, spent on nothing the
    user keeps. What that teardown would do that matters is done here: the exit handlers
    (logging, Dask's), the streams flushed, Blender's session folder removed."""
    import atexit
    import os
    import shutil

    import bpy

    atexit._run_exitfuncs()
    session = bpy.app.tempdir
    if session and Path(session).name.startswith("blender_"):
        shutil.rmtree(session, ignore_errors=True)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):   # a closed or full stream: the code says what happened
            pass
    os._exit(code)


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
    except FarmError as error:
        say(f"{parser.prog}: error: {error}")
        return EXIT_FARM
    except GoralError as error:
        say(f"{parser.prog}: error: {error}")
        return EXIT_USAGE
    except KeyboardInterrupt:
        say(f"{parser.prog}: error: interrupted")
        return EXIT_INTERRUPTED
    except Terminated as stop:
        say(f"{parser.prog}: error: {stop}; nothing was written")
        return EXIT_HUNG_UP if stop.signum == getattr(signal, "SIGHUP", None) else EXIT_TERMINATED
    finally:
        _stopping.clear()           # an in-process caller's next Ctrl-C interrupts again
