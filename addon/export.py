"""The evaluated Blender scene to Goral's core arrays: meshes, materials, lights, world."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import bpy
import numpy as np

from ..core import images
from ..core.errors import SceneError, name_list
from ..core.scene import Scene
from . import cycles_colours
from .evaluation import as_rendered
from .lights import export_lights, export_sky, hidden_from_render
from .materials import MaterialReader, image_pixels
from .missing import check_libraries, drivers_not_run, drivers_warning

GEOMETRY_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META"}


@dataclass
class ExportedObject:
    """One baked object (or instance) and where its faces and corners sit in the scene arrays.

    Attributes
    ----------
    key : report name, ``OBJECT`` or ``INSTANCER/OBJECT``
    original : the user's object (write-back target), None for instances
    faces, corners : ranges into the scene's faces and corners
    loop_of_corner : (c_obj,) int64, evaluated-mesh loop index of each exported corner
    evaluated_positions : (v_eval, 3) local vertex positions of the evaluated mesh
    evaluated_corner_vertex : (c_obj,) evaluated vertex of each exported corner
    evaluated_polygons : polygon count of the evaluated mesh
    source : the object to hide when baked copies replace it (the instancer for instances)
    materials : the object's materials by slot; material_index : (f_obj,) slot of each face
    """

    key: str
    original: bpy.types.Object | None
    faces: range
    corners: range
    loop_of_corner: np.ndarray
    evaluated_positions: np.ndarray
    evaluated_corner_vertex: np.ndarray
    evaluated_polygons: int
    source: bpy.types.Object | None = None
    materials: list = field(default_factory=list)
    material_index: np.ndarray | None = None


@dataclass
class Export:
    scene: Scene
    objects: list[ExportedObject]
    warnings: list[str] = field(default_factory=list)


def export_scene(scene: bpy.types.Scene, depsgraph: bpy.types.Depsgraph | None = None) -> Export:
    """Everything a bake needs from Blender, with every corner mapped back to its loop:
    the scene as its render evaluates it (``evaluation.as_rendered``), or as ``depsgraph``
    evaluates it when one is given."""
    if depsgraph is None:
        return as_rendered(scene, lambda evaluated: read_scene(scene, evaluated)).finish()
    return read_scene(scene, depsgraph).finish()


@dataclass
class Reading:
    """A scene read from its depsgraph, before Cycles evaluates the node set-ups Goral
    does not read itself (which needs a render of its own, so comes after the reading)."""

    parts: list
    objects: list[ExportedObject]
    lamps: object
    emitters: object
    sky: np.ndarray
    textures: list
    layers: tuple
    sampling: list
    pending: list
    warnings: list[str]

    def finish(self) -> Export:
        try:
            _apply_cycles_colours(self.pending, self.textures, self.sampling, self.warnings)
        finally:
            cycles_colours.discard([item for _, item in self.pending])
        for part in self.parts:
            part.pop("samplings")
        scene = _join(self.parts, self.lamps, self.emitters, self.sky, self.textures, self.layers,
                      tuple(self.sampling))
        return Export(replace(scene, object_names=tuple(o.key for o in self.objects)), self.objects, self.warnings)


def read_scene(scene: bpy.types.Scene, depsgraph: bpy.types.Depsgraph) -> Reading:
    """The arrays of every object, light and the world as ``depsgraph`` evaluates them;
    ``Reading.finish`` makes the Export (the copies Cycles evaluates are removed there, or
    here if the reading fails)."""
    warnings: list[str] = []
    reader = MaterialReader()
    texture_index: dict[str, int] = {}
    textures: list[np.ndarray] = []
    layer_index: dict = {}
    sampling: list[tuple] = []
    config = images.find_config()
    pending: list[tuple[dict, cycles_colours.Pending]] = []
    dark: list[str] = []                  # lights that give nothing, and why
    check_libraries()
    try:
        parts, objects, faceless = _export_objects(depsgraph, reader, textures, texture_index, layer_index,
                                                   sampling, config, pending)
        if not parts:
            raise SceneError(_nothing_to_bake(scene, faceless))
        warnings += reader.warnings()
        lamps, emitters = export_lights(depsgraph, dark)
        sky = export_sky(scene, warnings, dark)
        not_run = drivers_not_run()
        if not_run:
            dark.append(drivers_warning(not_run))
        if dark and not _lit(parts, lamps, emitters, sky):
            raise SceneError(f"nothing lights the scene: {'; '.join(dark)}")
        warnings += dark
        if _world_only(parts, lamps, emitters, sky, pending) and np.max(sky) < DIM_SKY:
            warnings.append(f"only the world (Background colour × strength, {np.round(sky, 3).tolist()} in "
                            f"world {scene.world.name!r}) lights the scene: no lamp, area light or emissive "
                            "material, so the bake is as dim as that sky; add a light, or raise the world's "
                            "Strength")
    except BaseException:
        cycles_colours.discard([item for _, item in pending])
        raise
    return Reading(parts, objects, lamps, emitters, sky, textures, tuple(layer_index), sampling, pending, warnings)


def _nothing_to_bake(scene, faceless: list[str]) -> str:
    if faceless:
        verb = "has" if len(faceless) == 1 else "have"
        return (f"nothing to bake: {name_list(map(repr, faceless))} {verb} no faces, only "
                "loose edges or vertices (Cycles renders none of them): fill faces (Edit Mode > Face > Fill), "
                "or give them a Skin or Solidify modifier")
    return (f"scene {scene.name!r} has no mesh enabled for render: add one, or enable rendering of the hidden "
            "ones (Disable in Renders, in the Outliner)")


# A sky of less radiance than this lighting a scene alone is worth a word: Blender's
# default world (grey 0.05, strength 1) gives a floor of about 0.03, which looks like a
# failed bake; a bright sky meant as the only light (an outdoor scene) is not.
DIM_SKY = 0.2


def _world_only(parts: list[dict], lamps, emitters, sky, pending) -> bool:
    """Whether the world's sky is all that gives light (Cycles-evaluated emission may give more)."""
    return bool(np.max(sky) > 0 and not any(item.emission for _, item in pending)
                and not _lit(parts, lamps, emitters, np.zeros(3)))


