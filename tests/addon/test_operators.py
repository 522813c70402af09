"""Goral's operators as a script and the UI call them (bpy.ops, and the modal bake driven
by synthetic TIMER and ESC events, since timers do not fire in the bpy module)."""

import re
import shutil
import sys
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
    bpy.context.scene.goral.use_cache = False      # each bake does its work: no race with a cache hit
    return bpy.context.scene


class FakeOperator(SimpleNamespace):
    """Stands in for the operator instance Blender would make: collects its reports."""

    def __init__(self):
        super().__init__(reports=[], _timer=None)

    def report(self, kinds, message):
        self.reports.append((set(kinds), message))


def attributes(scene) -> dict:
    """Every colour attribute of every mesh, as bytes: to compare scenes exactly."""
    found = {}
    for obj in scene.objects:
        if obj.type == "MESH":
            for attribute in obj.data.color_attributes:
                values = np.empty(len(attribute.data) * 4, np.float32)
                attribute.data.foreach_get("color", values)
                found[(obj.name, attribute.name)] = values.tobytes()
            found[(obj.name, "positions")] = np.array([v.co[:] for v in obj.data.vertices]).tobytes()
    return found


def run_modal(operator, context, until: float = 300.0, escape_after_progress: bool = False) -> set:
    """Polls the modal bake as Blender's timer would, until it ends."""
    deadline = time.perf_counter() + until
    while time.perf_counter() < deadline:
        if escape_after_progress and job.running is not None and job.running.progress.stage == "form_factors" \
                and job.running.progress.done > 0:
            escape_after_progress = False       # Esc; the polls go on until the worker thread has stopped
            assert operators.GORAL_OT_bake.modal(operator, context, SimpleNamespace(type="ESC")) == {"RUNNING_MODAL"}
        outcome = operators.GORAL_OT_bake.modal(operator, context, SimpleNamespace(type="TIMER"))
        if outcome != {"RUNNING_MODAL"}:
            return outcome
        time.sleep(0.02)
    raise AssertionError("the modal bake did not end")


def test_a_script_bakes_synchronously_and_every_mesh_gets_its_colours(cornell):
    assert bpy.ops.goral.bake() == {"FINISHED"}
    for obj in cornell.objects:
        if obj.type == "MESH":
            colours = obj.data.color_attributes["Goral"]
            assert obj.data.color_attributes.active_color.name == "Goral"
            values = np.empty(len(colours.data) * 4, np.float32)
            colours.data.foreach_get("color", values)
            assert values.reshape(-1, 4)[:, :3].max() > 0, obj.name


def test_a_scene_that_cannot_be_baked_raises_with_the_cli_s_message():
    blends.empty_scene()
    with pytest.raises(RuntimeError, match="has no mesh enabled for render"):
        bpy.ops.goral.bake()


def test_the_modal_bake_runs_off_the_main_thread_and_applies_its_colours(cornell):
    operator = FakeOperator()
    assert operators.start(operator, bpy.context)
    assert job.running.running or job.running.poll()           # the worker thread took it
    assert run_modal(operator, bpy.context) == {"FINISHED"}
    assert job.running is None and job.last is not None
    assert all("Goral" in obj.data.color_attributes for obj in cornell.objects if obj.type == "MESH")
    assert any("baked" in message for _, message in operator.reports)


def test_escape_mid_bake_leaves_every_mesh_and_attribute_as_it_was(cornell):
    cornell.goral.quality = "HIGH"                                # long enough to stop in the middle
    before = attributes(cornell)
    operator = FakeOperator()
    assert operators.start(operator, bpy.context)
    assert run_modal(operator, bpy.context, escape_after_progress=True) == {"CANCELLED"}
    assert job.running is None
    assert attributes(cornell) == before
    assert any("cancelled" in message for _, message in operator.reports)


def test_a_second_bake_while_one_runs_is_refused(cornell):
    cornell.goral.quality = "HIGH"
    operator = FakeOperator()
    assert operators.start(operator, bpy.context)
    try:
        with pytest.raises(RuntimeError, match="already running"):
            bpy.ops.goral.bake()
    finally:
        run_modal(operator, bpy.context, escape_after_progress=True)
    assert job.running is None


def test_render_view_makes_the_image_and_saves_it(cornell, tmp_path):
    assert not operators.GORAL_OT_render_view.poll(bpy.context) or job.last is not None
    bpy.ops.goral.bake()
    cornell.render.resolution_x = cornell.render.resolution_y = 48
    cornell.render.resolution_percentage = 100
    target = tmp_path / "view.exr"
    assert bpy.ops.goral.render_view(filepath=str(target)) == {"FINISHED"}
    image = bpy.data.images[operators.RENDER_IMAGE]
    assert tuple(image.size) == (48, 48) and target.is_file()
    pixels = np.empty(48 * 48 * 4, np.float32)
    image.pixels.foreach_get(pixels)
    assert pixels.reshape(-1, 4)[:, :3].max() > 0


