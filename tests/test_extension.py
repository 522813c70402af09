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

CHILD = r'''
import json, os, shutil, sys, tempfile
sys.meta_path = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")]
import importlib.util
assert importlib.util.find_spec("goral") is None, "the development copy is still importable"
import bpy, addon_utils
zip_path, scene_path = sys.argv[-2:]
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
def extension_zip() -> Path:
    """The Linux package, built as `make extension PLATFORMS=linux-x64` builds it."""
    done = subprocess.run([sys.executable, str(ROOT / "packaging" / "extension.py"), "--platforms", "linux-x64"],
                          capture_output=True, text=True, cwd=ROOT, timeout=1200)
    assert done.returncode == 0, done.stdout + done.stderr
    found = sorted((ROOT / "dist").glob("goral-*-linux_x64.zip"))
    assert found, done.stdout
    return found[-1]


def test_the_built_zip_holds_the_extension_s_code_and_wheels_only(extension_zip):
    import zipfile

    names = zipfile.ZipFile(extension_zip).namelist()
    assert "blender_manifest.toml" in names and "addon/operators.py" in names and "core/bake.py" in names
    assert not [n for n in names if n.split("/")[0] in {"tests", "bench", "docs", "sample_scenes", "out",
                                                         "packaging", ".venv", ".git", "build", "dist"}]
    wheels = [n for n in names if n.startswith("wheels/")]
    for name in ("embreex", "dask", "distributed", "cryptography", "numba", "scipy"):
        for python in ("cp311", "cp313"):
            assert any(n.startswith(f"wheels/{name}-") and (python in n or "py3-none" in n or "abi3" in n)
                       for n in wheels), (name, python)
    assert not [n for n in wheels if n.startswith(("wheels/numpy-", "wheels/OpenImageIO-"))]  # Blender's own


def test_install_from_disk_enable_bake_disable_remove_leaves_nothing(extension_zip, tmp_path):
    import shutil

    scene = tmp_path / "cornell_box.blend"
    shutil.copy(ROOT / "sample_scenes" / "cornell_box.blend", scene)
    user = tmp_path / "user"
    user.mkdir()
    env = {**__import__("os").environ, "BLENDER_USER_RESOURCES": str(user)}
    done = subprocess.run([sys.executable, "-P", "-c", CHILD, str(extension_zip), str(scene)], capture_output=True,
                          text=True, cwd=tmp_path, env=env, timeout=600)
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert done.returncode == 0 and lines, done.stdout[-3000:] + done.stderr[-3000:]
    found = json.loads(lines[-1][len("RESULT "):])
    assert found["install"] == ["FINISHED"] and found["enabled"] == ["bl_ext.user_default.goral"]
    assert found["bake"] == ["FINISHED"] and found["farm_bake"] == ["FINISHED"]
    # Local workers import the installed extension under the name goral, not the development copy.
    assert found["worker_goral"] == str(user / "extensions" / "user_default" / "goral" / "__init__.py")
    assert set(found["coloured"]) >= {"Floor", "Ceiling", "Tall Block", "Short Block"}
    for module in ("embreex", "dask", "distributed", "cryptography", "numba", "scipy", "threadpoolctl"):
        assert module in found["wheels"], module                       # what Blender installed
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
