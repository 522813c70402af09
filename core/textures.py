"""Albedo textures: look-ups as Blender's Image Texture node makes them (Linear or Closest
interpolation; Repeat, Extend, Clip or Mirror extension)."""

from __future__ import annotations

import numpy as np

# Image Texture settings Goral reads; Cubic and Smart are looked up as Linear (their
# difference is sub-texel, far below a patch or, mostly, a pixel).
INTERPOLATIONS = ("Linear", "Closest", "Cubic", "Smart")
EXTENSIONS = ("REPEAT", "EXTEND", "CLIP", "MIRROR")


def sampling_of(sampling: tuple, index: int) -> tuple:
    """(interpolation, extension) of texture ``index`` in a scene's ``texture_sampling``,
    Blender's defaults for textures it does not list."""
    return sampling[index] if index < len(sampling) else ("Linear", "REPEAT")


def lookup(texture: np.ndarray, uv: np.ndarray, sampling: tuple = ("Linear", "REPEAT")) -> np.ndarray:
    """Look-up of a texture at UV coordinates, in linear Rec.709, as the Image Texture node
    with ``sampling`` = (interpolation, extension) makes it.

    Parameters
    ----------
    texture : (h, w, 3), row 0 at the top (v = 1 is the top row, as in Blender):
        float32 linear, or uint8 sRGB-encoded. Cycles interpolates an 8-bit sRGB image
        in its encoding and decodes after (measured: a sharp checker's mean comes out
        6 % darker than its texels' linear mean), so a byte texture is decoded here last.
    uv : (k, 2) float64

    Returns
    -------
    (k, 3) float64
    """
    interpolation, extension = sampling
    h, w, _ = texture.shape
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    if interpolation == "Closest":
        mixed = texture[_texel(np.floor(y + 0.5), h, extension), _texel(np.floor(x + 0.5), w, extension)]
        mixed = mixed.astype(np.float64)
    else:
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        x0, x1 = _texel(x0, w, extension), _texel(x0 + 1, w, extension)
        y0, y1 = _texel(y0, h, extension), _texel(y0 + 1, h, extension)
        top = texture[y0, x0] * (1 - fx) + texture[y0, x1] * fx
        bottom = texture[y1, x0] * (1 - fx) + texture[y1, x1] * fx
        mixed = top * (1 - fy) + bottom * fy
    if extension == "CLIP":          # outside the image: transparent black, as Cycles gives
        outside = (uv[:, 0] < 0) | (uv[:, 0] > 1) | (uv[:, 1] < 0) | (uv[:, 1] > 1)
        mixed = np.where(outside[:, None], 0.0, mixed)
    return srgb_to_linear(mixed / 255.0) if texture.dtype == np.uint8 else mixed


def _texel(index: np.ndarray, size: int, extension: str) -> np.ndarray:
    """Texel indices for (possibly outside) integer positions along one axis."""
    index = index.astype(np.int64)
    if extension == "MIRROR":
        period = np.mod(index, 2 * size)
        return np.where(period < size, period, 2 * size - 1 - period)
    if extension in ("EXTEND", "CLIP"):
        return np.clip(index, 0, size - 1)
    return np.mod(index, size)


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """The sRGB transfer function undone: encoded 0..1 to linear."""
    return np.where(values <= 0.04045, values / 12.92, ((values + 0.055) / 1.055) ** 2.4)
