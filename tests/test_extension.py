"""The built extension as an artist installs it: Blender's own Install from Disk into a
clean user folder, enable, bake a sample scene through the operators, disable, remove.

Each Blender step runs in a child process, as a fresh Blender would. This environment
already has Goral's dependencies (they are how the tests run), so the child first drops
the development copy of Goral itself from the import system; the bundled wheels are
then checked where Blender installs them.
"""

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Blender's own Python has only Blender's packages: this environment's others are hidden
# from the child, so each module the add-on imports comes from its wheels or is missing.
BLENDER_ONLY = r'''
import importlib.abc, importlib.machinery, sys, sysconfig
PRELOADED = set(sys.modules)                              # the interpreter's start-up (site, .pth files)
from importlib import metadata
ENVIRONMENT = sysconfig.get_paths()["purelib"]
OWNERS = metadata.packages_distributions()
BLENDER_SHIPS = set(sys.argv[-1].split(","))

class BlenderOnly(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if path is not None or name in sys.builtin_module_names:
            return None                                   # submodules follow their package
        spec = importlib.machinery.PathFinder.find_spec(name, sys.path)
        origin = str(getattr(spec, "origin", None) or (spec.submodule_search_locations or [""])[0] if spec else "")
        if not origin.startswith(ENVIRONMENT) or origin.startswith(f"{ENVIRONMENT}/bpy/"):
            return spec
        if set(OWNERS.get(name, [name])) & BLENDER_SHIPS:
            return spec
        elsewhere = [entry for entry in sys.path if not entry.startswith(ENVIRONMENT)]
        found = importlib.machinery.PathFinder.find_spec(name, elsewhere)
        if found is None:
            raise ModuleNotFoundError(f"{name} is neither Blender's nor in the extension's wheels", name=name)
        return found

sys.meta_path.insert(0, BlenderOnly())
'''

CHILD = BLENDER_ONLY + r'''
import json, os, shutil, sys, tempfile
sys.meta_path = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")]
import importlib.util
assert importlib.util.find_spec("goral") is None, "the development copy is still importable"
import bpy, addon_utils
zip_path, scene_path = sys.argv[-3:-1]
found = {}
found["install"] = sorted(bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                                   enable_on_install=True))
found["enabled"] = [a.module for a in bpy.context.preferences.addons if a.module.endswith(".goral")]
bpy.ops.wm.open_mainfile(filepath=scene_path, load_ui=False)
bpy.context.scene.goral.quality = "DRAFT"
found["bake"] = sorted(bpy.ops.goral.bake())
found["coloured"] = sorted(o.name for o in bpy.context.scene.objects
                           if o.type == "MESH" and "Goral" in o.data.color_attributes)
prefs = bpy.context.preferences.addons[found["enabled"][0]].preferences
prefs.farm, prefs.local_workers, prefs.worker_memory = "LOCAL", 2, 1.0
found["farm_bake"] = sorted(bpy.ops.goral.bake())
found["test_farm"] = sorted(bpy.ops.goral.test_farm())     # a local farm and a Dask client in Blender
import sysconfig
from importlib import metadata
environment = sysconfig.get_paths()["purelib"]          # the test's own site-packages, not the extension's
owners = metadata.packages_distributions()
found["from_the_environment"] = sorted({owner for name, module in list(sys.modules.items())
                                        if name not in PRELOADED and str(getattr(module, "__file__", None) or "").startswith(environment)
                                        and not module.__file__.startswith(f"{environment}/bpy/")
                                        for owner in owners.get(name.split(".")[0], [name.split(".")[0]])})
import subprocess
local = sys.modules["goral.farm.local"]          # the add-on runs from its copy named goral
found["worker_goral"] = subprocess.run([sys.executable, "-c", "import goral, dask; print(goral.__file__)"],
                                       env=local.child_environment(), capture_output=True, text=True,
                                       timeout=60).stdout.strip()
prefs.farm = "HERE"
repo = next(r for r in bpy.context.preferences.extensions.repos if r.module == "user_default")
site = os.path.join(os.path.dirname(repo.directory), ".local", "lib",
                    "python{}.{}".format(*sys.version_info[:2]), "site-packages")
found["wheels"] = sorted(name.removesuffix(".py") for name in os.listdir(site)
                         if not name.endswith((".dist-info", ".libs")))
bpy.ops.preferences.addon_disable(module=found["enabled"][0])
found["uninstall"] = sorted(bpy.ops.extensions.package_uninstall(repo_index=list(
    bpy.context.preferences.extensions.repos).index(repo), pkg_id="goral"))
found["left"] = {
    "scene_property": hasattr(bpy.types.Scene, "goral"),
    "classes": [name for name in dir(bpy.types) if name.startswith("GORAL_")],
    "addons": [a.module for a in bpy.context.preferences.addons if "goral" in a.module],
    "handlers": [f.__module__ for hs in (bpy.app.handlers.depsgraph_update_post, bpy.app.handlers.load_post)
                 for f in hs if "goral" in getattr(f, "__module__", "")],
    "finders": [repr(f) for f in sys.meta_path if "goral" in repr(f).lower()],
    "files": os.path.exists(os.path.join(repo.directory, "goral")),
}
import multiprocessing
found["left"]["processes"] = len(multiprocessing.active_children())
print("RESULT " + json.dumps(found))
'''


