"""Use Bake in Materials: the bake shown by, or exported with, the baked objects' materials,
and taken out again exactly.

A hook-up adds nodes of its own (each tagged ``goral_hook`` with its mode) and records, on
its Color Attribute node, every link it removed; the artist's nodes, their values and
positions are never changed. Unhooking removes the tagged nodes and makes the recorded
links again. A bake reads the materials with every hook-up lifted (``hooks_lifted``), so
Goral never reads its own colours back as emission or albedo.

Modes:
PREVIEW  every Material Output's Surface takes an Emission shader (strength 1) of ``Goral``:
         EEVEE and Cycles show the baked light alone, no live light added.
EXPORT   Base Color = the artist's base colour (link or value, kept) × ``Goral Export``
         through a Mix (Multiply, factor 1): what glTF's exporter writes as
         baseColorFactor/baseColorTexture × COLOR_0, and what engines multiply.
``Goral Export`` is ``Goral Irradiance`` × 2^exposure, clamped to 0–1 or HDR float.
"""

from __future__ import annotations

import contextlib
import json

import bpy
import numpy as np

from .writeback import IRRADIANCE, RADIANCE, _store

EXPORT = "Goral Export"
TAG = "goral_hook"              # on every node a hook-up adds: its mode
RECORD = "goral_replaced"       # on the hook-up's Color Attribute node: the links it removed (JSON)
ENCODING = "goral_encoding"     # ... and, in EXPORT mode, how Goral Export is encoded
EXPOSURE = "goral_exposure"     # ... and the exposure (stops) it was written with
ATTRIBUTE_NODE = "Goral Bake"

MODES = [
    ("PREVIEW", "Bake Only (Preview)",
     "The material shows the bake alone: every Material Output's Surface fed by an Emission "
     "(strength 1) of the Goral attribute. EEVEE and Cycles show the baked light with no live "
     "light added (and glTF viewers the bake as emission); for looking at the bake, not for export"),
    ("EXPORT", "Light × Albedo (Export)",
     "Base Color = your base colour (texture or value, kept) × the Goral Export attribute (baked "
     "light without albedo): glTF's exporter writes it as COLOR_0 × baseColorTexture, which game "
     "engines multiply. Lit again by EEVEE's and Cycles' lights, so it looks darker there"),
]
ENCODINGS = [
    ("CLAMPED", "Clamped 0–1",
     "Goral Export clamped to 0–1, as engines store vertex colours; the report says how many "
     "corners clipped (lower the Exposure to keep them)"),
    ("HDR", "HDR Float",
     "Goral Export as it is (0 up, above 1 where the light is bright), for engines that read "
     "float vertex colours"),
]


def hooked(material: bpy.types.Material) -> str | None:
    """The mode of the material's hook-up, or None."""
    tree = material.node_tree
    if tree is None:
        return None
    return next((str(node[TAG]) for node in tree.nodes if node.get(TAG)), None)


