"""The scene read as its render evaluates it, with the scene left as it was."""

import bpy
import pytest

from goral.addon.evaluation import as_rendered


def settings(scene) -> tuple:
    render = scene.render
    return (render.engine, scene.camera, render.use_compositing, render.use_sequencer,
            tuple(layer.use for layer in scene.view_layers), sorted(bpy.data.images.keys()))


@pytest.fixture
def subdivided():
    """A cube at Subdivision level 0 in the viewport and 2 in renders, no camera."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_cube_add()
    modifier = bpy.context.active_object.modifiers.new("Subdivision", "SUBSURF")
    modifier.levels, modifier.render_levels = 0, 2
    bpy.context.view_layer.use = False                      # even a layer kept out of renders is read
    return bpy.context.scene


def faces(depsgraph) -> int:
    return sum(len(i.object.data.polygons) for i in depsgraph.object_instances if i.object.type == "MESH")


def test_the_reading_sees_render_levels_and_leaves_every_setting_as_it_was(subdivided):
    before = settings(subdivided)
    assert as_rendered(subdivided, faces) == 6 * 4 ** 2
    assert faces(bpy.context.evaluated_depsgraph_get()) == 6           # the viewport's level
    assert settings(subdivided) == before


def test_an_error_while_reading_is_raised_and_the_scene_is_left_as_it_was(subdivided):
    before = settings(subdivided)

    def failing(depsgraph):
        raise ValueError("read failed")

    with pytest.raises(ValueError, match="read failed"):
        as_rendered(subdivided, failing)
    assert settings(subdivided) == before
    assert as_rendered(subdivided, faces) == 96                        # and it reads again
