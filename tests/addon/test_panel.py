"""What the Radiosity panel, its pre-flight and the preferences tell the artist (issue 23):
why a button is greyed out, what is left out of the bake, messages in the panel's words,
the time estimate's shape, Local Workers only where they pay, and the cache's Clear."""

import re
import shutil
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import bpy
import pytest

import goral
from goral.addon import job, operators, panels, preferences, preflight

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scenes"))
import blends  # noqa: E402

FLAG = re.compile(r"--[a-z]")


@pytest.fixture(scope="module", autouse=True)
def registered():
    goral.register()
    yield
    goral.unregister()


@pytest.fixture
def cornell(tmp_path):
    """The sample Cornell box, opened from a copy (no bake since), at the Draft preset."""
    path = tmp_path / "cornell_box.blend"
    shutil.copy(blends.SAMPLES / "cornell_box.blend", path)
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    job.last = None                                  # as after reopening Blender with the file
    job.forget_changes()
    bpy.context.scene.goral.quality = "DRAFT"
    bpy.context.scene.goral.use_cache = False
    preflight.forget()
    return bpy.context.scene


@pytest.fixture
def enabled():
    """Goral enabled as Blender enables an add-on (its preferences exist), In Blender after."""
    goral.unregister()
    bpy.ops.preferences.addon_enable(module="goral")
    try:
        yield preferences.get()
    finally:
        preferences.get().farm = "HERE"
        bpy.ops.preferences.addon_disable(module="goral")
        goral.register()


class FakeLayout:
    """Records what a panel draws: (kind, text, icon, enabled) of each label and operator."""

    def __init__(self, drawn=None, enabled=True):
        self.drawn = [] if drawn is None else drawn
        self.enabled, self.alert, self.scale_y = enabled, False, 1.0

    def _child(self, *args, **kwargs):
        return FakeLayout(self.drawn, self.enabled)

    row = column = box = split = _child

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)

    def label(self, text="", icon="NONE"):
        self.drawn.append(("label", text, icon, self.enabled))

    def operator(self, idname, text="", icon="NONE"):
        self.drawn.append(("operator", idname, icon, self.enabled))

    def prop(self, *args, **kwargs):
        pass

    def progress(self, **kwargs):
        pass

    def operator_menu_enum(self, idname, *args, **kwargs):
        self.drawn.append(("operator", idname, kwargs.get("icon", "NONE"), self.enabled))


def draw(panel) -> list:
    layout = FakeLayout()
    panel.draw(SimpleNamespace(layout=layout), bpy.context)
    return layout.drawn


class FakeOperator(SimpleNamespace):
    def __init__(self):
        super().__init__(reports=[], _timer=None)

    def report(self, kinds, message):
        self.reports.append((set(kinds), message))


def modal_bake(context) -> tuple[set, list]:
    """A bake as the UI runs it (timer events by hand); its outcome and reports."""
    operator = FakeOperator()
    if not operators.start(operator, context):
        return {"CANCELLED"}, operator.reports
    deadline = time.perf_counter() + 300
    while time.perf_counter() < deadline:
        outcome = operators.GORAL_OT_bake.modal(operator, context, SimpleNamespace(type="TIMER"))
        if outcome != {"RUNNING_MODAL"}:
            return outcome, operator.reports
        time.sleep(0.02)
    raise AssertionError("the modal bake did not end")


def test_after_reopening_the_panel_says_why_resolve_and_render_view_are_unavailable(cornell):
    drawn = draw(panels.GORAL_PT_radiosity) + draw(panels.GORAL_PT_radiosity_output)
    labels = [text for kind, text, _, _ in drawn if kind == "label"]
    assert ("operator", "goral.resolve", "FILE_REFRESH", False) in drawn
    assert any("Re-solve needs a bake made since the file was opened" in text for text in labels), labels
    assert ("operator", "goral.render_view", "IMAGE", False) in drawn
    assert any("Render View needs a bake made since the file was opened" in text for text in labels), labels
    assert not bpy.ops.goral.resolve.poll() and not bpy.ops.goral.render_view.poll()
    assert bpy.ops.goral.bake() == {"FINISHED"}
    drawn = draw(panels.GORAL_PT_radiosity) + draw(panels.GORAL_PT_radiosity_output)
    assert ("operator", "goral.resolve", "FILE_REFRESH", True) in drawn
    assert ("operator", "goral.render_view", "IMAGE", True) in drawn
    assert not any("needs a bake" in text for kind, text, _, _ in drawn if kind == "label")


def test_changed_only_with_no_bake_since_opening_says_it_bakes_everything(cornell):
    cornell.goral.changed_only = True
    labels = [text for kind, text, _, _ in draw(panels.GORAL_PT_radiosity) if kind == "label"]
    assert any("every object is baked" in text for text in labels), labels
    outcome, reports = modal_bake(bpy.context)
    assert outcome == {"FINISHED"}
    assert any(kinds == {"WARNING"} and "every object is baked" in message for kinds, message in reports), reports


