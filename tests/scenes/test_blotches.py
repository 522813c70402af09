"""Goral's medium render of a Lambert box lit by an Emission-only lamp just under its
ceiling, against Cycles: the light's shape without blotches.

The smoothness measure is bench/cycles_compare.py's block error (relative L1 of 8×8-pixel
block means over the pixels that see lit geometry, the lamp and its 3×3 neighbourhood
left out), taken after each object's pixels are scaled to Cycles' mean: what is left is
the shape of the light, not each object's level (bench/blotches.py reports both). The
Cycles reference is small (64×64, 1024 samples: its own blocks are within about 0.5 %).
"""

from __future__ import annotations

import sys
from pathlib import Path

import bpy
import numpy as np
import OpenImageIO as oiio
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: find the helpers
import blends  # noqa: E402
import cycles_reference as cr  # noqa: E402
import lamp_boxes  # noqa: E402

SIZE, SAMPLES, BLOCK = 64, 1024, 8


def read_exr(path) -> np.ndarray:
    buf = oiio.ImageBuf(str(path))
    return np.asarray(buf.get_pixels(oiio.FLOAT), np.float64)[..., :3]


def evened_block_error(image: np.ndarray, reference: dict) -> float:
    """The block error of ``image`` against Cycles' passes once each object's interior
    mean is scaled to Cycles' (see the module docstring)."""
    index, radiance = reference["object_index"], np.asarray(reference["radiance"], np.float64)
    lamp = next(k for k, name in reference["names"].items() if name == "Lamp")
    lit = (index > 0) & (radiance.sum(axis=2) > 0) & cr.interior_mask(index != lamp, True, erode=1)
    image = image.copy()
    for number in reference["names"]:
        inside = cr.interior_mask(index, number)
        if number != lamp and inside.any():
            image[index == number] *= radiance[inside].sum() / image[inside].sum()
    full = cr.block_means(lit.astype(float), BLOCK) == 1.0
    ours, theirs = cr.block_means(image, BLOCK)[full], cr.block_means(radiance, BLOCK)[full]
    return float(np.abs(ours - theirs).sum() / theirs.sum())


# The 1.5 % on 8×8 blocks and the reference's own ~0.5 %, in quadrature.
LIMIT = 0.016


# Measured at medium (3 × 3 samples a pixel): 3 m, 0.3 m and 30 m boxes 0.72, 1.02 and
# 0.69 %; with the emitters' direct light interpolated from the nodes rather than lit per
# sample, 0.76, 1.34 and 0.89 % (at 2 × 2 samples the 0.3 m box was 1.69 %). The 30 m
# box's lamp is 1/100 as bright for the same power: Cycles samples it as a light only since
# cycles_reference sets its emission sampling (under Auto, 1.3 % off on blocks by itself).
@pytest.mark.parametrize("scale, gap", [(3.0, 0.01), (0.3, 0.01), (30.0, 0.01)])
def test_a_lamp_just_under_the_ceiling_leaves_no_blotches_on_the_walls(tmp_path, scale, gap):
    # The ceiling round the lamp is lit nearly as brightly as the lamp and passes that on;
    # found by the gather's rays alone it left blotches a few patches wide on every wall
    # (1.74 %; 1.44 % with the brightest patches integrated exactly, core/bright.py).
    lamp_boxes.lamp_box(scale, gap, SIZE)
    source = blends.save(tmp_path / "box.blend")
    reference = cr.render_passes(cr.configure_reference(bpy.context.scene, samples=SAMPLES, seed=1))
    exr = tmp_path / "goral.exr"
    done = blends.bake(source, "--render", exr, "--resolution", f"{SIZE}x{SIZE}", "--no-cache",
                       "-o", tmp_path / "baked.blend", "--quiet")
    assert done.returncode == 0, done.stderr
    error = evened_block_error(read_exr(exr), reference)
    print(f"\n{scale:g} m box, lamp {1000 * gap:g} mm under the ceiling: blocks, means evened, {100 * error:.2f} %")
    assert error < LIMIT