def _lit(parts: list[dict], lamps, emitters, sky) -> bool:
    """Whether anything exported gives light (core checks it again, in general words)."""
    return bool(any(part["emission"].max(initial=0.0) > 0 for part in parts)
                or len(lamps) and lamps.power.max() > 0
                or len(emitters) and emitters.radiance.max() > 0 or np.max(sky) > 0)


def _export_objects(depsgraph, reader, textures, texture_index, layer_index, sampling, config, pending):
    """The arrays of every object (and instance) rendered, with their report records, and
    the names of the rendered objects with no faces; appends to ``pending`` the objects
    whose colours Cycles is to evaluate."""
    parts, objects, faceless = [], [], []
    keys: dict[str, int] = {}
    face_offset = corner_offset = surface_offset = 0
    for instance in depsgraph.object_instances:
        obj = instance.object
        if obj.type not in GEOMETRY_TYPES or hidden_from_render(instance):
            continue
        original = None if instance.is_instance else obj.original
        if original is not None and (original.library is not None or original.data.library is not None):
            raise SceneError(f"object {original.name!r} uses a library-linked mesh, which cannot be "
                             "written: make it local (Object > Relations > Make Local) or exclude it")
        mesh = obj.to_mesh()
        try:
            part = _mesh_arrays(mesh, np.array(instance.matrix_world, float), obj, reader)
        finally:
            obj.to_mesh_clear()
        if part is None:
            faceless.append(obj.name)
            continue
        surfaces = part.pop("surfaces")
        if any(s.cycles_colour is not None or s.cycles_emission for s in surfaces):
            pending.append((part, _pending(obj, instance, part, surfaces, depsgraph)))
        for image in part.pop("images"):
            if image.name not in texture_index:
                texture_index[image.name] = len(textures)
                textures.append(image_pixels(image, config))
                sampling.append(part["samplings"][image.name])
        slot_texture = np.array([texture_index[name] if name else -1 for name in part.pop("slot_textures")],
                                np.int64)
        slot_layer = np.full(len(slot_texture), -1, np.int64)
        used, first = np.unique(part["material_index"], return_index=True)
        layers = part.pop("slot_layers")
        for slot in used[np.argsort(first)]:              # numbered in the order faces meet them
            if layers[slot] is not None:
                slot_layer[slot] = layer_index.setdefault(layers[slot], len(layer_index))
        part["face_texture"] = slot_texture[part["material_index"]]
        part["face_layer"] = slot_layer[part["material_index"]]
        f, c = len(part["rho"]), len(part["corner_vertices"])
        key = f"{instance.parent.name}/{obj.name}" if instance.is_instance and instance.parent else obj.name
        # Instances of one object by one instancer (Geometry Nodes' points) share that name: number them.
        keys[key] = keys.get(key, 0) + 1
        key = key if keys[key] == 1 else f"{key} {keys[key]}"
        objects.append(ExportedObject(key, original, range(face_offset, face_offset + f),
                                      range(corner_offset, corner_offset + c), part.pop("loop_of_corner"),
                                      part.pop("local_positions"), part.pop("corner_vertex_local"),
                                      part.pop("polygon_count"),
                                      instance.parent.original if instance.is_instance else obj.original,
                                      [slot.material.original if slot.material else None
                                       for slot in obj.material_slots],
                                      part.pop("material_index")))
        part["surface"] = part["surface"] + surface_offset
        part["object_id"] = np.full(f, len(objects) - 1, np.int64)
        surface_offset = int(part["surface"].max(initial=-1)) + 1
        face_offset, corner_offset = face_offset + f, corner_offset + c
        parts.append(part)
    return parts, objects, faceless


