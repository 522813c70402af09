"""What an artist meets going round the add-on (issue 23): a bake from Edit Mode, Esc on a
long subdivision, Selected Only with a light selected, Before / After and back, a scene
lit by its world alone. Driven as test_operators.py drives the operators: bpy.ops for
scripts, the modal bake by synthetic TIMER and ESC events."""

import re
import shutil
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import bpy
import numpy as np
import pytest

import goral
from goral.addon import job, operators

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scenes"))
import blends  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def registered():
    goral.register()
    yield
    goral.unregister()


@pytest.fixture
def cornell(tmp_path):
    """The sample Cornell box, opened from a copy, at the Draft preset."""
    path = tmp_path / "cornell_box.blend"
    shutil.copy(blends.SAMPLES / "cornell_box.blend", path)
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    bpy.context.scene.goral.quality = "DRAFT"
    bpy.context.scene.goral.use_cache = False
    return bpy.context.scene


class FakeOperator(SimpleNamespace):
    """Stands in for the operator instance Blender would make: collects its reports."""

    def __init__(self):
        super().__init__(reports=[], _timer=None)

    def report(self, kinds, message):
        self.reports.append((set(kinds), message))


def tick(operator, kind="TIMER"):
    return operators.GORAL_OT_bake.modal(operator, bpy.context, SimpleNamespace(type=kind))


def run_modal(operator, until: float = 300.0) -> set:
    deadline = time.perf_counter() + until
    while time.perf_counter() < deadline:
        outcome = tick(operator)
        if outcome != {"RUNNING_MODAL"}:
            return outcome
        time.sleep(0.02)
    raise AssertionError("the modal bake did not end")


def goral_colours(obj) -> np.ndarray:
    data = obj.data.color_attributes["Goral"].data
    values = np.empty(len(data) * 4, np.float32)
    data.foreach_get("color", values)
    return values.reshape(-1, 4)[:, :3]


def edit(obj, cuts: int = 0) -> None:
    """Edit Mode on ``obj`` alone; with cuts, every face subdivided there (not yet in the mesh)."""
    if bpy.context.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    for other in bpy.context.scene.objects:
        other.select_set(other is obj)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    if cuts:
        bpy.ops.mesh.select_all(action="SELECT")
        bpy.ops.mesh.subdivide(number_cuts=cuts)


def assert_baked_after_edit_mode(floor, loops_before: int) -> None:
    assert bpy.context.mode == "EDIT_MESH"                         # back where the artist was
    bpy.ops.object.mode_set(mode="OBJECT")                          # the edit-mesh written over the mesh
    assert len(floor.data.loops) > loops_before                     # the edits were kept...
    colours = goral_colours(floor)
    assert len(colours) == len(floor.data.loops) and colours.max() > 0   # ...and lit


def test_a_script_bake_in_edit_mode_bakes_the_edited_mesh_and_returns_to_edit_mode(cornell):
    floor = cornell.objects["Floor"]
    loops = len(floor.data.loops)
    edit(floor, cuts=2)
    assert bpy.ops.goral.bake() == {"FINISHED"}
    assert_baked_after_edit_mode(floor, loops)


def test_a_modal_bake_from_edit_mode_and_edit_mode_again_at_write_back(cornell):
    floor = cornell.objects["Floor"]
    loops = len(floor.data.loops)
    edit(floor, cuts=2)
    operator = FakeOperator()
    assert operators.start(operator, bpy.context)
    assert bpy.context.mode == "EDIT_MESH"                         # the artist edits on while it bakes
    assert run_modal(operator) == {"FINISHED"}, operator.reports
    assert_baked_after_edit_mode(floor, loops)

    # Started in Object Mode, the artist in Edit Mode (editing) when it ends.
    loops = len(floor.data.loops)
    operator = FakeOperator()
    assert operators.start(operator, bpy.context)
    edit(floor, cuts=1)
    assert run_modal(operator) == {"FINISHED"}, operator.reports
    assert_baked_after_edit_mode(floor, loops)


