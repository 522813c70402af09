"""Build Goral's Blender extension: one zip per platform and Blender line, in dist/.

    .venv/bin/python packaging/extension.py [--platforms linux-x64 ...] [--pythons 3.11 3.13] [--out dist]
    .venv/bin/python packaging/extension.py --resolve-only     (pip's search for every wheel, nothing fetched)

What it does, with Blender's own tools (the extension builder shipped in the bpy wheel):
for each platform and each Python Blender ships (3.11 for Blender 4.5 LTS and 5.0, 3.13
for 5.1 and later), the wheels of packaging/locks/<platform>.lock for that Python are
downloaded from PyPI (cached under build/wheels/); the extension's own files (what git
tracks, less what the manifest's [build] excludes) are staged in build/extension/ with a
manifest naming that platform, those wheels and the Blender versions of that Python;
``blender_ext.py build`` writes dist/goral-<version>-<platform>-python<X.Y>.zip and
``blender_ext.py validate`` checks the zip.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import wheels
from packaging.utils import canonicalize_name, parse_wheel_filename
from packaging.version import Version

ROOT = wheels.ROOT
MARKER = "# PLATFORMS AND WHEELS: packaging/extension.py writes them here in the build's copy."


def builder() -> Path:
    """blender_ext.py, from the bpy wheel of this environment (found without loading Blender)."""
    import sysconfig

    found = sorted((Path(sysconfig.get_paths()["purelib"]) / "bpy").glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        sys.exit("extension: Blender's extension builder is missing from the bpy wheel")
    return found[-1]


def download(platform: str, python: wheels.Python, folder: Path) -> list[Path]:
    """The wheels of one platform's lock for one Python, downloaded once into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    pins = wheels.pins_for(platform, python)
    done = wheels.pip("download", platform, python, pins, folder)
    if done.returncode != 0:
        sys.exit(f"extension: pip found no wheel for {platform}, Python {python.version}: "
                 f"{done.stderr.strip().splitlines()[-1] if done.stderr.strip() else done.returncode}; "
                 "run `make extension-lock` after changing packaging/wheels.lock")
    wanted = {(canonicalize_name(pin.split("==")[0]), Version(pin.split("==")[1])) for pin in pins}
    return sorted(w for w in folder.glob("*.whl") if parse_wheel_filename(w.name)[:2] in wanted)  # not older pins


def unresolved() -> list[str]:
    """pip's complaint for every platform and Python whose lock has a pin without a wheel."""
    jobs = [(platform, python) for platform in wheels.PLATFORMS for python in wheels.PYTHONS]

    def check(job):
        platform, python = job
        found = wheels.resolved_versions(platform, python, wheels.pins_for(platform, python))
        return None if isinstance(found, dict) else f"{platform}, Python {python.version}: {found}"

    with ThreadPoolExecutor(len(jobs)) as pool:              # pip waits on the network, not the CPU
        return [problem for problem in pool.map(check, jobs) if problem]


def tracked_files() -> list[Path]:
    """The files git tracks or would (not ignored); the builder then drops what the manifest excludes."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            check=True, capture_output=True).stdout
    return [ROOT / name for name in listed.decode().split("\0") if name]


def stage(wheel_files: list[Path], platform: str, python: wheels.Python, folder: Path) -> Path:
    """The extension's files with a manifest naming its wheels, platform and Blender versions."""
    shutil.rmtree(folder, ignore_errors=True)
    for path in tracked_files():
        if path.is_file():
            target = folder / path.relative_to(ROOT)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
    (folder / "wheels").mkdir()
    for wheel in wheel_files:
        shutil.copy2(wheel, folder / "wheels" / wheel.name)
    manifest = (folder / "blender_manifest.toml").read_text()
    if MARKER not in manifest:
        sys.exit(f"extension: blender_manifest.toml has lost its line {MARKER!r}")
    lowest = 'blender_version_min = "4.5.0"'
    if lowest not in manifest:
        sys.exit(f"extension: blender_manifest.toml has lost its line {lowest!r}")
    manifest = manifest.replace(lowest, f'blender_version_min = "{python.blender_min}"'
                                + (f'\nblender_version_max = "{python.blender_max}"' if python.blender_max else ""))
    listed = "".join(f'  "./wheels/{wheel.name}",\n' for wheel in wheel_files)
    manifest = manifest.replace(MARKER, f'platforms = ["{platform}"]\nwheels = [\n{listed}]')
    (folder / "blender_manifest.toml").write_text(manifest)
    return folder


def zip_name(platform: str, python: wheels.Python) -> str:
    import tomllib

    version = tomllib.loads((ROOT / "blender_manifest.toml").read_text())["version"]
    return f"goral-{version}-{platform}-python{python.version}.zip"


def build(platform: str, python: wheels.Python, out: Path) -> Path:
    wheel_files = download(platform, python, ROOT / "build" / "wheels" / platform / python.version)
    source = stage(wheel_files, platform, python, ROOT / "build" / "extension")
    tool = builder()
    out.mkdir(parents=True, exist_ok=True)
    target = out / zip_name(platform, python)
    subprocess.run([sys.executable, str(tool), "build", "--source-dir", str(source), "--output-filepath",
                    str(target)], check=True, stdout=subprocess.DEVNULL)
    subprocess.run([sys.executable, str(tool), "validate", str(target)], check=True, stdout=subprocess.DEVNULL)
    return target


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--platforms", nargs="+", choices=sorted(wheels.PLATFORMS), default=list(wheels.PLATFORMS),
                        help="platforms to build for (default: all)")
    parser.add_argument("--pythons", nargs="+", choices=[p.version for p in wheels.PYTHONS],
                        default=[p.version for p in wheels.PYTHONS], help="Blender lines, by Python (default: both)")
    parser.add_argument("--out", type=Path, default=ROOT / "dist", help="folder for the zips (default: dist/)")
    parser.add_argument("--resolve-only", action="store_true",
                        help="only ask pip for every platform's and Python's wheels, and fetch nothing")
    args = parser.parse_args(argv)
    if args.resolve_only:
        problems = unresolved()
        for problem in problems:
            print(f"extension: no wheel: {problem}", file=sys.stderr)
        print(f"{len(wheels.PLATFORMS) * len(wheels.PYTHONS) - len(problems)} of "
              f"{len(wheels.PLATFORMS) * len(wheels.PYTHONS)} platform and Python locks resolve")
        return 1 if problems else 0
    for platform in args.platforms:
        for python in (p for p in wheels.PYTHONS if p.version in args.pythons):
            target = build(platform, python, args.out)
            shown = target.relative_to(ROOT) if target.is_relative_to(ROOT) else target
            print(f"wrote {shown} ({target.stat().st_size / 2 ** 20:.1f} MiB), validated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
