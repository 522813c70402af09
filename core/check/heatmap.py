"""The diff image of a check: the baseline render, the new render and a heat map of their
relative difference, side by side in one PNG (baseline | new | heat map)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from ..errors import GoralError

# The renders are linear radiance; a plain clamp and a 2.2 gamma make them viewable. Not
# the scene's view transform: both panels must show the same values the same way, and
# the PNG is for spotting where a change is, not for judging the look.
DISPLAY_GAMMA = 2.2
# Colour ramp of the heat map, from no change (black) to the top of its scale (pale
# yellow), through blue, magenta and orange: the hue alone tells how big a change is.
RAMP = np.array([(0.0, 0.0, 0.0), (0.15, 0.05, 0.55), (0.75, 0.1, 0.45), (1.0, 0.55, 0.0),
                 (1.0, 1.0, 0.7)], np.float32)


def shown(linear: np.ndarray) -> np.ndarray:
    """Display values of linear RGB, (h, w, 3) in [0, 1]."""
    return np.clip(np.nan_to_num(linear, nan=0.0), 0.0, 1.0) ** np.float32(1 / DISPLAY_GAMMA)


def heat(change: np.ndarray, top: float) -> np.ndarray:
    """(h, w) relative change to (h, w, 3) colours of the ramp; ``top`` and above are its end."""
    where = np.clip(np.nan_to_num(change, nan=top, posinf=top) / top, 0.0, 1.0) * (len(RAMP) - 1)
    stops = np.arange(len(RAMP))
    return np.stack([np.interp(where, stops, RAMP[:, band]) for band in range(3)], axis=-1)


def write(path: Path, before: np.ndarray, after: np.ndarray, change: np.ndarray, top: float) -> None:
    """Write the three panels, each the render's size, as an 8-bit sRGB PNG.

    before, after : (h, w, 3) linear RGB; change : (h, w) relative difference;
    top : the change shown at the ramp's end."""
    panels = np.concatenate([shown(before), shown(after), heat(change, top)], axis=1)
    codes = np.floor(np.clip(panels, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    spec = oiio.ImageSpec(codes.shape[1], codes.shape[0], 3, "uint8")
    spec.attribute("oiio:ColorSpace", "sRGB")
    spec.attribute("ImageDescription", f"goral check: baseline | new | relative change, black 0 to pale "
                                       f"yellow {100 * top:g} % and more")
    out = oiio.ImageOutput.create("png")
    if out is None:
        raise GoralError(f"OpenImageIO cannot write PNG ({oiio.geterror()}): reinstall OpenImageIO")
    written = out.open(str(path), spec) and out.write_image(codes)
    if not (out.close() and written):
        raise GoralError(f"cannot write the diff image {path} ({out.geterror()}): choose a folder you can write to")