def contact_scene(floor_faces: int = 40, boxes: int = 20, box: float = 0.1) -> bpy.types.Scene:
    """A 4 m floor cut into floor_faces² faces with boxes² boxes resting on it, turned
    every which way (many contacts: the floor is cut along every box's outline), a sun."""
    scene = blends.empty_scene()
    xs = np.linspace(-2.0, 2.0, floor_faces + 1)
    grid = np.stack(np.meshgrid(xs, xs, indexing="xy"), axis=-1).reshape(-1, 2)
    i, j = np.meshgrid(np.arange(floor_faces), np.arange(floor_faces), indexing="xy")
    first = (j * (floor_faces + 1) + i).ravel()
    faces = np.stack([first, first + 1, first + floor_faces + 2, first + floor_faces + 1], axis=1)
    blends.mesh_object(scene, "Floor", np.column_stack([grid, np.zeros(len(grid))]), faces,
                       blends.material("Grey"))
    cube = np.array([(x, y, z) for z in (0, 1) for y in (-0.5, 0.5) for x in (-0.5, 0.5)]) * [box, box, box]
    cube_faces = np.array([(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)])
    vertices, box_faces = [], []
    for k in range(boxes * boxes):
        turn = 0.37 * k
        rotation = np.array([[np.cos(turn), -np.sin(turn), 0], [np.sin(turn), np.cos(turn), 0], [0, 0, 1]])
        centre = np.array([-1.8 + 3.6 * (k % boxes) / (boxes - 1) + 0.013, -1.8 + 3.6 * (k // boxes) / (boxes - 1),
                           0.0])
        box_faces.append(cube_faces + 8 * k)
        vertices.append(cube @ rotation.T + centre)
    blends.mesh_object(scene, "Boxes", np.concatenate(vertices), np.concatenate(box_faces), blends.material("Red"))
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    scene.collection.objects.link(sun)
    scene.goral.quality = "DRAFT"
    scene.goral.use_cache = False
    return scene


def cancel_when(operator, ready, monkeypatch) -> float:
    """Drives the modal bake until ``ready(progress)``, presses Esc, and returns the
    seconds from the cancel to the worker thread's end. The status bar says Cancelling…
    meanwhile; "cancelled" is reported only once the thread has ended."""
    said = []
    monkeypatch.setattr(operators, "_status", lambda context, text: said.append(text))
    work = job.running
    deadline = time.perf_counter() + 120
    while not ready(work.progress):
        assert time.perf_counter() < deadline and work.running, (work.progress, operator.reports)
        assert tick(operator) == {"RUNNING_MODAL"}, operator.reports
        time.sleep(0.005)
    clock = time.perf_counter()
    outcome = tick(operator, "ESC")                                 # cancel() is its first call
    assert work.wait(timeout=max(0.0, 1.0 - (time.perf_counter() - clock))), \
        f"the worker ran on {time.perf_counter() - clock:.1f} s after Esc, in {work.progress.stage}"
    latency = time.perf_counter() - clock
    assert outcome == {"RUNNING_MODAL"} and said[-1] == operators.CANCELLING
    assert not any("cancelled" in message for _, message in operator.reports)   # not before the thread ended
    assert run_modal(operator, until=10) == {"CANCELLED"}
    assert any("cancelled" in message for _, message in operator.reports) and job.running is None
    assert not any(thread.name == "goral-bake" and thread.is_alive() for thread in threading.enumerate())
    return latency


def test_esc_during_the_contact_cutting_stops_the_thread_within_a_second_and_the_next_bake_works(monkeypatch):
    scene = contact_scene()
    scene.goral.patch_size = 0.01
    operator = FakeOperator()
    assert operators.start(operator, bpy.context), operator.reports
    latency = cancel_when(operator, lambda p: p.stage == "patches" and p.total > 1 and p.done > 0, monkeypatch)
    print(f"contact cutting: thread ended {latency * 1000:.0f} ms after cancel()")
    monkeypatch.undo()
    bpy.data.objects.remove(scene.objects["Boxes"])                 # a quick bake: the CPU is the next bake's
    scene.goral.patch_size = 0.2
    operator = FakeOperator()
    clock = time.perf_counter()
    assert operators.start(operator, bpy.context)
    assert run_modal(operator, until=120) == {"FINISHED"}, operator.reports
    print(f"next bake: {time.perf_counter() - clock:.1f} s")
    assert goral_colours(scene.objects["Floor"]).max() > 0


def test_esc_during_the_subdivision_stops_the_thread_within_a_second(monkeypatch):
    from goral.core import bake as core_bake

    entered, subdivide = threading.Event(), core_bake.subdivide

    def noticed(*args, **kwargs):                                   # the worker has begun cutting patches
        entered.set()
        return subdivide(*args, **kwargs)

    monkeypatch.setattr(core_bake, "subdivide", noticed)
    scene = contact_scene()
    scene.goral.patch_size = 0.01
    operator = FakeOperator()
    assert operators.start(operator, bpy.context), operator.reports
    latency = cancel_when(operator, lambda p: entered.is_set(), monkeypatch)
    print(f"subdivision: thread ended {latency * 1000:.0f} ms after cancel()")
    assert "Goral" not in scene.objects["Floor"].data.color_attributes


def test_a_refused_patch_size_never_starts_a_thread(cornell):
    cornell.goral.patch_size = 1e-4                                  # far past the memory budget
    before = {thread.ident for thread in threading.enumerate()}
    operator = FakeOperator()
    assert not operators.start(operator, bpy.context)
    assert job.running is None and any(re.search("(?i)patch.size", message) for _, message in operator.reports), \
        operator.reports
    with pytest.raises(RuntimeError, match="(?i)patch.size"):
        bpy.ops.goral.bake()
    assert {thread.ident for thread in threading.enumerate()} <= before
    assert "Goral" not in cornell.objects["Floor"].data.color_attributes


def test_selected_only_with_only_a_light_selected_is_refused_naming_the_fix(cornell):
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    cornell.collection.objects.link(lamp)
    for obj in cornell.objects:
        obj.select_set(obj is lamp)
    cornell.goral.selected_only = True
    with pytest.raises(RuntimeError, match="no mesh to bake is selected.*'Lamp'.*select the meshes to bake, "
                                           "or untick Selected Only"):
        bpy.ops.goral.bake()
    assert not any("Goral" in obj.data.color_attributes for obj in cornell.objects if obj.type == "MESH")
    cornell.objects["Floor"].select_set(True)                        # with a mesh too: that one is baked
    assert bpy.ops.goral.bake() == {"FINISHED"}
    assert "Goral" in cornell.objects["Floor"].data.color_attributes
    assert "Goral" not in cornell.objects["Back Wall"].data.color_attributes


def viewports():
    return [area.spaces.active for window in bpy.context.window_manager.windows
            for area in window.screen.areas if area.type == "VIEW_3D"]


@pytest.mark.parametrize("shown", [("MATERIAL", "MATERIAL"), ("SOLID", "TEXTURE"), ("RENDERED", "OBJECT"),
                                   ("SOLID", "SINGLE")])
def test_before_after_and_back_restores_exactly_what_each_viewport_showed(cornell, shown):
    spaces = viewports()
    assert spaces                                                    # the window's screen has a 3D viewport
    bpy.ops.goral.bake()
    spaces[0].shading.type, spaces[0].shading.color_type = shown
    assert bpy.ops.goral.before_after() == {"FINISHED"}
    assert (spaces[0].shading.type, spaces[0].shading.color_type) == ("SOLID", "VERTEX")
    assert bpy.ops.goral.before_after() == {"FINISHED"}
    assert (spaces[0].shading.type, spaces[0].shading.color_type) == shown


def test_before_after_after_a_bake_goes_back_to_the_colour_the_bake_switched_from(cornell):
    space = viewports()[0]
    space.shading.type, space.shading.color_type = "SOLID", "OBJECT"
    cornell.goral.show_colours = True
    assert bpy.ops.goral.bake() == {"FINISHED"}
    assert space.shading.color_type == "VERTEX"                      # the bake shows itself
    assert bpy.ops.goral.before_after() == {"FINISHED"}
    assert (space.shading.type, space.shading.color_type) == ("SOLID", "OBJECT")


def world_only(scene) -> None:
    """The lights deleted: only the default grey world (0.05 × 1) lights the room."""
    bpy.data.objects.remove(scene.objects["Ceiling Light"])
    world = scene.world
    if bpy.app.version < (5, 0, 0) and not world.use_nodes:        # 5.x: always, and deprecated
        world.use_nodes = True
    background = world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (0.050876, 0.050876, 0.050876, 1.0)
    background.inputs["Strength"].default_value = 1.0


def test_a_scene_lit_by_the_world_alone_is_baked_with_a_warning_in_the_add_on_and_the_cli(cornell, tmp_path):
    from goral.addon import headless

    world_only(cornell)
    operator = FakeOperator()
    assert operators.start(operator, bpy.context)
    assert run_modal(operator) == {"FINISHED"}
    warned = [message for kinds, message in operator.reports if "WARNING" in kinds]
    assert any(message.startswith("only the world (Background colour × strength") and "add a light" in message
               for message in warned), operator.reports
    saved = blends.save(tmp_path / "world_only.blend")
    cli = []
    headless.bake_file(headless.BakeOptions(input=saved, output=tmp_path / "out.blend", quality="draft",
                                            use_cache=False, workers=0), warn=cli.append)
    assert sum(message.startswith("only the world") and "add a light" in message for message in cli) == 1, cli
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))     # a light: no warning
    lamp.location = (0.0, 0.0, 0.5)
    bpy.context.scene.collection.objects.link(lamp)
    operator = FakeOperator()
    assert operators.start(operator, bpy.context)
    assert run_modal(operator) == {"FINISHED"}
    assert not any("only the world" in message for _, message in operator.reports), operator.reports
