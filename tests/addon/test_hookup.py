"""Use Bake in Materials (addon/hookup.py) as an artist drives it: Bake, hook up, bake again,
unhook, clear; glTF's COLOR_0 read back from Blender's own exporter; the command line on a
.blend saved hooked up."""

import json
import shutil
import struct
import sys
from pathlib import Path
from types import SimpleNamespace

import bpy
import numpy as np
import pytest

import goral
from goral.addon import export, hookup, job

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scenes"))
import blends  # noqa: E402

MODES = ("PREVIEW", "EXPORT")


@pytest.fixture(scope="module", autouse=True)
def registered():
    goral.register()
    yield
    goral.unregister()


@pytest.fixture
def cornell(tmp_path):
    """The sample Cornell box at Draft, its floor given a colour-grid Image Texture on Base
    Color (a UV-mapped albedo the bake reads itself, and glTF exports as baseColorTexture)."""
    path = tmp_path / "cornell_box.blend"
    shutil.copy(blends.SAMPLES / "cornell_box.blend", path)
    bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
    scene = bpy.context.scene
    scene.goral.quality = "DRAFT"
    scene.goral.use_cache = False
    floor = scene.objects["Floor"]
    floor.data.uv_layers.new(name="UVMap")
    material = blends.material("Checker", base=(0.7, 0.7, 0.7))
    image = bpy.data.images.new("Grid", 16, 16)
    image.generated_type = "COLOR_GRID"
    texture = material.node_tree.nodes.new("ShaderNodeTexImage")
    texture.image, texture.location = image, (-400, 100)
    material.node_tree.links.new(texture.outputs["Color"],
                                 material.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    floor.data.materials[0] = material
    return scene


class FakeOperator(SimpleNamespace):
    """Stands in for the operator instance Blender would make: its properties, its reports."""

    def __init__(self, **properties):
        super().__init__(reports=[], **properties)

    def report(self, kinds, message):
        self.reports.append((set(kinds), message))


def colours(scene, name: str = "Goral") -> dict:
    """One colour attribute of every mesh that has it, (corners, 3)."""
    found = {}
    for obj in scene.objects:
        if obj.type == "MESH" and name in obj.data.color_attributes:
            data = obj.data.color_attributes[name].data
            values = np.empty(len(data) * 4, np.float32)
            data.foreach_get("color", values)
            found[obj.name] = values.reshape(-1, 4)[:, :3]
    return found


def snapshot(material) -> dict:
    """Everything of a material's nodes: each node's kind, place, label, settings and every
    input's value; every link, by node and socket identifier."""
    tree = material.node_tree
    nodes = {}
    for node in tree.nodes:
        values = {}
        for socket in node.inputs:
            value = getattr(socket, "default_value", None)
            values[socket.identifier] = tuple(value) if hasattr(value, "__len__") else value
        settings = {key: getattr(node, key) for key in ("layer_name", "is_active_output", "target")
                    if hasattr(node, key)}
        settings["image"] = getattr(getattr(node, "image", None), "name", None)
        nodes[node.name] = (node.bl_idname, tuple(node.location), node.label, values, settings, node.mute)
    links = sorted((link.from_node.name, link.from_socket.identifier, link.to_node.name,
                    link.to_socket.identifier) for link in tree.links)
    return {"nodes": nodes, "links": links}


def snapshots() -> dict:
    return {m.name: snapshot(m) for m in bpy.data.materials if m.node_tree is not None}


def close(after: dict, before: dict, share: float = 1e-3) -> None:
    """Every object's colours within ``share`` (0.1 %) of the brightest before."""
    assert after.keys() == before.keys()
    for name in before:
        np.testing.assert_allclose(after[name], before[name], rtol=share, atol=share * before[name].max(),
                                   err_msg=name)


def hook(mode: str, encoding: str = "CLAMPED") -> FakeOperator:
    operator = FakeOperator(mode=mode, encoding=encoding)
    assert hookup.GORAL_OT_hook_up.execute(operator, bpy.context) == {"FINISHED"}, operator.reports
    return operator


@pytest.mark.parametrize("mode", MODES)
def test_a_re_bake_after_a_hook_up_gives_the_same_colours_and_asks_cycles_nothing(cornell, mode, monkeypatch,
                                                                                   capfd):
    """Goral never reads its own colours: not as emission, not as a node-driven albedo
    Cycles would be asked to evaluate ("Baking map saved to internal image")."""
    assert bpy.ops.goral.bake() == {"FINISHED"}
    before, irradiance = colours(cornell), colours(cornell, "Goral Irradiance")
    hook(mode)
    handed = []
    real = export._apply_cycles_colours
    monkeypatch.setattr(export, "_apply_cycles_colours",
                        lambda pending, *rest: (handed.extend(pending), real(pending, *rest))[1])
    capfd.readouterr()
    for _ in range(2):                                      # the artist saw it grow with each re-bake
        assert bpy.ops.goral.bake() == {"FINISHED"}
        close(colours(cornell), before)
        close(colours(cornell, "Goral Irradiance"), irradiance)
    assert handed == []
    assert "Baking map saved" not in capfd.readouterr().out
    assert hookup.hooked(bpy.data.materials["White"]) == mode      # and the hook-up is back after


@pytest.mark.parametrize("mode", MODES)
def test_unhook_restores_every_node_link_and_value_exactly(cornell, mode):
    bpy.ops.goral.bake()
    before = snapshots()
    hook(mode)
    tree = bpy.data.materials["Checker"].node_tree
    if mode == "EXPORT":                                  # the artist's texture still feeds Base Color
        multiply = tree.nodes["Goral Bake Multiply"]
        assert multiply.inputs["A"].links[0].from_node.name == "Image Texture"
        assert tree.nodes["Principled BSDF"].inputs["Base Color"].links[0].from_node == multiply
        assert tuple(bpy.data.materials["Red"].node_tree.nodes["Goral Bake Multiply"].inputs["A"].default_value) \
            == before["Red"]["nodes"]["Principled BSDF"][3]["Base Color"]
    else:
        assert tree.nodes["Material Output"].inputs["Surface"].links[0].from_node.name == "Goral Bake Emission"
    assert snapshots() != before
    assert bpy.ops.goral.unhook() == {"FINISHED"}
    assert snapshots() == before
    assert not any(hookup.hooked(m) for m in bpy.data.materials)


def test_switching_modes_leaves_only_the_new_mode_s_wiring(cornell):
    bpy.ops.goral.bake()
    before = snapshots()
    hook("PREVIEW")
    hook("EXPORT")
    for material in bpy.data.materials:
        tree = material.node_tree
        assert {node[hookup.TAG] for node in tree.nodes if node.get(hookup.TAG)} == {"EXPORT"}, material.name
        assert "Goral Bake Emission" not in tree.nodes
        assert tree.nodes["Material Output"].inputs["Surface"].links[0].from_node.name == "Principled BSDF"
    hook("PREVIEW")
    bpy.ops.goral.unhook()
    assert snapshots() == before


@pytest.mark.parametrize("mode", MODES)
def test_clear_takes_the_bake_out_of_the_materials_and_the_next_bake_works(cornell, mode):
    bpy.ops.goral.bake()
    before = snapshots()
    hook(mode)
    assert bpy.ops.goral.clear() == {"FINISHED"}
    assert snapshots() == before
    assert not colours(cornell) and not colours(cornell, hookup.EXPORT)
    assert bpy.ops.goral.bake() == {"FINISHED"}


@pytest.mark.parametrize("mode", MODES)
def test_a_hook_up_whose_attributes_are_gone_does_not_stop_the_bake(cornell, mode):
    bpy.ops.goral.bake()
    before = colours(cornell)
    hook(mode)
    for obj in cornell.objects:                      # removed by hand, not by Clear Bake
        if obj.type == "MESH":
            for name in ("Goral", "Goral Irradiance", hookup.EXPORT):
                obj.data.color_attributes.remove(obj.data.color_attributes[name]) \
                    if name in obj.data.color_attributes else None
    assert bpy.ops.goral.bake() == {"FINISHED"}
    close(colours(cornell), before)


def test_hook_up_is_not_an_edit_changed_only_or_re_solve_sees(cornell):
    bpy.ops.goral.bake()
    hook("EXPORT")
    bpy.context.evaluated_depsgraph_get()                    # the edit handler sees the updates now
    assert not job.edited and not job.changed
    cornell.goral.changed_only = True
    with pytest.raises(RuntimeError, match="nothing changed since the last bake"):
        bpy.ops.goral.bake()                                 # the reading lifted the hook-ups and put them back
    bpy.context.evaluated_depsgraph_get()
    assert not job.edited and not job.changed


def test_materials_it_cannot_use_are_skipped_and_counted_and_a_shared_one_is_hooked_once(cornell, tmp_path):
    library = tmp_path / "library.blend"
    bpy.data.libraries.write(str(library), {blends.material("From Library", base=(0.5, 0.5, 0.5))})
    with bpy.data.libraries.load(str(library), link=True) as (source, target):
        target.materials = ["From Library"]
    linked = target.materials[0]
    diffuse = blends.new_material("Diffuse Only")
    nodes = diffuse.node_tree.nodes
    nodes.remove(nodes["Principled BSDF"])
    diffuse.node_tree.links.new(nodes.new("ShaderNodeBsdfDiffuse").outputs[0], nodes["Material Output"].inputs[0])
    cornell.objects["Short Block"].data.materials[0] = linked
    cornell.objects["Tall Block"].data.materials[0] = diffuse
    plain = blends.plane(cornell, "Unbaked", size=0.1, z=-5.0, mat=bpy.data.materials["White"])
    bpy.ops.goral.bake()
    plain.data.color_attributes.remove(plain.data.color_attributes["Goral"])
    plain.data.color_attributes.remove(plain.data.color_attributes["Goral Irradiance"])
    before = snapshot(diffuse)

    operator = hook("EXPORT")
    message = operator.reports[-1][1]
    assert "the bake feeds 5 materials" in message                   # White once, for its five objects
    assert "skipped 1 (no Principled BSDF): Diffuse Only" in message
    assert "skipped 1 (linked from a library): From Library" in message
    assert "materials also on objects with no bake, which show black with them: White" in message
    assert snapshot(diffuse) == before and not hookup.hooked(linked)
    assert len([n for n in bpy.data.materials["White"].node_tree.nodes if n.get(hookup.TAG)]) == 2

    operator = hook("PREVIEW")                          # any shader: the Surface becomes the bake
    assert "the bake feeds 6 materials" in operator.reports[-1][1]
    assert bpy.ops.goral.unhook() == {"FINISHED"}
    assert snapshot(diffuse) == before


def test_a_blend_saved_hooked_up_bakes_by_the_command_line_as_before(cornell, tmp_path):
    plain = blends.save(tmp_path / "plain.blend")
    done = blends.bake(plain, "--quality", "draft", "--no-cache", "-o", tmp_path / "plain_baked.blend")
    assert done.returncode == 0, done.stderr
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "plain_baked.blend"), load_ui=False)
    job.last = None           # an earlier test's bake, of another file (its Exposure would write that one's)
    before = colours(bpy.context.scene)
    bpy.context.scene.goral.exposure = -1.0
    hook("EXPORT", "HDR")
    hookup.hook_material(bpy.data.materials["Red"], "PREVIEW")     # both modes in one file
    for obj in bpy.context.scene.objects:           # an export attribute a re-bake must write again
        if hookup.EXPORT in obj.data.color_attributes if obj.type == "MESH" else False:
            obj.data.color_attributes[hookup.EXPORT].data[0].color = (9.0, 9.0, 9.0, 1.0)
    hooked = blends.save(tmp_path / "hooked.blend")
    shapes = snapshots()

    done = blends.bake(hooked, "--quality", "draft", "--no-cache", "-o", tmp_path / "hooked_baked.blend")
    assert done.returncode == 0, done.stderr
    assert "Baking map saved" not in done.stdout + done.stderr
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "hooked_baked.blend"), load_ui=False)
    scene = bpy.context.scene
    close(colours(scene), before)
    assert snapshots() == shapes                                       # the hook-ups are still there
    irradiance, exported = colours(scene, "Goral Irradiance"), colours(scene, hookup.EXPORT)
    for name in ("Floor", "Back Wall", "Right Wall", "Ceiling Light"):     # the Light × Albedo ones
        np.testing.assert_allclose(exported[name], 0.5 * irradiance[name], rtol=1e-6, err_msg=name)


