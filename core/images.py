"""Writing images: linear EXR for data, and PNG through Blender's OpenColorIO view transforms."""

from __future__ import annotations

import functools
import importlib.util
import math
import os
import re
import uuid
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from .errors import SceneError

HALF_MAX = 65504.0

# Names a config may give linear Rec.709 (the colour space of everything Goral
# computes): the OCIO interop id first, then Blender's and older ACES configs' names.
LINEAR_REC709_NAMES = (
    "lin_rec709_scene",
    "Linear Rec.709",
    "lin_rec709",
    "Utility - Linear - Rec.709",
    "Utility - Linear - sRGB",
    "lin_srgb",
)

# Without any OCIO config only the display encoding itself can be applied.
BUILTIN_VIEWS = ("Standard", "Raw")
BUILTIN_DISPLAY = "sRGB"


def find_config(config: str | os.PathLike | None = None) -> str | None:
    """The OpenColorIO config to use, or None when there is none.

    Looked for in order: the ``config`` argument, the ``OCIO`` environment
    variable, then Blender's own config, located from ``bpy``'s package folder
    without importing it: ``<bpy>/<version>/datafiles/colormanagement/config.ocio``
    for the ``bpy`` module from PyPI (the newest version folder wins), or
    ``<version>/datafiles/...`` above ``<version>/scripts/modules/bpy`` inside
    the Blender application. ``ocio://`` built-in config URIs are accepted as
    they are.
    """
    for source, value in (("config", config), ("the OCIO environment variable", os.environ.get("OCIO"))):
        if value:
            value = os.fspath(value)
            if value.startswith("ocio://") or os.path.isfile(value):
                return value
            raise SceneError(f"OCIO config {value!r} from {source} does not exist; point it at a config.ocio")
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return None
    tail = Path("datafiles", "colormanagement", "config.ocio")
    for root in map(Path, spec.submodule_search_locations):
        bundled = sorted(
            root.glob(f"*/{tail.as_posix()}"),
            key=lambda p: [int(n) for n in re.findall(r"\d+", p.parents[2].name)],
            reverse=True,
        )
        installed = [up / tail for up in root.parents[:3] if (up / tail).is_file()]
        for path in bundled + installed:
            return str(path)
    return None


@functools.lru_cache(maxsize=8)
def _color_config(path: str) -> oiio.ColorConfig:
    cc = oiio.ColorConfig(path)
    error = cc.geterror()
    if error or cc.getNumDisplays() == 0:
        reason = error or "it has no displays"
        raise SceneError(f"OCIO config {path!r} cannot be used ({reason}); pass a valid config.ocio")
    return cc


def available_displays(config: str | os.PathLike | None = None) -> list[str]:
    """Display names of the config (``["sRGB"]`` without one)."""
    path = find_config(config)
    return [BUILTIN_DISPLAY] if path is None else list(_color_config(path).getDisplayNames())


def available_views(config: str | os.PathLike | None = None, display: str = "sRGB") -> list[str]:
    """View names of ``display`` in the config; ``["Standard", "Raw"]`` without one.

    With Blender 5.0's config the sRGB display has Standard, ACES 1.3, ACES 2.0,
    Khronos PBR Neutral, AgX, Filmic, Filmic Log, False Color and Raw.
    """
    path = find_config(config)
    if path is None:
        _check_choice("display", display, [BUILTIN_DISPLAY])
        return list(BUILTIN_VIEWS)
    cc = _color_config(path)
    _check_choice("display", display, list(cc.getDisplayNames()))
    return list(cc.getViewNames(display))


def available_looks(view: str = "Standard", config: str | os.PathLike | None = None) -> list[str]:
    """Looks Blender offers for ``view``, ``"None"`` first.

    Blender's rule: a look named ``"<view> - <name>"`` belongs to that view
    (``"AgX - Punchy"``). A view with such looks offers only those; any other
    view offers the looks without a view prefix (Filmic's ``"Medium Contrast"``).
    """
    path = find_config(config)
    if path is None:
        return ["None"]
    names = list(_color_config(path).getLookNames())
    own = [n for n in names if n.startswith(f"{view} - ")]
    return ["None"] + (own or [n for n in names if " - " not in n])


# Rec.709 / sRGB primaries and D65 white (x, y each of red, green, blue, white): the
# EXR standard's way to say what linear RGB an image holds.
REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)


