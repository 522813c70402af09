"""`python -m goral demo` bakes the built-in Cornell box and writes its images."""

import subprocess
import sys

import numpy as np
import OpenImageIO as oiio


def test_demo_writes_exr_and_png(tmp_path):
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "goral", "demo", "--out", str(out), "--patch-size", "0.15",
                           "--resolution", "48x40", "--aa", "1"], capture_output=True, text=True, cwd=tmp_path,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    exr = oiio.ImageBuf(str(out / "cornell_box.exr")).get_pixels(oiio.FLOAT)
    png = oiio.ImageBuf(str(out / "cornell_box.png")).get_pixels(oiio.UINT8)
    assert exr.shape == (40, 48, 3) and png.shape == (40, 48, 3)
    # Left wall red, right wall green, as seen from Cornell's camera.
    middle = exr[20]
    assert middle[2, 0] > middle[2, 1] and middle[-3, 1] > middle[-3, 0]
    assert np.isfinite(exr).all() and exr.max() > 1.0        # the light itself is bright
    assert "form factors" in done.stderr


def test_bad_resolution_is_a_usage_error(tmp_path):
    done = subprocess.run([sys.executable, "-m", "goral", "demo", "--out", str(tmp_path / "o"),
                           "--resolution", "big"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith("goral: error: argument --resolution: resolution must look like")
    assert not (tmp_path / "o").exists()


def test_unknown_view_fails_before_anything_is_written(tmp_path):
    done = subprocess.run([sys.executable, "-m", "goral", "demo", "--out", str(tmp_path / "o"),
                           "--view", "Filmish"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("goral: error: unknown view 'Filmish'") and "AgX" in last
    assert not (tmp_path / "o").exists()