def gltf_colours(path: Path) -> tuple[np.ndarray, dict]:
    """COLOR_0 of a .gltf's first primitive, (vertices, 3), and its material."""
    document = json.loads(path.read_text())
    primitive = document["meshes"][0]["primitives"][0]
    accessor = document["accessors"][primitive["attributes"]["COLOR_0"]]
    view = document["bufferViews"][accessor["bufferView"]]
    data = (path.parent / document["buffers"][view["buffer"]]["uri"]).read_bytes()
    width = {"VEC3": 3, "VEC4": 4}[accessor["type"]]
    start = view.get("byteOffset", 0) + accessor.get("byteOffset", 0)
    assert accessor["componentType"] == 5126                        # float
    values = struct.unpack_from(f"<{accessor['count'] * width}f", data, start)
    return np.array(values).reshape(-1, width)[:, :3], document["materials"][primitive["material"]]


@pytest.mark.parametrize("encoding", ("CLAMPED", "HDR"))
def test_light_times_albedo_reaches_gltf_as_color_0_in_its_encoding(cornell, tmp_path, encoding):
    """Blender's bundled glTF exporter writes Goral Export as COLOR_0 and the artist's
    texture as baseColorTexture; COLOR_0 is Goral Irradiance × 2^exposure, clamped or not."""
    bpy.ops.goral.bake()
    cornell.goral.exposure = 3.0                  # the floor's light × 8: above 1 on some corners, not all
    operator = hook("EXPORT", encoding)
    floor = cornell.objects["Floor"]
    light = 8.0 * colours(cornell, "Goral Irradiance")["Floor"]
    assert (light > 1).any() and (light < 1).any()
    every = np.concatenate([8.0 * v for v in colours(cornell, "Goral Irradiance").values()])
    expected = np.clip(light, 0, 1) if encoding == "CLAMPED" else light
    np.testing.assert_allclose(colours(cornell, hookup.EXPORT)["Floor"], expected, rtol=1e-6)
    if encoding == "CLAMPED":
        clipped = int((every > 1).any(axis=1).sum())
        assert clipped > 0 and f"clipped at 1 on {clipped:,} of {len(every):,} corners" in operator.reports[-1][1]
    for obj in cornell.objects:
        obj.select_set(obj.name == "Floor")
    target = tmp_path / "floor.gltf"
    bpy.ops.export_scene.gltf(filepath=str(target), export_format="GLTF_SEPARATE", use_selection=True,
                              export_vertex_color="MATERIAL")
    exported, material = gltf_colours(target)
    assert "baseColorTexture" in material["pbrMetallicRoughness"]
    if encoding == "CLAMPED":
        assert exported.min() >= 0 and exported.max() == pytest.approx(1.0)
    else:
        assert exported.max() > 1                      # bright corners kept, not clipped
    # glTF has one colour per vertex of the split mesh; every exported one is a corner's
    for colour in exported:
        assert np.abs(expected - colour).max(axis=1).min() < 1e-5
    assert len(floor.data.color_attributes[hookup.EXPORT].data) == len(expected)


def test_exposure_and_re_bakes_write_goral_export_again(cornell):
    bpy.ops.goral.bake()
    hook("EXPORT", "HDR")
    irradiance = colours(cornell, "Goral Irradiance")
    assert colours(cornell, hookup.EXPORT).keys() == irradiance.keys()
    cornell.goral.exposure = 2.0                                   # four times as bright, no re-solve
    for name, values in colours(cornell, hookup.EXPORT).items():
        np.testing.assert_allclose(values, 4.0 * irradiance[name], rtol=1e-6, err_msg=name)
    cornell.objects["Tall Block"].location.x += 0.05               # new light: a re-bake writes it again
    bpy.ops.goral.bake()
    irradiance = colours(cornell, "Goral Irradiance")
    for name, values in colours(cornell, hookup.EXPORT).items():
        np.testing.assert_allclose(values, 4.0 * irradiance[name], rtol=1e-6, err_msg=name)
