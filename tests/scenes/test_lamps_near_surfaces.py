"""Lamps close to a surface, as artists hang them, against Cycles: the light that leaves the gap."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: find the helpers
import blends  # noqa: E402
import cycles_reference as cr  # noqa: E402
from test_against_cycles import bake_and_render  # noqa: E402

CEILING = 0.5488        # the Cornell box's ceiling height, metres


def emission_only(name, radiance):
    """An Emission shader and nothing else: black, and two-sided, as Cycles' emission is."""
    material = bpy.data.materials.new(name)
    tree = material.node_tree
    tree.nodes.remove(tree.nodes["Principled BSDF"])
    node = tree.nodes.new("ShaderNodeEmission")
    node.inputs["Color"].default_value = (*(np.asarray(radiance) / max(radiance)), 1.0)
    node.inputs["Strength"].default_value = max(radiance)
    tree.links.new(node.outputs["Emission"], tree.nodes["Material Output"].inputs["Surface"])
    return material


def cornell_with_emission_lamp(tmp_path, gap) -> Path:
    """The sample Cornell box (Lambert walls) with its lamp an Emission-only quad ``gap``
    metres under the ceiling."""
    source = tmp_path / "cornell_box.blend"
    shutil.copy(blends.SAMPLES / "cornell_box.blend", source)
    bpy.ops.wm.open_mainfile(filepath=str(source), load_ui=False)
    lamp = bpy.data.objects["Ceiling Light"]
    lamp.data.materials[0] = emission_only("Emission Lamp", (17.0, 12.0, 4.0))
    for vertex in lamp.data.vertices:
        vertex.co.z = CEILING - gap
    lamp.data.update()
    return blends.save(tmp_path / f"cornell_gap_{gap * 1000:g}mm.blend")


# Measured with bpy 5.0.1 at medium (4 cm patches), 128×128, Cycles 1024 spp, over the
# pixels of lit surfaces away from the lamp (bench/near_bias.py cornell): at 0.1 / 0.8 / 3 /
# 10 mm the image mean was −0.8 / +9.6 / +5.5 / +1.3 % while patches were cut along an
# outline only within 1 % of a patch (0.4 mm here), and −0.8 / −1.2 / −0.3 / −0.4 % cut
# within half a patch where either face emits (core/contacts.py, EMITTER_GAP_SHARE). The
# ceiling patch across the lamp's outline had sent the light of the lamp's back into the
# room. Here at 64×64, 512 spp: 0.8 mm +8.0 % before, −1.1 % after; 5 mm +2.9 %, +0.1 %.

@pytest.mark.parametrize("gap", [0.0008, 0.005])
def test_an_emission_lamp_just_under_the_ceiling_lights_the_room_as_in_cycles(tmp_path, gap):
    source = cornell_with_emission_lamp(tmp_path, gap)
    _, goral, _ = bake_and_render(tmp_path, source, (64, 64), ["--quality", "medium"], tmp_path / "cache")
    bpy.ops.wm.open_mainfile(filepath=str(source), load_ui=False)
    scene = cr.configure_reference(bpy.context.scene, samples=512, resolution=64)
    passes = cr.render_passes(scene)
    lamp = {name: index for index, name in passes["names"].items()}["Ceiling Light"]
    lit = (passes["object_index"] > 0) & cr.interior_mask(passes["object_index"] != lamp, True, erode=1)
    ours, theirs = goral[lit].mean(axis=0), passes["radiance"][lit].mean(axis=0)
    per_object = {name: float(cr.per_object_mean(goral, passes["object_index"], {k: name})[name][0]
                              / cr.per_object_mean(passes["radiance"], passes["object_index"], {k: name})[name][0] - 1)
                  for k, name in passes["names"].items() if k != lamp}
    summary = f"gap {gap * 1000:g} mm: image {np.round(100 * (ours / theirs - 1), 2)} %, objects (red band) " + \
        ", ".join(f"{name} {100 * value:+.1f} %" for name, value in per_object.items())
    print(summary)
    np.testing.assert_allclose(ours, theirs, rtol=0.02, err_msg=summary)
