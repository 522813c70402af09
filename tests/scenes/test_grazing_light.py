"""Light arriving at grazing angles on Blender's default Principled BSDF: what its diffuse part shows, against Cycles."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: find the helpers
import blends  # noqa: E402
import cycles_reference as cr  # noqa: E402

from goral.core import layers  # noqa: E402

STRENGTH, BASE = 3.0, 0.8


# Cycles weights the diffuse base by what the specular layer does not reflect towards the
# viewer, 1 − E(μ_o), whatever way the light came: measured with bpy 5.0.1 (a sun at 0–85°
# from the normal, seen from above), core.layers' model is within 0.04 % at every angle,
# where a model that also took E(μ_in) from the light before the diffuse saw it would be
# −3.7 % at 0° and −17.7 % at 85°. So walls lit at grazing angles by a lamp under the
# ceiling lose nothing to the Fresnel of the light's arrival (issue 18's suspect for the
# default-material room's +5 %); this holds the model to it.

@pytest.mark.parametrize("degrees", [45, 80])
def test_the_diffuse_part_of_a_grazing_sun_on_the_default_principled_is_as_cycles_shows(degrees):
    scene = blends.empty_scene()
    material = bpy.data.materials.new("Default")                       # as Material > New makes it
    material.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (BASE,) * 3 + (1.0,)
    blends.plane(scene, "Floor", size=20.0, mat=material)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy, sun.data.angle = STRENGTH, 0.0
    sun.rotation_euler = (math.radians(degrees), 0.0, 0.0)
    scene.collection.objects.link(sun)
    blends.camera(scene, location=(0, 0, 5), ortho_scale=1.0)            # looking straight down: μ_o = 1
    blends.world(scene)
    cr.configure_reference(scene, samples=256, resolution=16, bounces=0, glossy_bounces=0)
    shown = float(cr.diffuse_part(scene)["radiance"].mean())
    ours = BASE * layers.Layer().shown(np.array([1.0]))[0] * STRENGTH * math.cos(math.radians(degrees)) / math.pi
    assert ours == pytest.approx(shown, rel=0.01)