def hook_material(material: bpy.types.Material, mode: str, encoding: str = "CLAMPED",
                  exposure: float = 0.0) -> bool:
    """Hooks the bake into one local node material (an earlier hook-up is taken out first);
    False where it cannot: no Material Output (PREVIEW), no Principled BSDF (EXPORT)."""
    if mode not in {m[0] for m in MODES}:
        raise ValueError(f"unknown hook-up mode {mode!r}: use one of {[m[0] for m in MODES]}")
    unhook_material(material)
    tree = _tree(material)
    if tree is None:
        return False
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]
    shader = _principled(tree, outputs)
    if (mode == "PREVIEW" and not outputs) or (mode == "EXPORT" and shader is None):
        return False
    removed: list = []
    attribute = _new(tree, "ShaderNodeVertexColor", ATTRIBUTE_NODE, mode)
    if mode == "PREVIEW":
        anchor = next((o for o in outputs if o.is_active_output), outputs[0])
        attribute.layer_name = RADIANCE
        emission = _new(tree, "ShaderNodeEmission", "Goral Bake Emission", mode)
        emission.inputs["Strength"].default_value = 1.0
        attribute.location = (anchor.location.x - 400, anchor.location.y + 220)
        emission.location = (anchor.location.x - 200, anchor.location.y + 220)
        tree.links.new(attribute.outputs["Color"], emission.inputs["Color"])
        for output in outputs:
            _replace(tree, output.inputs["Surface"], emission.outputs["Emission"], removed)
    else:
        attribute.layer_name = EXPORT
        attribute[ENCODING], attribute[EXPOSURE] = encoding, float(exposure)
        multiply = _new(tree, "ShaderNodeMix", "Goral Bake Multiply", mode)
        multiply.data_type, multiply.blend_type = "RGBA", "MULTIPLY"
        multiply.inputs[0].default_value = 1.0                              # Factor: what glTF recognises
        base = shader.inputs["Base Color"]
        a, b = _socket(multiply.inputs, "A_Color"), _socket(multiply.inputs, "B_Color")
        a.default_value = base.default_value                               # an unlinked base colour, kept
        if base.is_linked:
            tree.links.new(base.links[0].from_socket, a)
        multiply.location = (shader.location.x - 200, shader.location.y + 260)
        attribute.location = (shader.location.x - 400, shader.location.y + 180)
        tree.links.new(attribute.outputs["Color"], b)
        _replace(tree, base, _socket(multiply.outputs, "Result_Color"), removed)
    attribute[RECORD] = json.dumps(removed)
    return True


def unhook_material(material: bpy.types.Material) -> bool:
    """Takes a hook-up out: its nodes removed, the links it replaced made again. False
    where there was none."""
    tree = material.node_tree
    ours = [node for node in tree.nodes if node.get(TAG)] if tree is not None else []
    if not ours:
        return False
    records = [json.loads(node[RECORD]) for node in ours if RECORD in node]
    for node in ours:
        tree.nodes.remove(node)
    for record in records:
        for from_node, from_socket, to_node, to_socket in record:
            source, target = tree.nodes.get(from_node), tree.nodes.get(to_node)
            if source is None or target is None:         # the artist removed it since: nothing to restore
                continue
            output, input_ = _socket(source.outputs, from_socket), _socket(target.inputs, to_socket)
            if output is not None and input_ is not None:
                tree.links.new(output, input_)
    return True


def unhook_all() -> int:
    """Every local material's hook-up taken out (Unhook, Clear Bake); how many."""
    return sum(unhook_material(m) for m in bpy.data.materials if m.library is None and hooked(m))


@contextlib.contextmanager
def hooks_lifted():
    """The materials as the artist made them, for the duration of a bake's reading: every
    hook-up taken out, and put back after (in its mode, encoding, exposure and its nodes'
    places), whatever happens."""
    lifted = []
    for material in bpy.data.materials:
        mode = hooked(material) if material.library is None else None
        if mode is None:
            continue
        nodes = material.node_tree.nodes
        node = nodes.get(ATTRIBUTE_NODE)
        settings = (str(node.get(ENCODING, "CLAMPED")), float(node.get(EXPOSURE, 0.0))) if node else ("CLAMPED", 0.0)
        places = {n.name: tuple(n.location) for n in nodes if n.get(TAG)}
        unhook_material(material)
        lifted.append((material, mode, settings, places))
    try:
        yield
    finally:
        for material, mode, (encoding, exposure), places in lifted:
            hook_material(material, mode, encoding, exposure)
            for name, place in places.items():
                node = material.node_tree.nodes.get(name)
                if node is not None:
                    node.location = place