def _pending(obj, instance, part: dict, surfaces: list, depsgraph) -> cycles_colours.Pending:
    """What Cycles needs to evaluate an object's node-driven colours: a copy of its
    evaluated mesh (the same loops as the export), where it stands, its materials."""
    mesh = bpy.data.meshes.new_from_object(obj, preserve_all_data_layers=True, depsgraph=depsgraph)
    return cycles_colours.Pending(
        mesh=mesh, matrix=np.array(instance.matrix_world, float),
        materials=[slot.material.original if slot.material else None for slot in obj.material_slots],
        colour={slot: s.cycles_colour for slot, s in enumerate(surfaces) if s.cycles_colour is not None},
        emission={slot for slot, s in enumerate(surfaces) if s.cycles_emission},
        points=part["vertices"][part["corner_vertices"]], face_starts=part["face_starts"],
        loop_of_corner=part["loop_of_corner"], face_slot=part["material_index"])


def _apply_cycles_colours(pending, textures: list, sampling: list, warnings: list[str]) -> None:
    """Bakes the pending colours with Cycles and puts them in their objects' arrays: the
    light map as the albedo texture of the faces it covers, the emission per face."""
    if not pending:
        return
    try:
        baked = cycles_colours.evaluate([item for _, item in pending])
    except RuntimeError as error:
        names = sorted({m.name for _, item in pending for m in item.materials if m is not None})
        warnings.append(f"Cycles could not evaluate the node set-ups of {name_list(names)} ({error}); "
                        "baked with their viewport colours instead")
        return
    for (part, item), result in zip(pending, baked):
        colour_faces = np.isin(item.face_slot, sorted(item.colour))
        if result.albedo is not None and colour_faces.any():
            part["face_texture"][colour_faces] = len(textures)
            textures.append(np.clip(result.albedo, 0.0, 1.0).astype(np.float32))
            sampling.append(cycles_colours.SAMPLING)
            corners = np.repeat(colour_faces, np.diff(item.face_starts))
            part["uv"][corners] = result.uv[corners]
        emitting = np.isin(item.face_slot, sorted(item.emission))
        part["emission"][emitting] = result.emission[emitting]