def test_clear_removes_goral_s_attributes_and_keeps_the_artist_s(cornell):
    floor = cornell.objects["Floor"].data
    floor.color_attributes.new("Artist Paint", "FLOAT_COLOR", "CORNER")
    bpy.ops.goral.bake()
    assert bpy.ops.goral.clear() == {"FINISHED"}
    assert "Artist Paint" in floor.color_attributes
    assert not any("Goral" in obj.data.color_attributes for obj in cornell.objects if obj.type == "MESH")


def test_register_unregister_register_leaves_one_of_everything():
    goral.unregister()
    assert not hasattr(bpy.types.Scene, "goral")
    assert not hasattr(bpy.types, "GORAL_OT_bake") and not hasattr(bpy.types, "GORAL_PT_radiosity")
    goral.register()
    assert hasattr(bpy.types.Scene, "goral") and hasattr(bpy.types, "GORAL_OT_bake")
    assert bpy.ops.goral.bake.poll() is not None


def test_a_bake_is_one_undo_step():
    """This bpy cannot undo (no window: ed.undo never polls), so the undo push is what is
    checked: Blender pushes one step when an UNDO operator finishes, Bake and Clear included."""
    assert "UNDO" in operators.GORAL_OT_bake.bl_options and "UNDO" in operators.GORAL_OT_clear.bl_options
    assert not bpy.ops.ed.undo.poll()


def test_re_solve_after_a_colour_edit_keeps_the_form_factors_and_recolours(cornell):
    bpy.ops.goral.bake()
    floor_before = attributes(cornell)[("Floor", "Goral")]
    job.notice_edits(cornell, SimpleNamespace(updates=[SimpleNamespace(id=bpy.data.materials["White"])]))
    assert job.edited                                     # the handler noticed (it never re-bakes)
    before = job.last.result
    bpy.data.materials["White"].node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (
        0.2, 0.2, 0.2, 1.0)
    assert bpy.ops.goral.resolve() == {"FINISHED"}
    assert job.last.result.cache_status == "reused" and job.last.result.matrix is not None
    assert len(job.last.result.patches) == len(before.patches) and not job.edited
    after = np.frombuffer(attributes(cornell)[("Floor", "Goral")], np.float32).reshape(-1, 4)[:, :3]
    earlier = np.frombuffer(floor_before, np.float32).reshape(-1, 4)[:, :3]
    assert after.mean() < 0.5 * earlier.mean()             # the floor's base colour 0.725 → 0.2


def test_the_edit_handler_is_registered_once_and_removed_with_the_add_on():
    handlers = bpy.app.handlers.depsgraph_update_post
    assert handlers.count(job.notice_edits) == 1
    goral.unregister()
    assert job.notice_edits not in handlers
    goral.register()
    assert handlers.count(job.notice_edits) == 1


def test_blender_s_command_line_runs_goral_s_with_its_flags_and_exit_codes(tmp_path):
    """`blender -b --command goral bake …` calls commands.execute with what follows the
    command id; no Blender binary exists here, so the registered handler is called as
    Blender would call it."""
    from goral.addon import commands

    assert commands._handle is not None                      # registered with the add-on
    scene = tmp_path / "cornell_box.blend"
    shutil.copy(blends.SAMPLES / "cornell_box.blend", scene)
    out = tmp_path / "baked.blend"
    assert commands.execute(["bake", str(scene), "-o", str(out), "--quality", "draft", "--quiet"]) == 0
    assert out.is_file()
    assert commands.execute(["bake", str(tmp_path / "missing.blend")]) == 2      # the CLI's usage error


def test_the_pre_flight_names_each_problem_with_what_to_do(cornell):
    from goral.addon import preflight

    found = preflight.check(bpy.context)
    assert found.problems == () and found.patches > 0 and found.memory > 0 and found.seconds > preflight.FIXED_SECONDS
    cornell.objects["Tall Block"].hide_render = True
    for light in [o for o in cornell.objects if o.type == "MESH"]:
        for slot in light.material_slots:
            slot.material.node_tree.nodes["Principled BSDF"].inputs["Emission Strength"].default_value = 0.0
    preflight.forget()
    messages = [message for _, message in preflight.check(bpy.context).problems]
    assert any("Tall Block" in m and "Restrict Toggles" in m for m in messages)
    assert any("nothing lights the scene" in m for m in messages)
    cornell.goral.patch_size = 1e-4                                    # far past the memory budget
    assert any(level == "ERROR" and "Patch Size" in m for level, m in preflight.check(bpy.context).problems)