def hook_up(scene: bpy.types.Scene, mode: str, encoding: str, exposure: float) -> dict:
    """Hooks the bake into the materials of the scene's baked objects (each material once);
    in EXPORT mode writes Goral Export first. Returns counts for the report."""
    found = {"hooked": set(), "no_principled": set(), "no_output": set(), "linked": set(),
             "no_nodes": set(), "no_material": 0, "shared": set(), "clipped": 0, "corners": 0}
    needs = RADIANCE if mode == "PREVIEW" else IRRADIANCE
    unhook_all()                         # switching mode: only the new mode's wiring is left
    baked = [o for o in scene.objects if o.type == "MESH" and needs in o.data.color_attributes]
    if mode == "EXPORT":
        found["clipped"], found["corners"] = write_export([o.data for o in baked], encoding, exposure)
    for obj in baked:
        materials = [slot.material for slot in obj.material_slots if slot.material is not None]
        found["no_material"] += not materials
        for material in materials:
            if material.name in found["hooked"]:
                continue
            if material.library is not None:
                found["linked"].add(material.name)
            elif _tree(material) is None:
                found["no_nodes"].add(material.name)
            elif hook_material(material, mode, encoding, exposure):
                found["hooked"].add(material.name)
            else:
                found["no_output" if mode == "PREVIEW" else "no_principled"].add(material.name)
    for obj in scene.objects:            # unbaked objects sharing a hooked material show black there
        if obj.type == "MESH" and needs not in obj.data.color_attributes:
            found["shared"].update(slot.material.name for slot in obj.material_slots
                                   if slot.material is not None and slot.material.name in found["hooked"])
    return found


def write_export(meshes, encoding: str, exposure: float) -> tuple[int, int]:
    """``Goral Export`` on each local mesh with ``Goral Irradiance``: the irradiance ×
    2^exposure, clamped to 0–1 (CLAMPED) or as it is (HDR). Returns the corners clipped
    and the corners written."""
    clipped = total = 0
    for mesh in meshes:
        source = mesh.color_attributes.get(IRRADIANCE)
        if mesh.library is not None or source is None:
            continue
        values = np.empty(len(source.data) * 4, np.float32)
        source.data.foreach_get("color", values)
        light = values.reshape(-1, 4)[:, :3] * np.float32(2.0 ** exposure)
        if encoding == "CLAMPED":
            clipped += int((light > 1.0).any(axis=1).sum())
            light = np.clip(light, 0.0, 1.0)
        total += len(light)
        attributes = mesh.color_attributes
        active, render = attributes.active_color_name, attributes.render_color_index
        _store(mesh, EXPORT, light)
        attributes.active_color_name, attributes.render_color_index = active, render   # Goral stays the one shown
        mesh.update()
    return clipped, total


def refresh_exports(scene: bpy.types.Scene, exposure: float | None = None) -> int:
    """After a bake or an exposure change: ``Goral Export`` written again from the new
    irradiance for the objects whose materials are hooked up in EXPORT mode, with the
    encoding they were hooked up with and ``exposure`` (stops; None: the one recorded, as
    the command line has no Radiosity panel). Returns the corners clipped."""
    clipped = 0
    done = set()
    for obj in scene.objects:
        if obj.type != "MESH" or obj.data.name in done or IRRADIANCE not in obj.data.color_attributes:
            continue
        node = next((slot.material.node_tree.nodes.get(ATTRIBUTE_NODE) for slot in obj.material_slots
                     if slot.material is not None and hooked(slot.material) == "EXPORT"), None)
        if node is None:
            continue
        if exposure is not None:
            node[EXPOSURE] = float(exposure)
        clipped += write_export([obj.data], str(node.get(ENCODING, "CLAMPED")), float(node.get(EXPOSURE, 0.0)))[0]
        done.add(obj.data.name)
    return clipped


def _tree(material):
    """The material's node tree where its render uses it (Blender 4.x: only with Use Nodes)."""
    if bpy.app.version < (5, 0, 0) and not material.use_nodes:
        return None
    return material.node_tree


