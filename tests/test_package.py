"""The package skeleton: import boundaries, the command line, versions and the manifest."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

import goral
from goral import cli
from goral.core.errors import GoralError

ROOT = Path(goral.__file__).resolve().parent


def run_python(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def test_import_goral_does_not_import_bpy(tmp_path):
    result = run_python(
        "-c",
        "import goral, goral.core, goral.farm, goral.core.errors, goral.cli, sys; "
        "assert 'bpy' not in sys.modules, 'bpy was imported'",
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr


def test_version_command_runs_from_another_directory(tmp_path):
    result = run_python("-m", "goral", "version", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == f"goral {goral.__version__}"
    names = {line.split()[0] for line in lines}
    assert {"numpy", "embreex", "OpenImageIO"} <= names
    assert "not installed" not in result.stdout


def test_usage_errors_exit_2(capsys):
    assert cli.main(["no-such-command"]) == 2
    assert cli.main([]) == 2
    assert "usage: goral" in capsys.readouterr().err


def test_goral_error_is_reported_and_exits_2(monkeypatch, capsys):
    def fail(args):
        raise GoralError("the scene has no faces; add a mesh")

    failing = cli.Command(name="fail", help="always fails", add_arguments=lambda p: None, run=fail)
    monkeypatch.setattr(cli, "COMMANDS", (*cli.COMMANDS, failing))
    assert cli.main(["fail"]) == 2
    assert capsys.readouterr().err == "goral: error: the scene has no faces; add a mesh\n"


def test_versions_agree():
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text(encoding="utf-8"))
    assert manifest["version"] == goral.__version__ == metadata.version("goral")


def _blender_ext_tool() -> Path:
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        pytest.fail("bpy is not installed; it is pinned in requirements.lock")
    bpy_dir = Path(next(iter(spec.submodule_search_locations)))
    tools = sorted(bpy_dir.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    assert tools, f"no blender_ext.py under {bpy_dir}"
    return tools[-1]


def test_manifest_passes_blenders_validator(tmp_path):
    result = run_python(str(_blender_ext_tool()), "validate", str(ROOT), cwd=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr


def test_extension_builds_installs_enables_and_disables_in_blender(tmp_path):
    # As a user would: build the zip with Blender's tool, install it into a
    # throwaway user repository, and let Blender enable (register) and disable it.
    tool = str(_blender_ext_tool())
    dist = tmp_path / "dist"
    dist.mkdir()
    built = run_python(tool, "build", "--source-dir", str(ROOT), "--output-dir", str(dist), cwd=tmp_path)
    assert built.returncode == 0, built.stdout + built.stderr
    (archive,) = dist.glob("goral-*.zip")
    script = (
        "import sys, bpy, addon_utils\n"
        "key = 'bl_ext.user_default.goral'\n"
        f"result = bpy.ops.extensions.package_install_files(filepath={str(archive)!r},"
        " repo='user_default', enable_on_install=True)\n"
        "assert result == {'FINISHED'}, result\n"
        "assert key in bpy.context.preferences.addons, list(bpy.context.preferences.addons.keys())\n"
        # The add-on runs from the installed files, under the name goral its farm jobs use.
        "assert sys.modules['goral.addon'].__file__.startswith(sys.argv[-1]), sys.modules['goral.addon'].__file__\n"
        "addon_utils.disable(key, default_set=True)\n"
        "assert key not in bpy.context.preferences.addons\n"
    )
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender_user")}
    result = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "blender_user")], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stdout + result.stderr
