"""Resolve packaging/wheels.lock for each platform: packaging/locks/<platform>.lock.

    .venv/bin/python packaging/resolve.py [--platforms linux-x64 ...]      (make extension-lock)

For each platform and each of Blender's Pythons, pip looks for a wheel of every pin (a
dry run: metadata only). Where a pinned version has none, pip is asked for the newest
version up to the pin that has one, and that version is written in the platform's lock
with a comment naming the missing wheel; a pin that differs between the two Pythons is
written twice, with python_version markers. Run it after changing wheels.lock.
"""

from __future__ import annotations

import argparse
import re
import sys
from concurrent.futures import ThreadPoolExecutor

import wheels

MISSING = re.compile(r"No matching distribution found for ([A-Za-z0-9_.\-]+)")


def resolve(platform: str, python: wheels.Python) -> dict[str, tuple[str, str]]:
    """{name: (version, why)} for one platform and Python: the pins, with fallbacks."""
    pins = {r.name.lower(): str(r.specifier)[2:] for r in wheels.requirements(wheels.BASE_LOCK)
            if wheels.applies(r, platform, python)}
    chosen = {name: (version, "") for name, version in pins.items()}
    while True:
        found = wheels.resolved_versions(platform, python, [f"{n}=={v}" for n, (v, _) in chosen.items()])
        if isinstance(found, dict):
            return chosen
        missing = MISSING.search(found)
        if missing is None:
            sys.exit(f"resolve: pip failed for {platform}, Python {python.version}: {found}")
        name = missing.group(1).split("==")[0].lower()
        if chosen[name][1]:
            sys.exit(f"resolve: {name} {chosen[name][0]} was found and is now missing for {platform}: {found}")
        newest = wheels.resolved_versions(platform, python, [f"{name}<={pins[name]}"])
        if not isinstance(newest, dict):
            sys.exit(f"resolve: no version of {name} up to {pins[name]} has a wheel for {platform}, "
                     f"Python {python.version}: {newest}")
        chosen[name] = (newest[name], f"{pins[name]} has no wheel for {platform}")


def lock_text(platform: str, by_python: dict[str, dict[str, tuple[str, str]]]) -> str:
    lines = [f"# packaging/wheels.lock resolved for {platform} by packaging/resolve.py (make extension-lock):",
             "# the pins, except where a pinned version has no wheel here. Do not edit; run it again."]
    names = sorted({name for chosen in by_python.values() for name in chosen})
    for name in names:
        versions = {python: chosen[name] for python, chosen in by_python.items() if name in chosen}
        if len(versions) == len(by_python) and len({v for v, _ in versions.values()}) == 1:
            version, why = next(iter(versions.values()))
            on = " and ".join(python for python, (_, said) in versions.items() if said)
            lines.append(f"{name}=={version}" + (f"  # {why} on Python {on}: the newest that has one" if on else ""))
            continue
        for python, (version, why) in versions.items():
            lines.append(f'{name}=={version}; python_version == "{python}"'
                         + (f"  # {why} on Python {python}: the newest that has one" if why else ""))
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--platforms", nargs="+", choices=sorted(wheels.PLATFORMS), default=list(wheels.PLATFORMS))
    args = parser.parse_args(argv)
    jobs = [(platform, python) for platform in args.platforms for python in wheels.PYTHONS]
    with ThreadPoolExecutor(len(jobs)) as pool:              # pip waits on the network, not the CPU
        results = dict(zip(jobs, pool.map(lambda job: resolve(*job), jobs)))
    wheels.LOCKS.mkdir(exist_ok=True)
    for platform in args.platforms:
        text = lock_text(platform, {python.version: results[platform, python] for python in wheels.PYTHONS})
        wheels.lock_path(platform).write_text(text)
        fallbacks = [line for line in text.splitlines() if "  # " in line]
        print(f"wrote {wheels.lock_path(platform).relative_to(wheels.ROOT)}"
              + "".join(f"\n  {line}" for line in fallbacks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