@pytest.fixture(scope="module")
def extension_zips() -> dict[str, Path]:
    """The Linux packages, built as `make extension PLATFORMS=linux-x64` builds them: {Python: zip}."""
    done = subprocess.run([sys.executable, str(ROOT / "packaging" / "extension.py"), "--platforms", "linux-x64"],
                          capture_output=True, text=True, cwd=ROOT, timeout=1200)
    assert done.returncode == 0, done.stdout + done.stderr
    found = {python: sorted((ROOT / "dist").glob(f"goral-*-linux-x64-python{python}.zip")) for python in ("3.11", "3.13")}
    assert all(found.values()), done.stdout
    return {python: zips[-1] for python, zips in found.items()}


@pytest.fixture(scope="module")
def extension_zip(extension_zips) -> Path:
    """The package for this Blender's Python."""
    return extension_zips["{}.{}".format(*sys.version_info[:2])]


# What the add-on may import from outside its own wheels: Blender itself and what Blender ships
# (bpy's own requirements, and theirs).
BLENDER_SHIPS = {"bpy", "numpy", "OpenImageIO", "requests", "urllib3", "certifi", "idna", "charset-normalizer",
                 "zstandard", "Cython", "cattrs", "attrs"}


def test_each_zip_holds_the_extension_s_code_and_only_its_python_s_wheels(extension_zips):
    import tomllib
    import zipfile

    for python, path in extension_zips.items():
        archive = zipfile.ZipFile(path)
        names = archive.namelist()
        assert "blender_manifest.toml" in names and "addon/operators.py" in names and "core/bake.py" in names
        assert not [n for n in names if n.split("/")[0] in {"tests", "bench", "docs", "sample_scenes", "out",
                                                             "packaging", ".venv", ".git", "build", "dist"}]
        wheels = [n.removeprefix("wheels/") for n in names if n.startswith("wheels/")]
        for name in ("embreex", "dask", "distributed", "cryptography", "numba", "llvmlite"):
            assert any(w.startswith(f"{name}-") for w in wheels), (python, name)
        tag = "cp" + python.replace(".", "")
        other = {"3.11": "cp313", "3.13": "cp311"}[python]
        assert not [w for w in wheels if f"-{other}-{other}-" in w], (python, wheels)  # the other line's
        assert [w for w in wheels if f"-{tag}-{tag}-" in w]                        # (abi3 ones serve both)
        assert not [w for w in wheels if w.startswith(("numpy-", "OpenImageIO-", "scipy-", "fsspec-", "partd-"))]
        assert any(w.startswith("importlib_metadata-") for w in wheels) == (python == "3.11")   # stdlib from 3.12
        manifest = tomllib.loads(archive.read("blender_manifest.toml").decode())
        assert manifest["platforms"] == ["linux-x64"]
        assert sorted(f"./wheels/{w}" for w in wheels) == sorted(manifest["wheels"])
        assert (manifest["blender_version_min"], manifest.get("blender_version_max")) == {
            "3.11": ("4.5.0", "5.1.0"), "3.13": ("5.1.0", None)}[python]
        assert path.stat().st_size <= 100 * 2 ** 20, f"{path.name}: {path.stat().st_size / 2 ** 20:.1f} MiB"


