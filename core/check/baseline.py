"""A baseline: the JSON report of a bake (``goral bake --report`` or ``goral check
--update``) and the render it lists, read and checked before any work is done."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from ..errors import GoralError

# The bake settings a report records (addon/headless.py, recorded_settings) and a check
# bakes with again: the BakeOptions fields of these names.
SETTINGS = ("quality", "patch_size", "aa", "method", "rays", "gather_rays", "refine", "element_budget",
            "form_factors", "solver", "seed", "frame", "resolution")
# What `goral bake` does for a flag it is not given (its --help).
BAKE_DEFAULTS = {"quality": "medium", "method": "auto", "form_factors": "analytic", "seed": 0}
CHOICES = {"quality": ("draft", "medium", "high"), "method": ("auto", "dense", "sparse"),
           "form_factors": ("analytic", "hemisphere"),
           "solver": (None, "lu", "jacobi", "gauss_seidel", "progressive")}
WHOLE_NUMBERS = ("aa", "rays", "gather_rays", "refine", "element_budget", "seed", "frame")


def update_hint(path: Path) -> str:
    return f"write a new baseline with 'goral check SCENE.blend --baseline {path} --update'"


@dataclass(frozen=True)
class Baseline:
    """A baseline read from ``path``.

    Attributes
    ----------
    report : the bake's report as written
    objects : (3,) float64 mean radiance per band, by object key
    render : the linear EXR render the report lists (relative to it), or None
    """

    path: Path
    report: dict
    objects: dict[str, np.ndarray]
    render: Path | None

    @property
    def settings(self) -> dict:
        return self.report["settings"]


def read(path: Path) -> Baseline:
    """Read and check a baseline; GoralError names what is wrong with it and the fix."""
    fix = update_hint(path)
    if path.is_dir():
        raise GoralError(f"baseline {path} is a folder: give the report .json in it, or {fix}")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise GoralError(f"baseline {path} does not exist: check the path, or {fix}") from None
    except (OSError, UnicodeError) as error:
        why = getattr(error, "strerror", None) or str(error)
        raise GoralError(f"baseline {path} cannot be read ({why}): make it readable, or {fix}") from None
    try:
        report = json.loads(text)
    except json.JSONDecodeError as error:
        raise GoralError(f"baseline {path} is not JSON (line {error.lineno}: {error.msg}): give the report "
                         f"'goral bake --report' wrote, or {fix}") from None
    if not isinstance(report, dict) or not isinstance(report.get("objects"), dict) or not report["objects"]:
        raise GoralError(f"baseline {path} is not a Goral bake report (it has no objects' radiance): give the "
                         f"report 'goral bake --report' wrote, or {fix}")
    objects = {}
    for name, values in report["objects"].items():
        mean = values.get("mean_radiance") if isinstance(values, dict) else None
        array = np.asarray(mean if isinstance(mean, list) else [], dtype=object)
        if array.shape != (3,) or not all(_finite(x) for x in array):
            raise GoralError(f"baseline {path}: object {name!r} has no mean radiance of 3 finite bands "
                             f"(got {mean!r}): {fix}")
        objects[name] = array.astype(np.float64)
    _check_settings(path, report.get("settings"))
    return Baseline(path, report, objects, _render(path, report))


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check_settings(path: Path, settings) -> None:
    """A hand-edited or foreign baseline is refused here, not with a traceback mid-bake."""
    fix = update_hint(path)
    if not isinstance(settings, dict):
        raise GoralError(f"baseline {path} does not say which settings it was baked with (a report written "
                         f"before 'goral check' existed): {fix}")
    for key, valid in CHOICES.items():
        if key in settings and settings[key] not in valid:
            raise GoralError(f"baseline {path}: settings.{key} is {settings[key]!r}, not one of "
                             f"{', '.join(map(str, valid))}: {fix}")
    for key in WHOLE_NUMBERS:
        value = settings.get(key)
        if value is not None and (not isinstance(value, int) or isinstance(value, bool)):
            raise GoralError(f"baseline {path}: settings.{key} is {value!r}, not a whole number: {fix}")
    size = settings.get("patch_size")
    if size is not None and not (_finite(size) and size > 0):
        raise GoralError(f"baseline {path}: settings.patch_size is {size!r}, not a positive number: {fix}")
    resolution = settings.get("resolution")
    if resolution is not None and not (isinstance(resolution, list) and len(resolution) == 2
                                       and all(isinstance(n, int) and n >= 1 for n in resolution)):
        raise GoralError(f"baseline {path}: settings.resolution is {resolution!r}, not [width, height]: {fix}")


def _render(path: Path, report: dict) -> Path | None:
    """The EXR among the report's renders (listed relative to it); a PNG is a display
    image, 8 bits through a view transform, too coarse to compare radiance with."""
    listed = report.get("renders") or []
    exr = next((name for name in listed if isinstance(name, str) and name.lower().endswith(".exr")), None)
    if exr is None:
        return None
    render = path.parent / exr
    if not render.is_file():
        raise GoralError(f"baseline {path} lists the render {exr}, and {render} does not exist: put it back "
                         f"beside the baseline, or {update_hint(path)}")
    return render


def read_exr(path: Path) -> np.ndarray:
    """A linear RGB render, (h, w, 3) float32, row 0 at the top."""
    buf = oiio.ImageBuf(str(path))
    spec = buf.spec()
    if buf.has_error or spec.nchannels < 3:
        why = buf.geterror() or f"{spec.nchannels} channels, not RGB"
        raise GoralError(f"render {path} cannot be read as an RGB image ({why.strip()}): give the EXR "
                         "Goral wrote, or write a new baseline with --update")
    pixels = buf.get_pixels(oiio.FLOAT)
    return np.ascontiguousarray(pixels.reshape(spec.height, spec.width, spec.nchannels)[..., :3])


def bake_settings(baseline: Baseline | None, given: dict) -> dict:
    """The settings to bake with: the baseline's, then those ``given`` (not None) over them,
    then bake's defaults for what neither says. Keys of SETTINGS."""
    recorded = baseline.settings if baseline is not None else {}
    settings = {key: recorded.get(key) for key in SETTINGS}
    settings.update({key: value for key, value in given.items() if value is not None})
    for key, value in BAKE_DEFAULTS.items():
        if settings[key] is None:
            settings[key] = value
    if settings["resolution"] is not None:
        settings["resolution"] = tuple(settings["resolution"])
    return settings


def repeat_settings(baseline: Baseline, seed: int | None) -> dict:
    """The settings a check bakes with: the baseline's as they ran, a new ``seed`` aside.

    "auto" becomes the method the baseline's bake chose (dense or sparse): the choice
    depends on the memory free, which differs between machines and runs. The render is
    the baseline render's size."""
    settings = bake_settings(baseline, {"seed": seed})
    if settings["method"] == "auto" and baseline.report.get("method") in ("dense", "sparse"):
        settings["method"] = baseline.report["method"]
    if baseline.render is not None:
        opened = oiio.ImageInput.open(str(baseline.render))
        if opened is None:
            raise GoralError(f"render {baseline.render} cannot be read ({oiio.geterror().strip()}): "
                             f"{update_hint(baseline.path)}")
        settings["resolution"] = (opened.spec().width, opened.spec().height)
        opened.close()
    return settings