def test_the_pre_flight_counts_the_patches_the_bake_cuts(cornell):
    """Modifiers applied, instances counted, every face cut as the bake cuts it: the
    estimate is within 10 % of the patches the bake starts from (contacts add theirs)."""
    from goral.addon import headless, preflight
    from goral.addon.export import export_scene
    from goral.core.patches import subdivide
    from goral.core.scene import check

    block = cornell.objects["Tall Block"]
    arrayed = block.modifiers.new("Array", "ARRAY")                    # a second block beside it
    arrayed.relative_offset_displace = (1.2, 0.0, 0.0)
    shelf = bpy.data.collections.new("Shelf")
    shelf.objects.link(blends.plane(cornell, "Board", size=0.2, z=0.3))
    cornell.collection.objects.unlink(shelf.objects["Board"])
    for x in (-0.15, 0.15):                                            # two instances of it
        empty = bpy.data.objects.new(f"Shelf {x}", None)
        empty.instance_type, empty.instance_collection, empty.location = "COLLECTION", shelf, (x, 0.0, 0.2)
        cornell.collection.objects.link(empty)
    cornell.goral.quality = "MEDIUM"
    preflight.forget()
    estimate = preflight.check(bpy.context).patches

    exported = export_scene(cornell, bpy.context.evaluated_depsgraph_get())
    options = headless.BakeOptions(input=Path("cornell_box.blend"), quality="medium")
    settings, _ = headless.bake_settings(options, exported.scene, cornell.unit_settings.scale_length)
    patches = subdivide(check(exported.scene), settings.patch_size)
    assert abs(estimate / len(patches) - 1) < 0.1, (estimate, len(patches))


def test_the_panel_draws_in_every_state(cornell):
    """The panel's draw code, on a stand-in layout that accepts any call (no window here)."""
    from goral.addon import panels

    class Layout:
        def __getattr__(self, name):
            return lambda *args, **kwargs: self
        def __setattr__(self, name, value):
            pass

    for state in ("idle", "after a bake"):
        if state == "after a bake":
            bpy.ops.goral.bake()
        for panel in (panels.GORAL_PT_radiosity, panels.GORAL_PT_radiosity_output):
            panel.draw(SimpleNamespace(layout=Layout()), bpy.context)


def test_the_live_preview_shows_the_light_so_far_and_is_gone_after(cornell):
    """Direct light first, then the solved light, in a "Goral Preview" attribute made active;
    the finished bake replaces it, and Esc after a preview leaves the meshes as they were."""
    cornell.goral.quality = "HIGH"                                # still running when Esc comes
    before = attributes(cornell)
    floor = cornell.objects["Floor"].data
    active_before = floor.color_attributes.active_color_name
    operator = FakeOperator()
    assert operators.start(operator, bpy.context)
    deadline = time.perf_counter() + 120
    while "Goral Preview" not in floor.color_attributes and time.perf_counter() < deadline:
        assert operators.GORAL_OT_bake.modal(operator, bpy.context, SimpleNamespace(type="TIMER")) \
            == {"RUNNING_MODAL"}, operator.reports
        time.sleep(0.01)
    assert floor.color_attributes.active_color.name == "Goral Preview"
    assert job.running.showing in ("direct light", "one bounce")      # the panel and status bar say which
    preview = np.empty(len(floor.loops) * 4, np.float32)
    floor.color_attributes["Goral Preview"].data.foreach_get("color", preview)
    assert preview.reshape(-1, 4)[:, :3].max() > 0                 # lit already
    assert operators.GORAL_OT_bake.modal(operator, bpy.context, SimpleNamespace(type="ESC")) == {"RUNNING_MODAL"}
    assert run_modal(operator, bpy.context) == {"CANCELLED"}        # once the worker thread has stopped
    assert attributes(cornell) == before and floor.color_attributes.active_color_name == active_before
    cornell.goral.quality = "DRAFT"
    operator = FakeOperator()
    assert operators.start(operator, bpy.context)
    assert run_modal(operator, bpy.context) == {"FINISHED"}
    assert "Goral Preview" not in floor.color_attributes and floor.color_attributes.active_color.name == "Goral"


