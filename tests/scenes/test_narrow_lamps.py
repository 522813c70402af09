"""Light that must not vanish: narrow spots over coarse patches, and bow-tie quads,
baked by ``python -m goral bake`` from .blend files made with bpy."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: find the helpers
import blends  # noqa: E402

from goral.core.lighting import spot_falloff  # noqa: E402

RHO = 0.8


def cone_flux(power: float, size: float, blend: float) -> float:
    """A spot's flux, W: I = P/4π times its falloff integrated over the cone's solid angle,
    dω = 2π d(cos θ), by the trapezoidal rule (the blend's smoothstep included)."""
    cosine = np.linspace(np.cos(size / 2), 1.0, 200_001)
    return power / (4 * np.pi) * 2 * np.pi * np.trapezoid(spot_falloff(cosine, size, blend), cosine)


@pytest.mark.parametrize("degrees", [1, 2])
def test_a_narrow_spot_lights_the_floor_at_draft_quality(tmp_path, degrees):
    # A 6 m floor at draft (0.7 m patches, 0.35 m between sample points) under a spot 3 m
    # up whose cone is 5-10 cm wide there: the floor's mean radiance is ρ·Φ/(π·A).
    scene = blends.empty_scene()
    blends.plane(scene, "Floor", size=6.0, mat=blends.material("Floor", base=(RHO,) * 3))
    blends.world(scene)
    data = bpy.data.lights.new("Spot", "SPOT")
    data.energy, data.shadow_soft_size = 1000.0, 0.0
    data.spot_size, data.spot_blend = math.radians(degrees), 0.15
    spot = bpy.data.objects.new("Spot", data)
    spot.location = (0.1, 0.2, 3.0)                         # pointing down (-Z), off every sample point
    scene.collection.objects.link(spot)
    source = blends.save(tmp_path / "spot.blend")
    done = blends.bake(source, "--quality", "draft", "--report", tmp_path / "r.json", "--no-cache")
    assert done.returncode == 0, done.stderr
    floor = blends.report(tmp_path / "r.json")["objects"]["Floor"]
    expected = RHO * cone_flux(1000.0, math.radians(degrees), 0.15) / (np.pi * 36.0)
    assert floor["area_m2"] == pytest.approx(36.0)
    assert floor["mean_radiance"] == pytest.approx([expected] * 3, rel=0.03)


def test_a_bow_tie_quad_bakes_as_the_triangles_blender_renders(tmp_path):
    # A flat bow-tie (edges 1-2 and 3-0 cross; Newell's area is 0) under a uniform sky:
    # each of the two triangles Blender renders it as sees only sky, L = ρ·L_sky. Beside it
    # a quad with its corners on a line, skipped, and said so once.
    scene = blends.empty_scene()
    bow = blends.mesh_object(scene, "Bow", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)], [(0, 1, 2, 3)],
                             blends.material("Bow", base=(0.6,) * 3))
    blends.mesh_object(scene, "Rail", [(0, 0, 1), (1, 0, 1), (2, 0, 1), (3, 0, 1)], [(0, 1, 2, 3)])
    blends.world(scene, (1.0, 1.0, 1.0), 0.7)
    bow.data.calc_loop_triangles()
    rendered = sum(triangle.area for triangle in bow.data.loop_triangles)
    assert bow.data.polygons[0].area == pytest.approx(0.0, abs=1e-9) and rendered == pytest.approx(1.0)
    source = blends.save(tmp_path / "bow.blend")
    done = blends.bake(source, "--patch-size", "0.25", "--report", tmp_path / "r.json", "--no-cache")
    assert done.returncode == 0, done.stderr
    report = blends.report(tmp_path / "r.json")
    assert report["objects"]["Bow"]["area_m2"] == pytest.approx(rendered)
    assert report["objects"]["Bow"]["mean_radiance"] == pytest.approx([0.6 * 0.7] * 3, rel=1e-6)
    assert report["skipped_faces"] == 1
    assert done.stderr.count("1 face of zero area was skipped") == 1         # the rail
    colours = blends.corner_colours(tmp_path / "bow_baked.blend", "Bow")
    np.testing.assert_allclose(colours, 0.6 * 0.7, rtol=1e-5)
