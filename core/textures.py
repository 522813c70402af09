"""Albedo textures: bilinear look-ups that repeat, as Blender's Image Texture does by default."""

from __future__ import annotations

import numpy as np

def lookup(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear, repeating look-up of a texture at UV coordinates, in linear Rec.709.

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
    h, w, _ = texture.shape
    x = np.mod(uv[:, 0], 1.0) * w - 0.5
    y = (1.0 - np.mod(uv[:, 1], 1.0)) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    x1, y1 = np.mod(x0 + 1, w), np.mod(y0 + 1, h)
    x0, y0 = np.mod(x0, w), np.mod(y0, h)
    top = texture[y0, x0] * (1 - fx) + texture[y0, x1] * fx
    bottom = texture[y1, x0] * (1 - fx) + texture[y1, x1] * fx
    mixed = top * (1 - fy) + bottom * fy
    return srgb_to_linear(mixed / 255.0) if texture.dtype == np.uint8 else mixed


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """The sRGB transfer function undone: encoded 0..1 to linear."""
    return np.where(values <= 0.04045, values / 12.92, ((values + 0.055) / 1.055) ** 2.4)
