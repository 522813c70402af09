"""The extension's wheels: which platforms and Pythons, which pins for each, and pip to fetch them.

packaging/wheels.lock holds the pins of what Goral bundles, with environment markers
where a wheel is needed on some Pythons only. packaging/locks/<platform>.lock is that
list resolved for one platform by ``packaging/resolve.py``: the same pins, except where a
pinned version has no wheel there, which get the newest version that has one, each with
a comment saying why. Markers are evaluated here for the target, not by pip: pip would
evaluate them for the Python running it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from packaging.markers import Marker
from packaging.requirements import Requirement

# Declared by a bundled wheel, but imported by no bake, here or on a farm (the installed
# extension's test hides everything else and bakes, tests/test_extension.py): left out.
NOT_BUNDLED = {
    "fsspec": "dask's file systems, for its data collections' I/O",
    "partd": "dask.bag's and dask.dataframe's shuffles on disk",
    "urllib3": "distributed's HTTP helpers (Blender ships urllib3 anyway, for requests)",
}

ROOT = Path(__file__).resolve().parents[1]
BASE_LOCK = ROOT / "packaging" / "wheels.lock"
LOCKS = ROOT / "packaging" / "locks"


@dataclass(frozen=True)
class Python:
    """A Python that Blender ships, and the Blender versions that ship it (max exclusive)."""

    version: str
    blender_min: str
    blender_max: str | None


PYTHONS = (Python("3.11", "4.5.0", "5.1.0"),     # Blender 4.5 LTS and 5.0
           Python("3.13", "5.1.0", None))        # Blender 5.1 and later
# Blender's platform names: the wheel tags pip may take for each (pip adds the older macOS
# versions of a macOS tag by itself) and the values of the markers there.
PLATFORMS = {
    "linux-x64": (["manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64",
                   "manylinux2014_x86_64"], {"sys_platform": "linux", "platform_system": "Linux",
                                            "platform_machine": "x86_64"}),
    "windows-x64": (["win_amd64"], {"sys_platform": "win32", "platform_system": "Windows",
                                    "platform_machine": "AMD64"}),
    "macos-arm64": (["macosx_14_0_arm64"], {"sys_platform": "darwin", "platform_system": "Darwin",
                                            "platform_machine": "arm64"}),
    "macos-x64": (["macosx_13_0_x86_64"], {"sys_platform": "darwin", "platform_system": "Darwin",
                                           "platform_machine": "x86_64"}),
}


def lock_path(platform: str) -> Path:
    return LOCKS / f"{platform}.lock"


def requirements(path: Path) -> list[Requirement]:
    """The pins of a lock file, markers kept (comments and blank lines dropped)."""
    lines = (line.split("#", 1)[0].strip() for line in path.read_text().splitlines())
    return [Requirement(line) for line in lines if line]


def environment(platform: str, python: Python) -> dict[str, str]:
    """The marker environment of a Blender on ``platform`` with ``python``."""
    return {**PLATFORMS[platform][1], "python_version": python.version, "python_full_version": f"{python.version}.0",
            "implementation_name": "cpython", "platform_python_implementation": "CPython", "os_name":
            "nt" if platform.startswith("windows") else "posix"}


def applies(requirement: Requirement, platform: str, python: Python) -> bool:
    marker: Marker | None = requirement.marker
    return marker is None or marker.evaluate(environment(platform, python))


def pins_for(platform: str, python: Python, path: Path | None = None) -> list[str]:
    """``name==version`` of every wheel a zip for ``platform`` and ``python`` carries."""
    found = requirements(path or lock_path(platform))
    return [f"{r.name}{r.specifier}" for r in found if applies(r, platform, python)]


def pip(action: str, platform: str, python: Python, pins: list[str], folder: Path) -> subprocess.CompletedProcess:
    """pip finding wheels of ``pins`` for the target: ``download`` into ``folder``, or
    ``resolve``, the same search as an install that writes nothing but its report."""
    tags = [flag for tag in PLATFORMS[platform][0] for flag in ("--platform", tag)]
    common = ["--isolated", "--disable-pip-version-check", "--no-input", "-q", "--index-url",
              "https://pypi.org/simple", "--only-binary=:all:", "--no-deps", "--implementation", "cp",
              "--python-version", python.version, *tags, *pins]
    if action == "download":
        command = ["download", *common, "-d", str(folder)]
    else:
        command = ["install", "--dry-run", "--ignore-installed", "--target", str(folder), "--report", "-",
                   *common]
    return subprocess.run([sys.executable, "-m", "pip", *command], capture_output=True, text=True, timeout=600)


def resolved_versions(platform: str, python: Python, pins: list[str]) -> dict[str, str] | str:
    """What pip would fetch for ``pins``: {name: version}, or pip's complaint when one has no wheel."""
    with tempfile.TemporaryDirectory() as scratch:
        done = pip("resolve", platform, python, pins, Path(scratch))
    if done.returncode != 0:
        return done.stderr.strip().splitlines()[-1] if done.stderr.strip() else f"pip exited {done.returncode}"
    report = json.loads(done.stdout)
    return {item["metadata"]["name"].lower(): item["metadata"]["version"] for item in report["install"]}