def _mesh_arrays(mesh, matrix: np.ndarray, obj, reader: MaterialReader) -> dict | None:
    """Bulk arrays of one evaluated mesh in world space, corners re-wound under mirroring."""
    v, p, loops = len(mesh.vertices), len(mesh.polygons), len(mesh.loops)
    if p == 0:
        return None
    local = _get(mesh.vertices, "co", v * 3, np.float64).reshape(v, 3)
    starts = _get(mesh.polygons, "loop_start", p, np.int64)
    totals = _get(mesh.polygons, "loop_total", p, np.int64)
    if totals.max() > MAX_FACE_CORNERS:
        raise SceneError(f"object {obj.name!r} has a face of {int(totals.max()):,} corners, more than the "
                         f"{MAX_FACE_CORNERS:,} Goral bakes: triangulate it (Face > Triangulate Faces) or cut it up")
    loop_vertex = _get(mesh.loops, "vertex_index", loops, np.int64)
    loop_of_corner = _polygon_order(starts, totals, mirrored=np.linalg.det(matrix[:3, :3]) < 0)
    material_index = _get(mesh.polygons, "material_index", p, np.int64)
    surfaces = [reader.read(slot.material) for slot in obj.material_slots] or [reader.read(None)]
    material_index = np.clip(material_index, 0, len(surfaces) - 1)
    uv = np.zeros((loops, 2))
    names = []
    for slot in range(len(surfaces)):
        texture = surfaces[slot].texture
        names.append(texture.name if texture is not None else "")
        layer = _uv_layer(mesh, surfaces[slot].uv_map) if texture is not None else None
        if layer is not None:
            chosen = np.flatnonzero(np.repeat(material_index == slot, totals))
            all_uv = _get(layer.uv, "vector", loops * 2, np.float64).reshape(loops, 2)
            uv[chosen] = all_uv[chosen]
    world = local @ matrix[:3, :3].T + matrix[:3, 3]
    _check_surfaces(obj, world, surfaces)
    # Per-slot tables, looked up per face: no Python loop over the faces.
    slot_rho = np.array([s.rho for s in surfaces], float).reshape(-1, 3)
    slot_emission = np.array([s.emission for s in surfaces], float).reshape(-1, 3)
    slot_two_sided = np.array([s.two_sided for s in surfaces], bool)
    slot_painted = np.array([s.painted is not None for s in surfaces], bool)
    colour = np.zeros((loops, 3))
    for slot, surface in enumerate(surfaces):
        if surface.painted is not None:
            chosen = np.flatnonzero(np.repeat(material_index == slot, totals))
            colour[chosen] = _corner_colours(mesh, surface.painted, loop_vertex, obj)[chosen]
    return {
        "vertices": world, "corner_vertices": loop_vertex[loop_of_corner],
        "face_starts": np.concatenate([[0], np.cumsum(totals)]),
        "rho": slot_rho[material_index], "emission": slot_emission[material_index],
        "surface": _smooth_surfaces(mesh, p, loops, totals),
        "two_sided": slot_two_sided[material_index],
        "uv": uv[loop_of_corner],
        "slot_textures": names, "slot_layers": [s.layer for s in surfaces],
        "face_painted": slot_painted[material_index], "corner_colour": colour[loop_of_corner],
        "images": [s.texture for s in surfaces if s.texture is not None],
        "samplings": {s.texture.name: s.sampling for s in surfaces if s.texture is not None},
        "loop_of_corner": loop_of_corner, "local_positions": local,
        "corner_vertex_local": loop_vertex[loop_of_corner], "polygon_count": p,
        "material_index": material_index, "surfaces": surfaces,
    }


# Faces beyond this many corners are refused: splitting one into patches costs time and
# memory that grow faster than its corners (a face of a million took all of 24 GiB).
MAX_FACE_CORNERS = 10_000
# Scene units from the origin beyond which a vertex is refused: Embree works in float32,
# whose steps there (about 0.06) would be coarser than many objects.
MAX_COORDINATE = 1e6


def _check_surfaces(obj, world: np.ndarray, surfaces: list) -> None:
    """An object's bad values, named with the object (and material) and what to do."""
    if not np.isfinite(world).all():
        raise SceneError(f"object {obj.name!r} has vertices with NaN or infinite coordinates: fix or delete them "
                         "(Mesh > Clean Up), or exclude the object from render")
    far = float(np.abs(world).max(initial=0.0))
    if far > MAX_COORDINATE:
        raise SceneError(f"object {obj.name!r} has vertices {far:.3g} units from the origin, beyond the "
                         f"{MAX_COORDINATE:.0e} Goral bakes to float32 precision: move the scene nearer the "
                         "origin, or apply a smaller scale")
    for slot, surface in enumerate(surfaces):
        name = obj.material_slots[slot].material.name if slot < len(obj.material_slots) and \
            obj.material_slots[slot].material is not None else "(none)"
        rho, emission = np.asarray(surface.rho, float), np.asarray(surface.emission, float)
        if not (np.isfinite(rho).all() and (rho >= 0).all() and (rho <= 1).all()):
            raise SceneError(f"material {name!r} of object {obj.name!r} reflects {np.round(rho, 3).tolist()}: "
                             "give it a Base Color with every channel between 0 and 1")
        if not (np.isfinite(emission).all() and (emission >= 0).all()):
            raise SceneError(f"material {name!r} of object {obj.name!r} emits {np.round(emission, 3).tolist()}: "
                             "give it an Emission Strength and Color of 0 or more")


def _polygon_order(starts: np.ndarray, totals: np.ndarray, mirrored: bool) -> np.ndarray:
    """Loop index of each exported corner; a mirrored object's faces are wound backwards so
    their normals still point out, as Blender shows them."""
    face = np.repeat(np.arange(len(starts)), totals)
    within = np.arange(totals.sum()) - np.repeat(np.cumsum(totals) - totals, totals)
    if mirrored:
        within = np.where(within == 0, 0, np.repeat(totals, totals) - within)
    return starts[face] + within


# Flat faces whose normals differ by less than this (1 − cos) are one plane.
COPLANAR = 1e-6


