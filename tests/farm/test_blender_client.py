"""A bake submitted from inside Blender, where Goral is the extension bl_ext.user_default.goral,
to a scheduler and workers started separately (as on a farm)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

from goral.farm.local import LocalFarm

ROOT = Path(__file__).resolve().parents[2]


def blender_ext_tool() -> str:
    bpy_dir = Path(next(iter(importlib.util.find_spec("bpy").submodule_search_locations)))
    return str(sorted(bpy_dir.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))[-1])


def test_a_blender_session_with_the_extension_bakes_on_a_separate_farm(tmp_path):
    dist = tmp_path / "dist"
    dist.mkdir()
    built = subprocess.run([sys.executable, blender_ext_tool(), "build", "--source-dir", str(ROOT),
                            "--output-dir", str(dist)], capture_output=True, text=True, timeout=120)
    assert built.returncode == 0, built.stdout + built.stderr
    (archive,) = dist.glob("goral-*.zip")
    with LocalFarm(workers=2) as farm:
        script = f"""
import sys
# Forget this checkout's editable install: in Blender, Goral exists only as the extension.
sys.meta_path = [f for f in sys.meta_path if 'editable' not in getattr(f, '__module__', '')]
import bpy
result = bpy.ops.extensions.package_install_files(filepath={str(archive)!r}, repo='user_default',
                                                   enable_on_install=True)
assert result == {{'FINISHED'}}, result
import goral
assert 'user_default' in goral.__file__, goral.__file__        # the installed extension's files
from goral.core.bake import bake, BakeSettings
from goral.core.samples import cornell_box
from goral.farm.session import farm_runner
with farm_runner(scheduler={farm.address!r}, tls_dir={str(farm.tls_dir)!r}, timeout=60) as run:
    result = bake(cornell_box(), BakeSettings(patch_size=0.1), run=run)
    workers = run.client.run(lambda: __import__('goral').__file__)
assert result.corner_radiance.max() > 0
assert all('user_default' not in path for path in workers.values()), workers  # the farm's own Goral
print('baked', len(result.patches), 'patches on', len(workers), 'workers')
"""
        env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender_user")}
        done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True,
                              text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "on 2 workers" in done.stdout