def test_a_remote_farm_is_refused_while_online_access_is_off_and_named_when_unreachable(cornell):
    from goral.addon import preferences

    goral.unregister()                                    # enabled as Blender enables add-ons instead
    bpy.ops.preferences.addon_enable(module="goral")
    try:
        prefs = preferences.get()
        assert prefs is not None and prefs.farm == "HERE"
        prefs.farm, prefs.scheduler = "REMOTE", "tls://render-01.example.org:8786"
        assert not bpy.app.online_access
        with pytest.raises(RuntimeError, match="online access is off"):
            bpy.ops.goral.bake()
        prefs.scheduler, prefs.timeout = "tcp://127.0.0.1:9", 2.0   # loopback: allowed, but nobody listens
        with pytest.raises(RuntimeError, match="cannot reach the scheduler"):
            bpy.ops.goral.bake()
        assert "Goral" not in cornell.objects["Floor"].data.color_attributes
        prefs.farm = "HERE"
    finally:
        bpy.ops.preferences.addon_disable(module="goral")
        goral.register()


def goral_children() -> list[str]:
    """Command lines of this process's goral scheduler and worker children still running."""
    import psutil

    found = []
    for child in psutil.Process().children(recursive=True):
        try:
            found.append(" ".join(child.cmdline()))
        except psutil.Error:                           # ended (or a zombie being reaped) meanwhile
            pass
    return [line for line in found if "goral" in line]


def test_local_workers_are_listed_bake_the_same_colours_and_are_gone_after(cornell, monkeypatch):
    """Preferences → Local Workers: Test Connection starts and lists them; a bake runs its
    stages on them while the UI polls, gives the colours a bake in Blender gives, and
    stops them when it ends."""
    from goral.addon import preferences
    from goral.farm import session

    monkeypatch.setattr(session, "FARM_MIN_JOBS", 1)      # this small box too: workers start where they pay,
    monkeypatch.setattr(session, "FARM_START_SECONDS", float("-inf"))    # and here they are made to pay

    assert bpy.ops.goral.bake() == {"FINISHED"}
    in_blender = attributes(cornell)
    goral.unregister()
    bpy.ops.preferences.addon_enable(module="goral")
    try:
        prefs = preferences.get()
        prefs.farm, prefs.local_workers, prefs.worker_memory = "LOCAL", 2, 1.0
        tester = FakeOperator()
        assert preferences.GORAL_OT_test_farm.execute(tester, bpy.context) == {"FINISHED"}
        listed = [message for _, message in tester.reports]
        assert sum("1 threads, same Goral" in line for line in listed) == 2, listed
        assert "2 workers on this computer" in listed[-1]
        operator, seen = FakeOperator(), set()
        assert operators.start(operator, bpy.context)
        outcome = {"RUNNING_MODAL"}
        while outcome == {"RUNNING_MODAL"}:
            seen.update(re.findall(r" worker .* --name (local-\d+)", " \n".join(goral_children())))
            outcome = operators.GORAL_OT_bake.modal(operator, bpy.context, SimpleNamespace(type="TIMER"))
            time.sleep(0.02)
        assert outcome == {"FINISHED"} and seen == {"local-0", "local-1"}, seen
        assert attributes(cornell) == in_blender
        assert not goral_children()
    finally:
        preferences.get().farm = "HERE"
        bpy.ops.preferences.addon_disable(module="goral")
        goral.register()


def test_exposure_retones_the_bake_without_solving_again(cornell, monkeypatch):
    bpy.ops.goral.bake()
    before = np.frombuffer(attributes(cornell)[("Floor", "Goral")], np.float32).reshape(-1, 4)[:, :3]
    monkeypatch.setattr(job.BakeJob, "_run", lambda self: pytest.fail("solved again"))
    cornell.goral.exposure = 1.0                                       # one stop: twice as bright
    after = np.frombuffer(attributes(cornell)[("Floor", "Goral")], np.float32).reshape(-1, 4)[:, :3]
    np.testing.assert_allclose(after, 2.0 * before, rtol=1e-6)
    cornell.goral.exposure = 0.0
    again = np.frombuffer(attributes(cornell)[("Floor", "Goral")], np.float32).reshape(-1, 4)[:, :3]
    np.testing.assert_allclose(again, before, rtol=1e-6)


def test_changed_only_colours_just_the_objects_edited_since_the_last_bake(cornell):
    bpy.ops.goral.bake()
    before = attributes(cornell)
    block = cornell.objects["Tall Block"]
    block.location.x += 0.05
    job.notice_edits(cornell, SimpleNamespace(updates=[SimpleNamespace(id=block)]))   # as the depsgraph would
    cornell.goral.changed_only = True
    assert bpy.ops.goral.bake() == {"FINISHED"}
    after = attributes(cornell)
    assert after[("Tall Block", "Goral")] != before[("Tall Block", "Goral")]
    for name in ("Floor", "Back Wall", "Short Block"):
        assert after[(name, "Goral")] == before[(name, "Goral")], name      # the rest kept their colours
    with pytest.raises(RuntimeError, match="nothing changed since the last bake"):
        bpy.ops.goral.bake()