def _principled(tree, outputs):
    """The Principled BSDF the active output renders, else the first one."""
    active = next((o for o in outputs if o.is_active_output and o.target in {"ALL", "CYCLES"}), None)
    surface = active.inputs["Surface"] if active is not None else None
    if surface is not None and surface.is_linked and surface.links[0].from_node.bl_idname == "ShaderNodeBsdfPrincipled":
        return surface.links[0].from_node
    return next((n for n in tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"), None)


def _new(tree, kind: str, name: str, mode: str):
    node = tree.nodes.new(kind)
    node.name = node.label = name
    node[TAG] = mode
    return node


def _replace(tree, target, source, removed: list) -> None:
    """``source`` into ``target``; the link it replaces noted in ``removed``."""
    for link in list(target.links):
        removed.append([link.from_node.name, link.from_socket.identifier, link.to_node.name,
                        link.to_socket.identifier])
        tree.links.remove(link)
    tree.links.new(source, target)


def _socket(sockets, identifier: str):
    return next((s for s in sockets if s.identifier == identifier), None)


def _report(operator, found: dict, mode: str, encoding: str) -> None:
    hooked_count = len(found["hooked"])
    if not hooked_count:
        operator.report({"WARNING"}, "no baked object has a material to hook the bake into: bake first"
                        + _skipped(found))
        return
    message = f"the bake feeds {hooked_count} materials ({dict((m[0], m[1]) for m in MODES)[mode]})"
    if mode == "EXPORT":
        message += (f"; Goral Export clipped at 1 on {found['clipped']:,} of {found['corners']:,} corners "
                    "(lower the Exposure to keep them)" if encoding == "CLAMPED" and found["clipped"]
                    else f"; Goral Export {'HDR float' if encoding == 'HDR' else 'within 0–1'}")
    operator.report({"INFO"}, message + _skipped(found))


def _skipped(found: dict) -> str:
    parts = []
    for key, why in (("no_principled", "no Principled BSDF"), ("no_output", "no Material Output"),
                     ("linked", "linked from a library"), ("no_nodes", "Use Nodes off")):
        if found[key]:
            parts.append(f"skipped {len(found[key])} ({why}): {', '.join(sorted(found[key])[:5])}")
    if found["no_material"]:
        parts.append(f"baked objects with no material, left as they are: {found['no_material']}")
    if found["shared"]:
        parts.append("materials also on objects with no bake, which show black with them: "
                     + ", ".join(sorted(found["shared"])[:5]))
    return "".join(f"; {part}" for part in parts)


class GORAL_OT_hook_up(bpy.types.Operator):
    """Show or export the bake through the baked objects' materials; what was there is kept,
    and Stop Using Bake in Materials (or Clear Bake) puts it back exactly"""

    bl_idname = "goral.hook_up"
    bl_label = "Use Bake in Materials"
    bl_options = {"REGISTER", "UNDO"}

    mode: bpy.props.EnumProperty(name="Mode", items=MODES, default="PREVIEW",
                                 description="What the materials do with the bake")
    encoding: bpy.props.EnumProperty(name="Encoding", items=ENCODINGS, default="CLAMPED",
                                     description="How Light × Albedo's Goral Export attribute (glTF's COLOR_0) "
                                                 "holds the light, with the Radiosity panel's Exposure applied")

    def execute(self, context):
        from . import job

        with job.own_writes():            # Goral's own edit: not one Changed Only or Re-solve should see
            found = hook_up(context.scene, self.mode, self.encoding, context.scene.goral.exposure)
        _report(self, found, self.mode, self.encoding)
        return {"FINISHED"} if found["hooked"] else {"CANCELLED"}


class GORAL_OT_unhook(bpy.types.Operator):
    """Take the bake out of every material it was hooked into, restoring the links they had"""

    bl_idname = "goral.unhook"
    bl_label = "Stop Using Bake in Materials"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from . import job

        with job.own_writes():
            count = unhook_all()
        self.report({"INFO"} if count else {"WARNING"},
                    f"the bake is out of {count} materials, restored as they were" if count
                    else "no material uses the bake")
        return {"FINISHED"} if count else {"CANCELLED"}


classes = (GORAL_OT_hook_up, GORAL_OT_unhook)
register, unregister = bpy.utils.register_classes_factory(classes)
