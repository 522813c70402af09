"""Build Goral's Blender extension: dist/goral-<version>-<platform>.zip, one per platform.

    .venv/bin/python packaging/extension.py [--platforms linux-x64 ...] [--out dist]

What it does, with Blender's own tools (the extension builder shipped in the bpy wheel):
the wheels of packaging/wheels.lock are downloaded from PyPI for every platform and for
Python 3.11 and 3.13 (cached under build/wheels/); the extension's own files (what git
tracks, less what the manifest's [build] excludes) are staged in build/extension/ with a
manifest that lists those wheels and the platforms; ``blender_ext.py validate`` checks
it, and ``blender_ext.py build --split-platforms`` writes one zip per platform.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "packaging" / "wheels.lock"
PYTHONS = ("3.11", "3.13")
MARKER = "# PLATFORMS AND WHEELS: packaging/extension.py writes them here in the build's copy."      # Blender 4.5 LTS and 5.0; Blender 5.3
# Blender's platform names, and the wheel platform tags pip may take for each (pip adds
# the older macOS versions of a macOS tag by itself).
PLATFORMS = {
    "linux-x64": ["manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
                  "manylinux2014_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_14_0_arm64"],
    "macos-x64": ["macosx_13_0_x86_64"],
}


def builder() -> Path:
    """blender_ext.py, from the bpy wheel of this environment (found without loading Blender)."""
    import sysconfig

    found = sorted((Path(sysconfig.get_paths()["purelib"]) / "bpy").glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        sys.exit("extension: Blender's extension builder is missing from the bpy wheel")
    return found[-1]


def download(platform: str, folder: Path) -> list[Path]:
    """The locked wheels for one platform and both Pythons, downloaded once into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    for python in PYTHONS:
        tags = [flag for tag in PLATFORMS[platform] for flag in ("--platform", tag)]
        subprocess.run([sys.executable, "-m", "pip", "download", "--isolated", "--disable-pip-version-check",
                        "--no-input", "-q", "--index-url", "https://pypi.org/simple", "--only-binary=:all:",
                        "--no-deps", "--implementation", "cp", "--python-version", python, *tags,
                        "-r", str(LOCK), "-d", str(folder)], check=True)
    return sorted(folder.glob("*.whl"))


def tracked_files() -> list[Path]:
    """The files git tracks or would (not ignored); the builder then drops what the manifest excludes."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                            check=True, capture_output=True).stdout
    return [ROOT / name for name in listed.decode().split("\0") if name]


def stage(wheels: list[Path], platforms: list[str], folder: Path) -> Path:
    """The extension's files with a manifest naming its wheels and platforms."""
    shutil.rmtree(folder, ignore_errors=True)
    for path in tracked_files():
        if path.is_file():
            target = folder / path.relative_to(ROOT)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, target)
    (folder / "wheels").mkdir()
    for wheel in wheels:
        shutil.copy2(wheel, folder / "wheels" / wheel.name)
    manifest = (folder / "blender_manifest.toml").read_text()
    if MARKER not in manifest:
        sys.exit(f"extension: blender_manifest.toml has lost its line {MARKER!r}")
    listed = "".join(f'  "./wheels/{wheel.name}",\n' for wheel in wheels)
    written = ("platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]\n"
               f"wheels = [\n{listed}]")
    manifest = manifest.replace(MARKER, written)
    (folder / "blender_manifest.toml").write_text(manifest)
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--platforms", nargs="+", choices=sorted(PLATFORMS), default=list(PLATFORMS),
                        help="platforms to build for (default: all)")
    parser.add_argument("--out", type=Path, default=ROOT / "dist", help="folder for the zips (default: dist/)")
    args = parser.parse_args(argv)
    wheels: list[Path] = []
    for platform in args.platforms:
        wheels += download(platform, ROOT / "build" / "wheels" / platform)
    unique = sorted({wheel.name: wheel for wheel in wheels}.values(), key=lambda w: w.name)
    source = stage(unique, args.platforms, ROOT / "build" / "extension")
    tool = builder()
    subprocess.run([sys.executable, str(tool), "validate", str(source)], check=True)
    args.out.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, str(tool), "build", "--source-dir", str(source), "--output-dir",
                    str(args.out), "--split-platforms"], check=True)
    for platform in args.platforms:
        for zip_path in sorted(args.out.glob(f"goral-*-{platform.replace('-', '_')}.zip")):
            print(f"wrote {zip_path.relative_to(ROOT) if zip_path.is_relative_to(ROOT) else zip_path} "
                  f"({zip_path.stat().st_size / 2 ** 20:.0f} MiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