def test_a_problem_that_changes_the_result_is_drawn_with_a_warning_icon(cornell):
    cornell.objects["Short Block"].hide_render = True
    drawn = [entry for entry in draw(panels.GORAL_PT_radiosity) if entry[0] == "label" and "left out" in entry[1]]
    assert drawn and drawn[0][2] == "ERROR", drawn          # Blender's warning triangle, not INFO


def test_the_pre_flight_names_what_the_render_leaves_out_and_not_what_the_viewport_hides(cornell):
    objects = cornell.objects
    objects["Short Block"].hide_set(True)                  # hidden in the viewport: baked
    objects["Tall Block"].hide_render = True
    off = bpy.data.collections.new("Off")
    cornell.collection.children.link(off)
    for name, collection in (("Left Wall", off),):
        obj = objects[name]
        for home in list(obj.users_collection):
            home.objects.unlink(obj)
        collection.objects.link(obj)
    bpy.context.view_layer.layer_collection.children["Off"].exclude = True
    unrendered = bpy.data.collections.new("Unrendered")
    unrendered.hide_render = True
    cornell.collection.children.link(unrendered)
    obj = objects["Right Wall"]
    for home in list(obj.users_collection):
        home.objects.unlink(obj)
    unrendered.objects.link(obj)
    found = preflight.check(bpy.context)
    left = [message for level, message in found.problems if "left out" in message]
    assert len(left) == 1 and "Short Block" not in left[0], left
    assert "disabled in renders: Tall Block" in left[0]
    assert "excluded from the view layer: Left Wall" in left[0]
    assert "collection disabled in renders: Right Wall" in left[0]


def test_the_pre_flight_names_linked_duplicates_that_will_get_their_own_meshes(cornell):
    block = cornell.objects["Tall Block"]
    twin = block.copy()                                    # Alt+D: the same mesh
    twin.location.x += 0.1
    cornell.collection.objects.link(twin)
    found = preflight.check(bpy.context)
    shared = [(level, message) for level, message in found.problems if "own copy" in message]
    assert shared and shared[0][0] == "WARNING" and twin.name in shared[0][1], found.problems


def test_the_estimate_counts_render_levels_and_draft_is_below_medium():
    blends.empty_scene()
    bpy.ops.mesh.primitive_plane_add(size=6)
    bpy.ops.mesh.primitive_uv_sphere_add(location=(0, 0, 1))
    modifier = bpy.context.object.modifiers.new("Subdivision", "SUBSURF")
    modifier.levels, modifier.render_levels = 1, 2         # a new modifier's defaults
    bpy.ops.object.light_add(type="POINT", location=(0, 0, 4))
    scene = bpy.context.scene
    estimates = {}
    for render_levels in (2, 3):
        modifier.render_levels = render_levels
        for quality in ("DRAFT", "MEDIUM"):
            scene.goral.quality = quality
            preflight.forget()
            estimates[render_levels, quality] = preflight.check(bpy.context)
    # each render level above the viewport's quarters the sphere's faces: the count follows
    assert estimates[3, "DRAFT"].patches > 3 * estimates[2, "DRAFT"].patches
    assert estimates[3, "MEDIUM"].seconds > estimates[2, "MEDIUM"].seconds
    assert estimates[2, "DRAFT"].seconds < estimates[2, "MEDIUM"].seconds
    # the render-level count is the one the bake's own size check reads from the render
    from goral.addon.evaluation import as_rendered
    from goral.addon.headless import QUALITY

    modifier.render_levels = 2
    rendered = as_rendered(scene, lambda depsgraph: preflight.face_sizes(depsgraph))
    at = rendered.patch_size(None, QUALITY["draft"])
    scene.goral.quality = "DRAFT"
    preflight.forget()
    assert abs(preflight.check(bpy.context).patches - rendered.count(at)) <= 0.1 * rendered.count(at)


def test_the_estimate_grows_with_the_gathers_corners_at_one_patch_size():
    preset = preflight.QUALITY["draft"]
    few = preflight.Terms(patches=1000, faces=100, lights=1, objects=2, cycles_objects=0)
    many = preflight.Terms(patches=16000, faces=16000, lights=1, objects=2, cycles_objects=0)
    assert preflight.estimate_seconds(many, preset, 2) > 4 * preflight.estimate_seconds(few, preset, 2)


def _flags(messages) -> list[str]:
    return [message for message in messages if FLAG.search(message)]