def _smooth_surfaces(mesh, p: int, loops: int, totals: np.ndarray) -> np.ndarray:
    """Surface id per face: smooth faces joined across edges that are not sharp, and flat
    faces joined to flat neighbours in the same plane (a flat-shaded wall cut into faces
    is one surface: its corners share the light, as they share one normal)."""
    smooth = _get(mesh.polygons, "use_smooth", p, bool)
    normals = _get(mesh.polygons, "normal", 3 * p, np.float64).reshape(p, 3)
    edges = len(mesh.edges)
    sharp = np.zeros(edges, bool)
    if "sharp_edge" in mesh.attributes:
        mesh.attributes["sharp_edge"].data.foreach_get("value", sharp)
    loop_edge = _get(mesh.loops, "edge_index", loops, np.int64)
    face_of_loop = np.repeat(np.arange(p), totals)
    order = np.argsort(loop_edge, kind="stable")
    edge_sorted, face_sorted = loop_edge[order], face_of_loop[order]
    same = edge_sorted[1:] == edge_sorted[:-1]
    a, b, edge = face_sorted[:-1][same], face_sorted[1:][same], edge_sorted[1:][same]
    coplanar = ~smooth[a] & ~smooth[b] & (np.einsum("kd,kd->k", normals[a], normals[b]) > 1 - COPLANAR)
    join = ((smooth[a] & smooth[b]) | coplanar) & ~sharp[edge]
    return _components(p, a[join], b[join])


def _components(count: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Connected components of a graph given by edge lists, labels 0..k-1 (min-label propagation)."""
    label = np.arange(count)
    while True:
        low = np.minimum(label[a], label[b])
        before = label.copy()
        np.minimum.at(label, a, low)
        np.minimum.at(label, b, low)
        label = label[label]
        if np.array_equal(label, before):
            break
    return np.unique(label, return_inverse=True)[1].astype(np.int64)


def _corner_colours(mesh, name: str, loop_vertex: np.ndarray, obj) -> np.ndarray:
    """A Color Attribute's linear colour at every loop, (loops, 3): the named one, or the
    mesh's render colour attribute (""). A missing one stops the bake, naming the fix."""
    attributes = mesh.color_attributes
    found = attributes.get(name) if name else (attributes[attributes.render_color_index]
                                               if 0 <= attributes.render_color_index < len(attributes) else None)
    if found is None:
        raise SceneError(f"object {obj.name!r}: its material reads the Color Attribute "
                         f"{name or '(render default)'!r}, which the mesh does not have: "
                         "paint it, or name an existing attribute in the Color Attribute node")
    values = np.empty(len(found.data) * 4, np.float64)
    found.data.foreach_get("color", values)
    rgb = np.clip(values.reshape(-1, 4)[:, :3], 0.0, 1.0)
    return rgb if found.domain == "CORNER" else rgb[loop_vertex]


def _uv_layer(mesh, name: str):
    if name and name in mesh.uv_layers:
        return mesh.uv_layers[name]
    for layer in mesh.uv_layers:
        if layer.active_render:
            return layer
    return mesh.uv_layers.active


def _get(collection, attribute: str, size: int, dtype) -> np.ndarray:
    values = np.empty(size, dtype)
    collection.foreach_get(attribute, values)
    return values


def _join(parts: list[dict], lamps, emitters, sky, textures, layers, sampling) -> Scene:
    vertex_offsets = np.cumsum([0] + [len(p["vertices"]) for p in parts])[:-1]
    corner_offsets = np.cumsum([0] + [len(p["corner_vertices"]) for p in parts])[:-1]
    return Scene(
        vertices=np.concatenate([p["vertices"] for p in parts]),
        face_starts=np.concatenate([[0]] + [p["face_starts"][1:] + o for p, o in zip(parts, corner_offsets)]),
        corner_vertices=np.concatenate([p["corner_vertices"] + o for p, o in zip(parts, vertex_offsets)]),
        rho=np.concatenate([p["rho"] for p in parts]),
        emission=np.concatenate([p["emission"] for p in parts]),
        surface=np.concatenate([p["surface"] for p in parts]),
        two_sided=np.concatenate([p["two_sided"] for p in parts]),
        lamps=lamps, area_emitters=emitters, sky=sky,
        object_id=np.concatenate([p["object_id"] for p in parts]),
        uv=np.concatenate([p["uv"] for p in parts]),
        face_texture=np.concatenate([p["face_texture"] for p in parts]),
        textures=tuple(textures),
        texture_sampling=sampling,
        face_layer=np.concatenate([p["face_layer"] for p in parts]),
        layers=layers,
        corner_colour=np.concatenate([p["corner_colour"] for p in parts]),
        face_painted=np.concatenate([p["face_painted"] for p in parts]),
    )