def write_exr(path: str | os.PathLike, rgb: np.ndarray, *, half: bool = True) -> Path:
    """Write linear scene-referred Rec.709 RGB as a ZIP-compressed OpenEXR file.

    Parameters
    ----------
    path : path ending in ``.exr``
        Parent folders are created. The file is written under a temporary name
        in the same folder and renamed into place, so a failed write leaves no
        file (and an existing file untouched).
    rgb : (h, w, 3) float32
        Row 0 is the top of the image.
    half : bool
        Store 16-bit half floats (the default; about 3 significant digits,
        values up to 65504) or, when False, 32-bit floats.

    Returns
    -------
    Path
        The written file.
    """
    path = _check_suffix(path, (".exr",), "write_exr")
    pixels = _check_rgb(rgb)
    if half and np.nanmax(np.abs(pixels), initial=0.0) > HALF_MAX:
        raise SceneError(
            f"image values reach {np.nanmax(np.abs(pixels)):.6g}, beyond half float's {HALF_MAX:g}; "
            "write with half=False"
        )
    _write_atomically(path, "openexr", pixels, "half" if half else "float",
                      {"compression": "zip", "oiio:ColorSpace": "lin_rec709_scene",
                       "chromaticities": REC709_CHROMATICITIES})
    return path


def write_png(
    path: str | os.PathLike,
    rgb: np.ndarray,
    view: str = "Standard",
    look: str = "None",
    exposure: float = 0.0,
    gamma: float = 1.0,
    display: str = "sRGB",
    config: str | os.PathLike | None = None,
) -> Path:
    """Write linear Rec.709 RGB as an 8-bit PNG seen through a Blender view transform.

    Parameters mirror Blender's Color Management panel; see :func:`to_display`.
    The file is written atomically, as in :func:`write_exr`. Unlike Blender's
    default scene no dither noise is added.

    Returns
    -------
    Path
        The written file.
    """
    path = _check_suffix(path, (".png",), "write_png")
    shown = to_display(rgb, view=view, look=look, exposure=exposure, gamma=gamma, display=display, config=config)
    # Blender's unit_float_to_uchar_clamp: round half up, clamp to [0, 255].
    codes = np.floor(np.clip(shown, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    # The encoding is the display's (sRGB for Blender's default display, whatever the
    # view); the view and look that made it are recorded beside it.
    _write_atomically(path, "png", codes, "uint8",
                      {"oiio:ColorSpace": "sRGB" if display == "sRGB" else display,
                       "ImageDescription": f"Goral render; display {display}, view {view}, look {look}, "
                                           f"exposure {exposure:g}, gamma {gamma:g}"})
    return path


def to_display(
    rgb: np.ndarray,
    view: str = "Standard",
    look: str = "None",
    exposure: float = 0.0,
    gamma: float = 1.0,
    display: str = "sRGB",
    config: str | os.PathLike | None = None,
) -> np.ndarray:
    """Display-referred values of linear Rec.709 RGB, as Blender shows them.

    The pipeline is Blender's: scale by ``2**exposure`` in scene linear, apply
    the look and the view transform for ``display`` with OpenImageIO's
    ``ImageBufAlgo.ociodisplay``, then raise the display values to
    ``1 / gamma``. The OCIO config is found by :func:`find_config` (Blender's
    own ``config.ocio`` when ``bpy`` is installed), and the input is that
    config's linear Rec.709 space (``"Linear Rec.709"`` in Blender's config,
    whose scene_linear role it is).

    Without any config only the sRGB display is available, with the views
    ``"Standard"`` (the piecewise sRGB OETF of IEC 61966-2-1, which is what
    Blender's Standard view does on sRGB) and ``"Raw"`` (values unchanged),
    and no looks.

    Parameters
    ----------
    rgb : (h, w, 3) float32
        Linear scene-referred Rec.709 RGB, row 0 at the top.
    view, look, display : str
        Names as in Blender's Color Management panel; ``look`` also accepts
        the short name Blender shows (``"Punchy"`` for ``"AgX - Punchy"``).
    exposure : float
        Stops.
    gamma : float
        Display gamma, > 0.

    Returns
    -------
    (h, w, 3) float32
        Display values, nominally in [0, 1].
    """
    pixels = _check_rgb(rgb)
    if not math.isfinite(exposure):
        raise SceneError(f"exposure must be a finite number of stops, got {exposure!r}")
    if not (math.isfinite(gamma) and gamma > 0.0):
        raise SceneError(f"gamma must be a positive number, got {gamma!r}")
    path, look = check_display(view, look, display, config)
    scaled = pixels * np.float32(2.0**exposure)
    if path is None:
        shown = _srgb_oetf(scaled) if view == "Standard" else scaled
    else:
        linear = _linear_rec709(path)
        buf = oiio.ImageBuf(oiio.ImageSpec(pixels.shape[1], pixels.shape[0], 3, oiio.FLOAT))
        buf.set_pixels(oiio.ROI(), scaled)
        if look != "None":
            # ociodisplay ignores its `looks` argument (seen with OIIO 3.0.21), so the
            # look goes first, as Blender's LookTransform does, and back to scene linear.
            buf = oiio.ImageBufAlgo.ociolook(buf, look, linear, linear, unpremult=False, colorconfig=path)
            _check_buf(buf, f"OCIO look {look!r}")
        buf = oiio.ImageBufAlgo.ociodisplay(buf, display, view, linear, "", unpremult=False, colorconfig=path)
        _check_buf(buf, f"OCIO view {view!r} on display {display!r}")
        shown = buf.get_pixels(oiio.FLOAT).reshape(pixels.shape)
    if gamma != 1.0:
        # OCIO's ExponentTransform, which Blender uses here, clamps negatives to 0.
        shown = np.maximum(shown, 0.0) ** np.float32(1.0 / gamma)
    return shown.astype(np.float32, copy=False)


def check_display(
    view: str = "Standard",
    look: str = "None",
    display: str = "sRGB",
    config: str | os.PathLike | None = None,
) -> tuple[str | None, str]:
    """Check view, look and display names before any work is done.

    Returns the config path (None for the built-in fallback) and the look's full
    name; raises SceneError listing the valid names.
    """
    path = find_config(config)
    views = available_views(path, display)
    _check_choice("view", view, views, f"display {display!r}")
    looks = available_looks(view, path)
    if look not in looks and f"{view} - {look}" in looks:
        look = f"{view} - {look}"
    _check_choice("look", look, looks, f"view {view!r}")
    return path, look


def _check_buf(buf: oiio.ImageBuf, what: str) -> None:
    if buf.has_error:
        raise SceneError(f"{what} failed: {buf.geterror()}; check the OCIO config")


def _srgb_oetf(linear: np.ndarray) -> np.ndarray:
    x = np.maximum(linear, 0.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055).astype(np.float32)


def _linear_rec709(path: str) -> str:
    cc = _color_config(path)
    for name in LINEAR_REC709_NAMES:
        if cc.getColorSpaceIndex(name) >= 0:
            return cc.resolve(name)
    raise SceneError(
        f"OCIO config {path!r} has no linear Rec.709 colour space "
        f"(looked for {', '.join(LINEAR_REC709_NAMES)}); use Blender's config.ocio"
    )


def _check_choice(kind: str, value: str, valid: list[str], where: str = "") -> None:
    if value not in valid:
        place = f" for {where}" if where else ""
        raise SceneError(f"unknown {kind} {value!r}{place}; valid: {', '.join(valid)}")


def _check_rgb(rgb: np.ndarray) -> np.ndarray:
    array = np.asarray(rgb)
    if array.ndim != 3 or array.shape[2] != 3 or array.shape[0] == 0 or array.shape[1] == 0:
        raise SceneError(f"image must be (h, w, 3) RGB, got {array.shape}")
    return np.ascontiguousarray(array, dtype=np.float32)


def _check_suffix(path: str | os.PathLike, suffixes: tuple[str, ...], caller: str) -> Path:
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise SceneError(f"{caller} path {str(path)!r} must end in {' or '.join(suffixes)}")
    return path


def _write_atomically(
    path: Path, format_name: str, pixels: np.ndarray, pixel_type: str, attributes: dict[str, str]
) -> None:
    fix = "choose a writable output folder"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise SceneError(f"cannot create folder {str(path.parent)!r} ({e.strerror}); {fix}") from e
    # A hidden sibling name: os.replace is only atomic within one file system,
    # and the temporary file must never be mistaken for a finished image.
    temporary = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp{path.suffix}")
    height, width = pixels.shape[:2]
    spec = oiio.ImageSpec(width, height, 3, pixel_type)
    for key, value in attributes.items():
        if isinstance(value, tuple):
            spec.attribute(key, oiio.TypeDesc(f"float[{len(value)}]"), value)
        else:
            spec.attribute(key, value)
    try:
        out = oiio.ImageOutput.create(format_name)
        if out is None:
            raise SceneError(f"OpenImageIO cannot write {format_name} ({oiio.geterror()}); reinstall OpenImageIO")
        written = out.open(str(temporary), spec) and out.write_image(pixels)
        closed = out.close()
        if not (written and closed):
            raise SceneError(f"cannot write {str(path)!r} ({out.geterror()}); {fix}")
        os.replace(temporary, path)
    except OSError as e:
        raise SceneError(f"cannot write {str(path)!r} ({e.strerror}); {fix}") from e
    finally:
        # Whatever failed, drop the partial file; after os.replace it is already gone.
        temporary.unlink(missing_ok=True)