def test_no_reported_message_names_a_command_line_flag(cornell, enabled):
    reports = []
    # patches that cannot fit the memory budget: the pre-flight and the bake
    cornell.goral.patch_size = 0.0004
    preflight.forget()
    problems = [message for _, message in preflight.check(bpy.context).problems]
    assert any("memory budget" in message for message in problems), problems
    reports += problems
    outcome, said = modal_bake(bpy.context)
    assert outcome == {"CANCELLED"} and any("memory budget" in message for _, message in said), said
    reports += [message for _, message in said]
    cornell.goral.patch_size = 0.0
    # instances that would need copies
    crate = bpy.data.collections.new("Crate")
    crate.objects.link(bpy.data.objects.new("Crate Box", cornell.objects["Tall Block"].data))
    holder = bpy.data.objects.new("Crates", None)
    holder.instance_type, holder.instance_collection = "COLLECTION", crate
    cornell.collection.objects.link(holder)
    outcome, said = modal_bake(bpy.context)
    assert outcome == {"FINISHED"} and any("instanced" in message for _, message in said), said
    reports += [message for _, message in said]
    # a remote farm with TLS but no certificates
    enabled.farm, enabled.scheduler, enabled.tls_dir = "REMOTE", "tls://127.0.0.1:8786", ""
    outcome, said = modal_bake(bpy.context)
    assert outcome == {"CANCELLED"}, said
    reports += [message for _, message in said]
    tester = FakeOperator()
    assert preferences.GORAL_OT_test_farm.execute(tester, bpy.context) == {"CANCELLED"}
    reports += [message for _, message in tester.reports]
    assert not _flags(reports), _flags(reports)


def test_every_flag_in_the_engine_s_messages_becomes_the_panel_s_words():
    from goral.addon.messages import in_panel_words

    engine = Path(goral.__file__).resolve().parent
    flags = set()
    for folder in ("core", "farm", "addon"):
        for path in (engine / folder).glob("*.py"):
            for literal in re.findall(r'f?"([^"\n]*--[a-z][^"\n]*)"', path.read_text()):
                flags.update(re.findall(r"--[a-z][a-z-]*", literal))
    assert len(flags) > 10, flags
    for flag in sorted(flags):
        said = in_panel_words(f"it failed: raise {flag} 4, or pass {flag}")
        assert not FLAG.search(said), (flag, said)


def goral_children() -> list[str]:
    import psutil

    found = []
    for child in psutil.Process().children(recursive=True):
        try:
            found.append(" ".join(child.cmdline()))
        except psutil.Error:
            pass
    return [line for line in found if "goral" in line and " worker " in line]


def bake_watching_workers(context, stop_when_seen: bool = False) -> tuple[set, list, bool]:
    """A modal bake, watching for worker processes while it runs (Esc once seen, if asked)."""
    operator, seen, pressed = FakeOperator(), False, False
    assert operators.start(operator, context), operator.reports
    outcome = {"RUNNING_MODAL"}
    deadline = time.perf_counter() + 300
    while outcome == {"RUNNING_MODAL"} and time.perf_counter() < deadline:
        seen = seen or bool(goral_children())
        event = "ESC" if seen and stop_when_seen and not pressed else "TIMER"     # Esc once, as a user
        pressed = pressed or event == "ESC"
        outcome = operators.GORAL_OT_bake.modal(operator, context, SimpleNamespace(type=event))
        time.sleep(0.02)
    assert outcome != {"RUNNING_MODAL"}, "the modal bake did not end"
    return outcome, operator.reports, seen


def test_local_workers_start_only_for_a_bake_big_enough_to_pay(cornell, enabled, monkeypatch):
    from goral.farm import session

    monkeypatch.setattr(session, "FARM_START_SECONDS", session.FARM_START_SECONDS)   # put back after
    enabled.farm, enabled.local_workers, enabled.worker_memory = "LOCAL", 2, 1.0
    outcome, reports, seen = bake_watching_workers(bpy.context)          # ~400 patches: 1 job a stage
    assert outcome == {"FINISHED"} and not seen
    assert any("ran in Blender: too small for Local Workers" in message for _, message in reports), reports
    cornell.goral.quality = "HIGH"                                        # ~7,500 patches: 29 jobs,
    session.FARM_START_SECONDS = float("-inf")        # measured to pay (farm_pays' own test has the figures)
    outcome, reports, seen = bake_watching_workers(bpy.context, stop_when_seen=True)
    assert seen and outcome == {"CANCELLED"}, (outcome, reports)
    deadline = time.perf_counter() + 60
    while goral_children() and time.perf_counter() < deadline:           # gone with the bake
        time.sleep(0.2)
    assert not goral_children()


def test_clear_cache_shows_the_cache_s_size_and_empties_it(cornell, enabled, tmp_path):
    enabled.cache_folder = str(tmp_path / "cache")
    cornell.goral.use_cache = True
    assert bpy.ops.goral.bake() == {"FINISHED"}
    files = list((tmp_path / "cache").iterdir())
    assert files
    shown = preferences.cache_text()
    assert re.match(r"\d+ MiB in [1-9]\d* files", shown), shown
    assert bpy.ops.goral.clear_cache() == {"FINISHED"}
    assert not [p for p in (tmp_path / "cache").iterdir() if p.suffix == files[0].suffix]
    assert preferences.cache_text().startswith("0 MiB in 0 files")
    enabled.cache_folder = ""
