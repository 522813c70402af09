"""EXR and PNG writing: round trips, Blender's view transforms, atomic failure."""

from __future__ import annotations

import importlib.util
import os

import numpy as np
import OpenImageIO as oiio
import pytest

from goral.core import images
from goral.core.errors import SceneError


@pytest.fixture
def blender_config(monkeypatch) -> str:
    monkeypatch.delenv("OCIO", raising=False)
    path = images.find_config()
    if path is None:
        pytest.skip("Blender's config.ocio is not installed (no bpy module)")
    return path


def read(path) -> np.ndarray:
    buf = oiio.ImageBuf(str(path))
    assert not buf.has_error, buf.geterror()
    return buf.get_pixels(oiio.UINT8 if str(path).endswith(".png") else oiio.FLOAT)


def srgb_code(linear: float) -> int:
    # IEC 61966-2-1 OETF, then 8-bit quantisation.
    v = 12.92 * linear if linear <= 0.0031308 else 1.055 * linear ** (1 / 2.4) - 0.055
    return round(min(max(v, 0.0), 1.0) * 255)


RAMP = np.array([0.0, 0.18, 1.0, 2.0], dtype=np.float32)


def grey(values: np.ndarray) -> np.ndarray:
    return np.repeat(values[None, :, None], 3, axis=2)


def test_exr_round_trip_half_and_float(tmp_path):
    rng = np.random.default_rng(3)
    rgb = rng.uniform(0.0, 100.0, size=(5, 7, 3)).astype(np.float32)
    rgb[0] = 0.5  # a distinct top row: row 0 must come back as row 0
    out = images.write_exr(tmp_path / "sub" / "dir" / "a.exr", rgb)
    assert out.is_file()
    back = read(out)
    assert back.shape == (5, 7, 3)
    # half keeps an 11-bit significand: relative error at most 2**-11.
    np.testing.assert_allclose(back, rgb, rtol=2.0**-11)
    np.testing.assert_array_equal(back[0], 0.5)
    spec = oiio.ImageInput.open(str(out)).spec()
    assert spec.format == oiio.TypeDesc("half")
    assert spec.get_string_attribute("compression") == "zip"
    full = read(images.write_exr(tmp_path / "b.exr", rgb, half=False))
    np.testing.assert_array_equal(full, rgb)


def test_exr_rejects_values_half_cannot_hold(tmp_path):
    with pytest.raises(SceneError, match="half=False"):
        images.write_exr(tmp_path / "a.exr", np.full((1, 1, 3), 1e5, np.float32))
    assert list(tmp_path.iterdir()) == []


def test_bad_arguments(tmp_path):
    with pytest.raises(SceneError, match=r"\(h, w, 3\)"):
        images.write_exr(tmp_path / "a.exr", np.zeros((4, 4)))
    with pytest.raises(SceneError, match=".exr"):
        images.write_exr(tmp_path / "a.png", np.zeros((4, 4, 3)))
    with pytest.raises(SceneError, match="gamma"):
        images.write_png(tmp_path / "a.png", np.zeros((4, 4, 3)), gamma=0.0)
    with pytest.raises(SceneError, match="does not exist"):
        images.find_config(tmp_path / "missing.ocio")


def test_png_standard_is_the_srgb_oetf(tmp_path, blender_config):
    codes = read(images.write_png(tmp_path / "a.png", grey(RAMP), config=blender_config))
    assert codes.shape == (1, 4, 3)
    # 0 -> 0, 0.18 -> 1.055 * 0.18**(1/2.4) - 0.055 = 0.4614 -> 118, 1 -> 255, 2 clips to 255.
    expected = [0, 118, 255, 255]
    assert [srgb_code(v) for v in RAMP] == expected
    assert np.abs(codes[0, :, :].astype(int) - np.array(expected)[:, None]).max() <= 1


def test_png_exposure_and_gamma(tmp_path, blender_config):
    # One stop up doubles scene linear before the view: 0.09 shows as 0.18 does.
    doubled = read(images.write_png(tmp_path / "e.png", grey(RAMP / 2), exposure=1.0, config=blender_config))
    plain = read(images.write_png(tmp_path / "p.png", grey(RAMP), config=blender_config))
    np.testing.assert_array_equal(doubled, plain)
    # Gamma 2 takes the square root of display values: sqrt(0.4614) = 0.6792 -> 173.
    gamma = read(images.write_png(tmp_path / "g.png", grey(RAMP), gamma=2.0, config=blender_config))
    assert abs(int(gamma[0, 1, 0]) - round((1.055 * 0.18 ** (1 / 2.4) - 0.055) ** 0.5 * 255)) <= 1


