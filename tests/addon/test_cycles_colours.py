"""Colours Goral does not read from nodes itself, evaluated by Cycles into light maps."""

import sys
from pathlib import Path

import bpy
import numpy as np
import pytest

from goral.addon.export import export_scene
from goral.core import textures

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scenes"))
import blends  # noqa: E402

ONE, TWO = (0.7, 0.2, 0.1), (0.1, 0.3, 0.6)


def exported(scene):
    return export_scene(scene, bpy.context.evaluated_depsgraph_get())


def checker_plane(scene, name="Checker"):
    """A 2 m plane whose base colour is a Checker Texture of 2 × 2 cells (Generated coordinates)."""
    mat = blends.material(name)
    tree = mat.node_tree
    checker = tree.nodes.new("ShaderNodeTexChecker")
    checker.inputs["Scale"].default_value = 2.0
    checker.inputs["Color1"].default_value = (*ONE, 1.0)
    checker.inputs["Color2"].default_value = (*TWO, 1.0)
    tree.links.new(checker.outputs["Color"], tree.nodes["Principled BSDF"].inputs["Base Color"])
    return blends.plane(scene, "Plane", size=2.0, mat=mat)


def at(scene_arrays, face: int, weights) -> np.ndarray:
    """The albedo texture of ``face`` looked up at a point given by weights on its corners."""
    corners = slice(scene_arrays.face_starts[face], scene_arrays.face_starts[face + 1])
    uv = np.asarray(weights, float) @ scene_arrays.uv[corners]
    index = scene_arrays.face_texture[face]
    return textures.lookup(scene_arrays.textures[index], uv[None], scene_arrays.texture_sampling[index])[0]


def test_a_procedural_base_colour_is_the_one_cycles_evaluates():
    scene = blends.empty_scene()
    checker_plane(scene)
    result = exported(scene).scene
    assert result.face_texture[0] >= 0
    # quadrant centres of the plane (corners in order (-1,-1), (1,-1), (1,1), (-1,1))
    for weights, colour in (((9, 3, 1, 3), TWO), ((3, 9, 3, 1), ONE), ((1, 3, 9, 3), TWO), ((3, 1, 3, 9), ONE)):
        np.testing.assert_allclose(at(result, 0, np.array(weights) / 16), colour, atol=2e-3)


def test_node_driven_emission_is_the_radiance_cycles_emits():
    scene = blends.empty_scene()
    mat = blends.material("Driven Lamp", emission=(1.0, 0.5, 0.25))
    tree = mat.node_tree
    value = tree.nodes.new("ShaderNodeValue")
    value.outputs[0].default_value = 3.0
    tree.links.new(value.outputs[0], tree.nodes["Principled BSDF"].inputs["Emission Strength"])
    blends.plane(scene, "Lamp", mat=mat)
    np.testing.assert_allclose(exported(scene).scene.emission[0], (3.0, 1.5, 0.75), rtol=1e-3)


def test_the_user_s_scene_is_left_as_it_was():
    scene = blends.empty_scene()
    obj = checker_plane(scene)
    before = {kind: sorted(b.name for b in getattr(bpy.data, kind))
              for kind in ("scenes", "objects", "meshes", "materials", "images")}
    nodes, uv_maps = len(obj.data.materials[0].node_tree.nodes), len(obj.data.uv_layers)
    exported(scene)
    after = {kind: sorted(b.name for b in getattr(bpy.data, kind)) for kind in before}
    assert after == before
    assert len(obj.data.materials[0].node_tree.nodes) == nodes
    assert len(obj.data.uv_layers) == uv_maps and bpy.context.scene == scene


def test_a_shader_goral_does_not_read_is_named_with_what_it_became():
    scene = blends.empty_scene()
    mat = blends.new_material("Mixed By Noise")
    tree = mat.node_tree
    mix = tree.nodes.new("ShaderNodeMixShader")
    tree.links.new(tree.nodes.new("ShaderNodeTexNoise").outputs["Fac"], mix.inputs["Fac"])
    diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (*ONE, 1.0)
    tree.links.new(diffuse.outputs[0], mix.inputs[1])
    tree.links.new(diffuse.outputs[0], mix.inputs[2])
    tree.links.new(mix.outputs[0], tree.nodes["Material Output"].inputs["Surface"])
    blends.plane(scene, "Plane", mat=mat)
    result = exported(scene)
    assert any("Mixed By Noise" in w and "Diffuse Color Cycles gives" in w for w in result.warnings)
    np.testing.assert_allclose(at(result.scene, 0, (0.25, 0.25, 0.25, 0.25)), ONE, atol=2e-3)


@pytest.mark.parametrize("node", ["ShaderNodeTexImage", "ShaderNodeVertexColor"])
def test_what_goral_reads_itself_stays_out_of_cycles(node, monkeypatch):
    """Plain UV-mapped images and Color Attributes are read directly: exact and free."""
    from goral.addon import cycles_colours

    monkeypatch.setattr(cycles_colours, "evaluate", lambda pending: pytest.fail("sent to Cycles"))
    scene = blends.empty_scene()
    mat = blends.material("Direct")
    tree = mat.node_tree
    source = tree.nodes.new(node)
    if node == "ShaderNodeTexImage":
        source.image = bpy.data.images.new("Tiny", 2, 2)
    tree.links.new(source.outputs["Color"], tree.nodes["Principled BSDF"].inputs["Base Color"])
    obj = blends.plane(scene, "Plane", mat=mat)
    obj.data.color_attributes.new("Col", "FLOAT_COLOR", "CORNER")
    exported(scene)