def test_blender_refuses_the_other_line_s_zip_with_its_reason(extension_zips, tmp_path):
    here = "{}.{}".format(*sys.version_info[:2])
    other = next(path for python, path in extension_zips.items() if python != here)
    script = ("import sys, bpy\n"
              "bpy.ops.extensions.package_install_files(filepath=sys.argv[-1], repo='user_default',"
              " enable_on_install=True)\n"
              "print('ENABLED', [a.module for a in bpy.context.preferences.addons if 'goral' in a.module])\n")
    done = subprocess.run([sys.executable, "-P", "-c", script, str(other)], capture_output=True, text=True,
                          env={**__import__("os").environ, "BLENDER_USER_RESOURCES": str(tmp_path)}, timeout=300)
    assert "ENABLED []" in done.stdout, done.stdout[-2000:] + done.stderr[-2000:]
    reason = {"3.11": "doesn't meet the minimum supported version (5.1.0)",
              "3.13": "must be less than the maximum version (5.1.0)"}[here]
    assert reason in done.stdout + done.stderr, done.stdout[-2000:] + done.stderr[-2000:]
    assert not (tmp_path / "extensions" / "user_default" / "goral").exists()


def test_every_platform_and_python_finds_a_wheel_of_every_pin():
    """The build's own search (pip, metadata only) for all four platforms and both Pythons, so
    a pin without a wheel somewhere fails here rather than in a release."""
    done = subprocess.run([sys.executable, str(ROOT / "packaging" / "extension.py"), "--resolve-only"],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "8 of 8 platform and Python locks resolve" in done.stdout


def test_the_lock_holds_every_dependency_its_wheels_declare_for_each_platform_and_python():
    """Blender installs the listed wheels and nothing they ask for: each pin's own
    requirements (as this environment's installed copy declares them, for the markers of
    every platform and Python) are pinned too, are Blender's (numpy), or are among those
    left out by name (wheels.NOT_BUNDLED), which the installed extension's bake shows unused."""
    from importlib import metadata

    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    sys.path.insert(0, str(ROOT / "packaging"))
    import wheels

    missing = set()
    for platform in wheels.PLATFORMS:
        for python in wheels.PYTHONS:
            pinned = {canonicalize_name(pin.split("==")[0]) for pin in wheels.pins_for(platform, python)}
            for name in pinned:
                try:
                    declared = metadata.requires(name) or []
                except metadata.PackageNotFoundError:
                    continue                        # not installed on this Python (3.11-only ones)
                for text in declared:
                    need = Requirement(text)
                    environment = {**wheels.environment(platform, python), "extra": ""}
                    if need.marker is not None and not need.marker.evaluate(environment):
                        continue
                    if canonicalize_name(need.name) not in pinned | {"numpy"} | set(wheels.NOT_BUNDLED):
                        missing.add((platform, python.version, name, need.name))
    assert not missing, sorted(missing)


def test_every_platform_s_lock_holds_the_base_lock_s_pins_or_a_fallback_it_explains():
    sys.path.insert(0, str(ROOT / "packaging"))
    import wheels

    for platform in wheels.PLATFORMS:
        lines = wheels.lock_path(platform).read_text().splitlines()
        for python in wheels.PYTHONS:
            resolved = dict(pin.split("==") for pin in wheels.pins_for(platform, python))
            pinned = dict(pin.split("==") for pin in wheels.pins_for(platform, python, wheels.BASE_LOCK))
            assert {n.lower() for n in resolved} == {n.lower() for n in pinned}, (platform, python)
            for name, version in pinned.items():
                got = next(v for n, v in resolved.items() if n.lower() == name.lower())
                if got != version:
                    line = next(line for line in lines if line.lower().startswith(f"{name.lower()}=={got}"))
                    assert f"{version} has no wheel for {platform}" in line, line


def test_install_from_disk_enable_bake_disable_remove_leaves_nothing(extension_zip, tmp_path):
    import shutil

    scene = tmp_path / "cornell_box.blend"
    shutil.copy(ROOT / "sample_scenes" / "cornell_box.blend", scene)
    user = tmp_path / "user"
    user.mkdir()
    env = {**__import__("os").environ, "BLENDER_USER_RESOURCES": str(user)}
    done = subprocess.run([sys.executable, "-P", "-c", CHILD, str(extension_zip), str(scene),
                           ",".join(sorted(BLENDER_SHIPS))], capture_output=True,
                          text=True, cwd=tmp_path, env=env, timeout=600)
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and lines, done.stdout[-3000:] + done.stderr[-3000:]
    found = json.loads(lines[-1][len("RESULT "):])
    assert found["install"] == ["FINISHED"] and found["enabled"] == ["bl_ext.user_default.goral"]
    assert found["bake"] == ["FINISHED"] and found["farm_bake"] == ["FINISHED"] and found["test_farm"] == ["FINISHED"]
    # Local workers import the installed extension under the name goral, not the development copy.
    assert found["worker_goral"] == str(user / "extensions" / "user_default" / "goral" / "__init__.py")
    assert set(found["coloured"]) >= {"Floor", "Ceiling", "Tall Block", "Short Block"}
    for module in ("embreex", "dask", "distributed", "cryptography", "numba", "threadpoolctl"):
        assert module in found["wheels"], module                       # what Blender installed
    assert "scipy" not in found["wheels"]
    # Baking here and on a local farm imported nothing but the wheels, Blender and what it ships.
    assert set(found["from_the_environment"]) <= BLENDER_SHIPS, found["from_the_environment"]
    assert found["uninstall"] == ["FINISHED"]
    assert found["left"] == {"scene_property": False, "classes": [], "addons": [], "handlers": [], "finders": [],
                             "files": False, "processes": 0}


SECOND = r'''
import json, sys
sys.meta_path = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")]
import bpy, importlib.metadata
goral_zip, other_zip, scene_path = sys.argv[-3:]
found = {}
for path in (goral_zip, other_zip):
    found.setdefault("install", []).append(sorted(bpy.ops.extensions.package_install_files(
        filepath=path, repo="user_default", enable_on_install=True)))
found["enabled"] = sorted(a.module for a in bpy.context.preferences.addons if a.module.startswith("bl_ext."))
found["dask"] = importlib.metadata.version("dask")
bpy.ops.wm.open_mainfile(filepath=scene_path, load_ui=False)
bpy.context.scene.goral.quality = "DRAFT"
found["bake"] = sorted(bpy.ops.goral.bake())
preferences = sys.modules["goral.addon.preferences"]
preferences.check_bundled_farm()                 # Goral's own Dask is the one loaded: no error
real = importlib.metadata.version
importlib.metadata.version = lambda name: "2099.1.0" if name == "dask" else real(name)
try:
    preferences.check_bundled_farm()
    found["refused"] = None
except Exception as error:
    found["refused"] = str(error)
print("RESULT " + json.dumps(found))
'''


def other_extension(tmp_path: Path, dask_version: str) -> Path:
    """A second extension, built by Blender's builder, that bundles another Dask."""
    source = tmp_path / "other_dask"
    (source / "wheels").mkdir(parents=True)
    for name in ("dask", "distributed"):
        subprocess.run([sys.executable, "-m", "pip", "download", "--isolated", "--disable-pip-version-check", "-q",
                        "--index-url", "https://pypi.org/simple", "--no-deps", "--only-binary=:all:",
                        f"{name}=={dask_version}", "-d", str(source / "wheels")], check=True, timeout=300)
    wheels = ", ".join(f'"./wheels/{w.name}"' for w in sorted((source / "wheels").glob("*.whl")))
    (source / "blender_manifest.toml").write_text(
        'schema_version = "1.0.0"\nid = "other_dask"\nversion = "1.0.0"\nname = "Other Dask"\n'
        'tagline = "Bundles another Dask"\nmaintainer = "Test"\ntype = "add-on"\n'
        f'blender_version_min = "4.2.0"\nlicense = ["SPDX:GPL-3.0-or-later"]\nwheels = [{wheels}]\n')
    (source / "__init__.py").write_text("def register():\n    import dask\n\n\ndef unregister():\n    pass\n")
    import sysconfig

    builder = sorted((Path(sysconfig.get_paths()["purelib"]) / "bpy").glob(
        "*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))[-1]
    subprocess.run([sys.executable, str(builder), "build", "--source-dir", str(source), "--output-dir",
                    str(tmp_path)], check=True, capture_output=True, timeout=300)
    return tmp_path / "other_dask-1.0.0.zip"


def test_a_second_extension_bundling_another_dask_leaves_goral_working(extension_zip, tmp_path):
    """Blender keeps the newest wheel of a package that two extensions bundle; no Dask on
    PyPI is newer than Goral's, so an older one loses and Goral bakes as before. A newer
    one would win: Goral then refuses its farm (which needs its own Dask), by name."""
    import shutil

    other = other_extension(tmp_path, "2026.8.0")
    scene = tmp_path / "cornell_box.blend"
    shutil.copy(ROOT / "sample_scenes" / "cornell_box.blend", scene)
    user = tmp_path / "user"
    user.mkdir()
    env = {**__import__("os").environ, "BLENDER_USER_RESOURCES": str(user)}
    done = subprocess.run([sys.executable, "-P", "-c", SECOND, str(extension_zip), str(other), str(scene)],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=600)
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and lines, done.stdout[-3000:] + done.stderr[-3000:]
    found = json.loads(lines[-1][len("RESULT "):])
    assert found["install"] == [["FINISHED"], ["FINISHED"]]
    assert found["enabled"] == ["bl_ext.user_default.goral", "bl_ext.user_default.other_dask"]
    assert found["dask"] == "2026.11.0" and found["bake"] == ["FINISHED"]
    assert "another extension installed dask 2099.1.0" in found["refused"]


BLENDER_COMMAND = r"""
import sys
sys.meta_path = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")]
import bpy
zip_path, *command = sys.argv[sys.argv.index("--goral") + 1:]
installed = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
assert sorted(installed) == ["FINISHED"], installed
import goral
assert "user_default" in goral.__file__, goral.__file__          # the installed extension's files
# What `blender -b --command goral …` calls: the handler the extension registered.
sys.exit(sys.modules["goral.addon.commands"].execute(command))
"""


def test_blender_s_goral_scheduler_and_worker_commands_serve_a_bake_with_the_same_bits(extension_zip, tmp_path):
    """A farm of render nodes with only Blender: the installed extension's `goral
    scheduler` and `goral worker` (its registered command handler, called as Blender
    calls it) serve a `python -m goral bake`, which gives the bits the same bake gets
    from `python -m goral scheduler` and `python -m goral worker`."""
    import os
    import shutil

    from distributed import Client

    from goral.farm.certs import write_farm_certificates
    from goral.farm.local import LocalFarm
    from goral.farm.security import security_for

    scene = tmp_path / "cornell_box.blend"
    shutil.copy(ROOT / "sample_scenes" / "cornell_box.blend", scene)

    def bake_on(address: str, tls_dir: Path, name: str) -> dict:
        report = tmp_path / f"{name}.json"
        done = subprocess.run([sys.executable, "-m", "goral", "bake", str(scene), "-o", str(tmp_path / f"{name}.blend"),
                               "--scheduler", address, "--tls-dir", str(tls_dir), "--quality", "draft",
                               "--no-cache", "--report", str(report)], capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
        return json.loads(report.read_text())

    def blender(*command) -> subprocess.Popen:
        user = tmp_path / f"user-{command[0]}"             # each node its own Blender user folder
        user.mkdir()
        return subprocess.Popen([sys.executable, "-P", "-c", BLENDER_COMMAND, "--goral", str(extension_zip),
                                 *map(str, command)], env={**os.environ, "BLENDER_USER_RESOURCES": str(user)},
                                cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    with LocalFarm(workers=1) as farm:
        by_python = bake_on(farm.address, farm.tls_dir, "python")

    certs = tmp_path / "certs"
    write_farm_certificates(certs, hosts=["127.0.0.1"])
    address_file = tmp_path / "scheduler-address"
    nodes = [blender("scheduler", "--port", "0", "--tls-dir", certs, "--address-file", address_file)]
    try:
        deadline = time.monotonic() + 180
        while not address_file.exists():
            assert nodes[0].poll() is None and time.monotonic() < deadline, nodes[0].stderr.read()
            time.sleep(0.2)
        address = address_file.read_text()
        nodes.append(blender("worker", "--scheduler", address, "--tls-dir", certs, "--name", "blender"))
        with Client(address, security=security_for("client", certs), timeout=60) as client:
            client.wait_for_workers(1, timeout=180)
            names = {w["name"] for w in client.scheduler_info()["workers"].values()}
        assert names == {"blender"}, names
        by_blender = bake_on(address, certs, "blender")
    finally:
        for node in reversed(nodes):
            node.terminate()
            node.wait(timeout=30)
    assert by_blender["objects"] == by_python["objects"]              # every object's light, to the bit
    assert by_blender["rays"] == by_python["rays"] and by_blender["patches"] == by_python["patches"]


ROUND_TRIP = r'''
import json, sys, threading, time
from types import SimpleNamespace
sys.meta_path = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")]
import bpy
import numpy as np
zip_path, scene_path, helpers = sys.argv[-3:]
installed = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
assert sorted(installed) == ["FINISHED"], installed
operators, job = sys.modules["goral.addon.operators"], sys.modules["goral.addon.job"]
MODES = [m[0] for m in sys.modules["goral.addon.hookup"].MODES]
sys.path.insert(0, helpers)
import blends                                               # the tests' scene builder (bpy and numpy only)
found = {"operators": operators.__file__, "modes": MODES}


def opened():
    bpy.ops.wm.open_mainfile(filepath=scene_path, load_ui=False)
    scene = bpy.context.scene
    scene.goral.quality, scene.goral.use_cache = "DRAFT", False
    return scene


def colours(scene):
    out = {}
    for obj in scene.objects:
        if obj.type == "MESH" and "Goral" in obj.data.color_attributes:
            data = obj.data.color_attributes["Goral"].data
            values = np.empty(len(data) * 4, np.float32)
            data.foreach_get("color", values)
            out[obj.name] = values.reshape(-1, 4)[:, :3]
    return out


def spread(after, before):
    """The largest change of any corner, as a share of its object's brightest corner before."""
    assert after.keys() == before.keys(), (sorted(after), sorted(before))
    return max(float(np.abs(after[n] - before[n]).max() / before[n].max()) for n in before)


class Modal(SimpleNamespace):                               # the operator instance Blender would make
    def __init__(self):
        super().__init__(reports=[], _timer=None)

    def report(self, kinds, message):
        self.reports.append(message)


def tick(operator, kind="TIMER"):
    return operators.GORAL_OT_bake.modal(operator, bpy.context, SimpleNamespace(type=kind))


def esc_when(ready):
    """Starts the modal bake, presses Esc once ``ready(progress)``; seconds to the thread's end."""
    operator = Modal()
    assert operators.start(operator, bpy.context), operator.reports
    work, deadline = job.running, time.monotonic() + 120
    while not ready(work.progress):
        assert time.monotonic() < deadline and work.running, work.progress
        assert tick(operator) == {"RUNNING_MODAL"}, operator.reports
        time.sleep(0.005)
    clock = time.perf_counter()
    tick(operator, "ESC")
    work.wait(timeout=30)
    latency = time.perf_counter() - clock
    said = []
    for _ in range(200):
        outcome = tick(operator)
        if outcome != {"RUNNING_MODAL"}:
            break
        time.sleep(0.02)
    return {"latency": latency, "outcome": sorted(outcome), "said": operator.reports,
            "alive": any(t.name == "goral-bake" and t.is_alive() for t in threading.enumerate())}


# Bake, then each hook-up mode and two re-bakes through it: the same colours.
scene = opened()
assert bpy.ops.goral.bake() == {"FINISHED"}
first = colours(scene)
for mode in MODES:
    assert bpy.ops.goral.hook_up(mode=mode) == {"FINISHED"}
    assert bpy.ops.goral.bake() == {"FINISHED"} and bpy.ops.goral.bake() == {"FINISHED"}
    found["rebake " + mode] = spread(colours(scene), first)
    assert bpy.ops.goral.unhook() == {"FINISHED"}

# Clear with the hook-up in place, then Bake.
assert bpy.ops.goral.hook_up(mode=MODES[0]) == {"FINISHED"}
found["clear"] = sorted(bpy.ops.goral.clear())
found["cleared"] = sorted(colours(scene))
found["bake after clear"] = sorted(bpy.ops.goral.bake())
found["after clear"] = spread(colours(scene), first)

# Hidden in the viewport (H, and Disable in Viewports): baked, and its shadow with it;
# Disable in Renders leaves it out, so the floor under it changes.
scene.objects["Short Block"].hide_set(True)
scene.objects["Tall Block"].hide_viewport = True
assert bpy.ops.goral.bake() == {"FINISHED"}
found["hidden baked"] = sorted(colours(scene))
found["hidden"] = spread(colours(scene), first)
scene.objects["Short Block"].hide_render = True
assert bpy.ops.goral.bake() == {"FINISHED"}
floor = colours(scene)["Floor"]
found["without the block"] = float(np.abs(floor - first["Floor"]).max() / first["Floor"].max())
scene.objects["Short Block"].hide_render = False

# Edit Mode: baked in Object Mode, back in Edit Mode after.
floor = scene.objects["Floor"]
for obj in scene.objects:
    obj.select_set(obj is floor)
bpy.context.view_layer.objects.active = floor
bpy.ops.object.mode_set(mode="EDIT")
found["edit mode bake"] = sorted(bpy.ops.goral.bake())
found["mode after"] = bpy.context.mode

# Esc pressed while the scene is read: Blender holds the key until the read ends, so the
# bake's first event is that Esc.
bpy.ops.object.mode_set(mode="OBJECT")
found["esc at export"] = esc_when(lambda progress: True)
# Esc during the contact cutting of a floor under 400 boxes (in the opened file: factory
# settings would disable the extension).
scene = opened()
for obj in list(scene.objects):
    bpy.data.objects.remove(obj)
xs = np.linspace(-2.0, 2.0, 41)
grid = np.stack(np.meshgrid(xs, xs), axis=-1).reshape(-1, 2)
i, j = np.meshgrid(np.arange(40), np.arange(40))
corner = (j * 41 + i).ravel()
blends.mesh_object(scene, "Floor", np.column_stack([grid, np.zeros(len(grid))]),
                   np.stack([corner, corner + 1, corner + 42, corner + 41], axis=1), blends.material("Grey"))
cube = np.array([(x, y, z) for z in (0, 1) for y in (-0.05, 0.05) for x in (-0.05, 0.05)]) * [1, 1, 0.1]
sides = np.array([(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)])
points, faces = [], []
for k in range(400):
    turn = 0.37 * k
    spin = np.array([[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]])
    points.append(cube @ spin.T + [-1.8 + 3.6 * (k % 20) / 19 + 0.013, -1.8 + 3.6 * (k // 20) / 19, 0.0])
    faces.append(sides + 8 * k)
blends.mesh_object(scene, "Boxes", np.concatenate(points), np.concatenate(faces), blends.material("Red"))
scene.collection.objects.link(bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN")))
scene.goral.quality, scene.goral.use_cache, scene.goral.patch_size = "DRAFT", False, 0.01
found["esc at contacts"] = esc_when(lambda p: p.stage == "patches" and p.total > 1 and p.done > 0)
found["contacts coloured"] = sorted(colours(scene))

# A Patch Size the pre-flight refuses never starts a thread.
scene = opened()
scene.goral.patch_size = 1e-4
threads = len(threading.enumerate())
try:
    bpy.ops.goral.bake()
    found["refused"] = None
except RuntimeError as error:
    found["refused"] = str(error)
found["threads"] = len(threading.enumerate()) - threads
found["refused coloured"] = sorted(colours(scene))
print("RESULT " + json.dumps(found))
'''


def test_the_installed_extension_s_round_trip_hook_up_clear_hidden_edit_mode_esc_and_refusal(extension_zip, tmp_path):
    """Issue 23's round trip through the installed zip (run on both Blender lines by make
    test): a re-bake through each Use Bake in Materials mode gives the same colours within
    0.1 %; Clear then Bake works; viewport-hidden objects are baked and keep their shadow;
    a bake from Edit Mode returns to it; Esc stops the worker thread within a second, at the
    scene's reading and in the contact cutting; a refused Patch Size never starts."""
    import os
    import shutil

    scene = tmp_path / "cornell_box.blend"
    shutil.copy(ROOT / "sample_scenes" / "cornell_box.blend", scene)
    user = tmp_path / "user"
    user.mkdir()
    done = subprocess.run([sys.executable, "-P", "-c", ROUND_TRIP, str(extension_zip), str(scene),
                           str(ROOT / "tests" / "scenes")], capture_output=True, text=True, cwd=tmp_path,
                          env={**os.environ, "BLENDER_USER_RESOURCES": str(user)}, timeout=900)
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and lines, done.stdout[-3000:] + done.stderr[-3000:]
    found = json.loads(lines[-1][len("RESULT "):])
    print(json.dumps({k: v for k, v in found.items() if not k.startswith("esc")}, indent=1))
    assert str(user) in found["operators"]                              # the installed copy ran
    assert found["modes"] == ["PREVIEW", "EXPORT"]
    for mode in found["modes"]:
        assert found["rebake " + mode] < 1e-3, (mode, found["rebake " + mode])
    assert found["clear"] == ["FINISHED"] and found["cleared"] == []
    assert found["bake after clear"] == ["FINISHED"] and found["after clear"] < 1e-3
    assert {"Short Block", "Tall Block"} <= set(found["hidden baked"]) and found["hidden"] < 1e-3
    assert found["without the block"] > 0.02                            # its shadow is real: 20× the spread
    assert found["edit mode bake"] == ["FINISHED"] and found["mode after"] == "EDIT_MESH"
    for stage in ("esc at export", "esc at contacts"):
        esc = found[stage]
        print(f"{stage}: the thread ended {esc['latency'] * 1000:.0f} ms after Esc")
        assert esc["latency"] < 1.0 and not esc["alive"], (stage, esc)
        assert esc["outcome"] == ["CANCELLED"] and any("cancelled" in m for m in esc["said"]), (stage, esc)
    assert found["contacts coloured"] == []
    assert found["refused"] and "patch size" in found["refused"].lower(), found["refused"]
    assert found["threads"] == 0 and found["refused coloured"] == []