def test_png_agx_differs_and_is_valid(tmp_path, blender_config):
    ramp = np.array([0.0, 0.01, 0.18, 1.0, 2.0, 16.0], np.float32)
    standard = read(images.write_png(tmp_path / "s.png", grey(ramp), config=blender_config))
    agx = read(images.write_png(tmp_path / "a.png", grey(ramp), view="AgX", config=blender_config))
    assert agx.dtype == np.uint8 and agx.shape == standard.shape
    assert not np.array_equal(agx, standard)
    g = agx[0, :, 0].astype(int)
    assert g[0] == 0 and np.all(np.diff(g) > 0)  # AgX rolls highlights off instead of clipping
    assert g[-2] < 255
    punchy = read(images.write_png(tmp_path / "p.png", grey(ramp), view="AgX", look="AgX - Punchy", config=blender_config))
    short = read(images.write_png(tmp_path / "q.png", grey(ramp), view="AgX", look="Punchy", config=blender_config))
    assert not np.array_equal(punchy, agx)
    np.testing.assert_array_equal(punchy, short)


def test_unknown_view_or_look_lists_the_valid_ones(tmp_path, blender_config):
    with pytest.raises(SceneError, match="valid: .*Standard.*AgX"):
        images.write_png(tmp_path / "a.png", grey(RAMP), view="Filmish", config=blender_config)
    with pytest.raises(SceneError, match="AgX - Punchy"):
        images.write_png(tmp_path / "a.png", grey(RAMP), view="AgX", look="Medium Contrast", config=blender_config)
    with pytest.raises(SceneError, match="valid: .*sRGB"):
        images.write_png(tmp_path / "a.png", grey(RAMP), display="CRT", config=blender_config)
    assert list(tmp_path.iterdir()) == []


def test_blender_config_discovery(monkeypatch, blender_config):
    views = images.available_views(blender_config)
    assert {"Standard", "AgX", "Filmic", "Raw"} <= set(views)
    assert blender_config.endswith(os.path.join("datafiles", "colormanagement", "config.ocio"))
    monkeypatch.setenv("OCIO", blender_config)
    assert images.find_config() == blender_config


def test_without_any_config_standard_is_the_builtin_oetf(tmp_path, monkeypatch):
    monkeypatch.delenv("OCIO", raising=False)
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "bpy" else find_spec(name, *a))
    assert images.find_config() is None
    assert images.available_views() == ["Standard", "Raw"]
    codes = read(images.write_png(tmp_path / "a.png", grey(RAMP)))
    np.testing.assert_array_equal(codes[0, :, 0], [srgb_code(v) for v in RAMP])
    with pytest.raises(SceneError, match="valid: Standard, Raw"):
        images.write_png(tmp_path / "b.png", grey(RAMP), view="AgX")


def test_write_into_a_file_instead_of_a_folder_leaves_nothing(tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("")
    with pytest.raises(SceneError, match="writable"):
        images.write_exr(blocker / "a.exr", grey(RAMP))
    with pytest.raises(SceneError, match="writable"):
        images.write_png(blocker / "sub" / "a.png", grey(RAMP))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["not_a_dir"]


@pytest.fixture
def read_only_folder(tmp_path):
    """A folder no one may add files to. As root (as tests run here and in CI) chmod
    stops nobody, so the folder is made immutable (chattr +i), which stops root too."""
    import subprocess

    folder = tmp_path / "ro"
    folder.mkdir()
    if os.geteuid() == 0:
        subprocess.run(["chattr", "+i", str(folder)], check=True, timeout=30)
        yield folder
        subprocess.run(["chattr", "-i", str(folder)], check=True, timeout=30)
    else:
        folder.chmod(0o500)
        yield folder
        folder.chmod(0o700)


def test_write_into_a_read_only_folder_leaves_nothing(read_only_folder):
    for write, name in ((images.write_exr, "a.exr"), (images.write_png, "a.png")):
        with pytest.raises(SceneError, match="writable"):
            write(read_only_folder / name, grey(RAMP))
    assert list(read_only_folder.iterdir()) == []


@pytest.mark.parametrize("suffix", [".exr", ".png"])
def test_failure_after_writing_leaves_no_partial_file(tmp_path, monkeypatch, suffix):
    target = tmp_path / f"a{suffix}"
    target.write_bytes(b"old")

    def fail(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    write = images.write_exr if suffix == ".exr" else images.write_png
    with pytest.raises(SceneError, match="No space left"):
        write(target, grey(RAMP))
    assert [p.name for p in tmp_path.iterdir()] == [target.name]
    assert target.read_bytes() == b"old"


def test_written_images_say_which_colours_they_hold(tmp_path):
    exr = images.write_exr(tmp_path / "linear.exr", np.full((2, 2, 3), 0.5, np.float32))
    png = images.write_png(tmp_path / "shown.png", np.full((2, 2, 3), 0.5, np.float32), view="Standard")
    spec = oiio.ImageInput.open(str(exr)).spec()
    # the OCIO interop id of linear Rec.709; OpenImageIO 3.0 reads it back by its older name
    assert spec.getattribute("oiio:ColorSpace") in {"lin_rec709_scene", "lin_rec709"}
    assert np.allclose(spec.getattribute("chromaticities"), images.REC709_CHROMATICITIES, atol=1e-6)
    spec = oiio.ImageInput.open(str(png)).spec()
    # sRGB, by the name of the OpenImageIO at hand (3.2 reports the interop id)
    assert spec.getattribute("oiio:ColorSpace") in {"sRGB", "srgb_rec709_scene", "srgb_rec709_display"}
    assert "view Standard" in spec.getattribute("ImageDescription")
