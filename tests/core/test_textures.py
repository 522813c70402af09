"""Texture look-ups as Blender's Image Texture node makes them."""

import numpy as np
import pytest

from goral.core import textures

# A 2 × 2 float texture, row 0 at the top: values tell the texels apart.
TEXELS = np.array([[[0.1] * 3, [0.2] * 3], [[0.3] * 3, [0.4] * 3]], np.float32)


@pytest.mark.parametrize("uv, expected", [((0.25, 0.75), 0.1), ((0.75, 0.75), 0.2), ((0.25, 0.25), 0.3),
                                          ((0.74, 0.26), 0.4)])
def test_closest_reads_the_texel_under_the_point(uv, expected):
    found = textures.lookup(TEXELS, np.array([uv]), ("Closest", "REPEAT"))
    assert found[0] == pytest.approx([expected] * 3)


def test_linear_blends_the_four_texels_around_the_point():
    centre = textures.lookup(TEXELS, np.array([[0.5, 0.5]]), ("Linear", "EXTEND"))
    assert centre[0] == pytest.approx([0.25] * 3)


def test_extensions_outside_the_image():
    outside = np.array([[1.25, 0.75]])                      # a quarter past the right edge
    assert textures.lookup(TEXELS, outside, ("Closest", "REPEAT"))[0] == pytest.approx([0.1] * 3)
    assert textures.lookup(TEXELS, outside, ("Closest", "EXTEND"))[0] == pytest.approx([0.2] * 3)
    assert textures.lookup(TEXELS, outside, ("Closest", "MIRROR"))[0] == pytest.approx([0.2] * 3)
    assert textures.lookup(TEXELS, outside, ("Linear", "CLIP"))[0] == pytest.approx([0.0] * 3)
    assert textures.lookup(TEXELS, np.array([[1.75, 0.75]]), ("Closest", "MIRROR"))[0] == pytest.approx([0.1] * 3)
