"""Cycles' side of Goral's scene tests: a faithful, deterministic reference render.

Goral's scene tests build (or load) a Blender scene, bake it with Goral, and
compare the result with what Cycles itself renders for the same scene. This
module is the Cycles half, shared by those tests:

- ``configure_reference(scene, ...)`` sets the scene up for an unbiased,
  repeatable render of diffuse global illumination (no denoiser, no adaptive
  sampling, no clamping, box pixel filter, many diffuse bounces, fixed seed);
- ``render_passes(scene)`` renders the scene camera to a multilayer EXR (Combined
  and Object Index passes) and returns linear radiance, object indices and the
  index → object-name map;
- ``per_object_mean`` and ``block_means`` reduce images to numbers worth comparing;
- ``emission_override(scene)`` makes Cycles render a baked colour attribute
  directly (every surface an emitter of its baked radiance).

Importing it from a test in this folder: tests run with ``--import-mode=importlib``,
which leaves ``sys.path`` alone, so a test module puts its own folder on the path
first::

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import cycles_reference as cr

Units and behaviours measured with bpy 5.0.1 are in test_cycles_reference.py and
/work/shared/CYCLES_UNITS.md.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

import bpy
import numpy as np
import OpenImageIO as oiio

# Diffuse bounces for the reference. Cycles counts bounces *after* the first hit:
# with b diffuse bounces a camera path gathers emission over b + 2 vertices
# (direct light at the last one), so a furnace of albedo ρ reaches
# (1 − ρ^(b+2)) / (1 − ρ) of its limit 1 / (1 − ρ). 64 leaves 0.9^66 ≈ 1e-3 at ρ = 0.9.
DEFAULT_BOUNCES = 64

# The ways Blender 5.0 (and older) name the Object Index pass's channel in a multilayer EXR.
_INDEX_PASS_NAMES = ("Object Index", "IndexOB")
_COMBINED_PASS_NAMES = ("Combined",)


def configure_reference(scene: bpy.types.Scene, samples: int = 64, resolution=None,
                        bounces: int = DEFAULT_BOUNCES, *, glossy_bounces: int = 0,
                        seed: int = 0) -> bpy.types.Scene:
    """Set ``scene`` up for a faithful, deterministic Cycles render of diffuse GI.

    ``resolution`` is None (keep the scene's size and percentage), an int (square)
    or ``(width, height)``, each at least 4 (Blender's minimum); given, the
    percentage is set to 100. ``bounces`` is both
    Cycles' total and diffuse bounce limit; glossy bounces default to 0, since the
    reference is of diffuse transport only, and transmission and volume bounces are 0.
    Returns the scene.
    """
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"

    # Sampling: a fixed number of samples per pixel, the same every run.
    cycles.samples = int(samples)
    cycles.use_adaptive_sampling = False
    cycles.use_layer_samples = "IGNORE"       # no per-view-layer sample counts
    cycles.use_sample_subset = False
    cycles.time_limit = 0.0
    cycles.seed = int(seed)
    cycles.use_animated_seed = False
    cycles.sample_offset = 0
    cycles.use_denoising = False
    cycles.use_guiding = False
    cycles.use_fast_gi = False
    cycles.scrambling_distance = 1.0          # 1 = no correlation between pixels
    cycles.auto_scrambling_distance = False
    # 0 never skips a light sample (Cycles' default 0.01 roulettes dim lights).
    cycles.light_sampling_threshold = 0.0
    cycles.direct_light_sampling_type = "MULTIPLE_IMPORTANCE_SAMPLING"

    # Each sample lands in its own pixel, with equal weight.
    cycles.pixel_filter_type = "BOX"
    cycles.filter_width = 1.0

    # Light paths: many diffuse bounces, nothing clamped or blurred.
    cycles.max_bounces = int(max(bounces, glossy_bounces))
    cycles.diffuse_bounces = int(bounces)
    cycles.glossy_bounces = int(glossy_bounces)
    cycles.transmission_bounces = 0
    cycles.volume_bounces = 0
    cycles.min_light_bounces = 0
    cycles.min_transparent_bounces = 0
    cycles.sample_clamp_direct = 0.0
    cycles.sample_clamp_indirect = 0.0        # Cycles' default 10 biases bright indirect paths
    cycles.blur_glossy = 0.0
    cycles.caustics_reflective = True
    cycles.caustics_refractive = True

    # Film and colour: `film_exposure` is a *linear* multiplier (default 1; 0 renders
    # black), the view exposure is in stops. Neither view transform nor look touches
    # a float EXR, but "Standard" keeps any display image honest.
    cycles.film_exposure = 1.0
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    scene.view_settings.use_curve_mapping = False
    scene.view_settings.use_white_balance = False

    # Nothing between the render and the file.
    scene.render.use_persistent_data = False
    scene.render.threads_mode = "AUTO"
    scene.render.use_motion_blur = False
    scene.render.use_border = False
    scene.render.use_simplify = False
    scene.render.use_compositing = False
    scene.render.use_sequencer = False

    _sample_emitters_as_lights()

    if resolution is not None:
        width, height = (resolution, resolution) if np.ndim(resolution) == 0 else resolution
        if min(width, height) < 4:
            raise ValueError(f"Blender renders at least 4×4 pixels (it would silently clamp {width}×{height})")
        scene.render.resolution_x = int(width)
        scene.render.resolution_y = int(height)
        scene.render.resolution_percentage = 100
    return scene


def _sample_emitters_as_lights() -> None:
    """Every emissive material sampled as a light from both sides.

    Cycles' Auto emission sampling leaves a dim emitter out of light sampling, so that only
    the paths that happen to hit it find it: the 30 m lamp box (its lamp's radiance 1/100
    of the 3 m box's, for the same power) rendered 36 % off per pixel at 256 samples under
    Auto in 2.9 s, 11 % with the lamp sampled in 7.3 s, as long as the 3 m box takes (both
    against an Auto reference, itself noisy; bench/blotches.py's scenes). What the render
    converges to is the same; only its noise is not."""
    for material in bpy.data.materials:
        if material.node_tree is not None and any(_emits(node) for node in material.node_tree.nodes):
            material.cycles.emission_sampling = "FRONT_BACK"


def _emits(node) -> bool:
    if node.type == "EMISSION":
        return True
    strength = node.inputs.get("Emission Strength") if node.type == "BSDF_PRINCIPLED" else None
    return strength is not None and (strength.is_linked or strength.default_value > 0.0)


def corner_colours(obj: bpy.types.Object, attribute: str) -> np.ndarray:
    """(corners, 3) float64 RGB of a mesh object's colour attribute."""
    data = obj.data.color_attributes[attribute].data
    values = np.empty(len(data) * 4, np.float32)
    data.foreach_get("color", values)
    return values.reshape(-1, 4)[:, :3].astype(np.float64)


def vertex_bake(scene: bpy.types.Scene, samples: int, seed: int, pass_filter: set[str],
                threads: int | None = None) -> dict[str, np.ndarray]:
    """Cycles' own DIFFUSE bake of ``pass_filter`` to a new ``Cycles Bake`` corner attribute on
    every mesh of ``scene`` at once, set up as ``configure_reference`` does: {name: (c, 3)}.
    DIRECT + INDIRECT is light without colour (E/π), with COLOR the outgoing diffuse radiance."""
    configure_reference(scene, samples=samples, seed=seed)
    if threads is not None:
        scene.render.threads_mode, scene.render.threads = "FIXED", threads
    scene.render.bake.target = "VERTEX_COLORS"
    meshes = [o for o in scene.objects if o.type == "MESH"]
    for obj in meshes:
        attributes = obj.data.color_attributes
        attributes.active_color = attributes.new("Cycles Bake", "FLOAT_COLOR", "CORNER")
        obj.select_set(True)
    bpy.context.view_layer.objects.active = meshes[0]
    done = bpy.ops.object.bake(type="DIFFUSE", pass_filter=set(pass_filter), target="VERTEX_COLORS")
    if done != {"FINISHED"}:
        raise RuntimeError(f"Cycles' vertex bake returned {done}")
    return {obj.name: corner_colours(obj, "Cycles Bake") for obj in meshes}


def _render_layer(scene: bpy.types.Scene, name: str | None) -> bpy.types.ViewLayer:
    if name is not None:
        return scene.view_layers[name]
    for layer in scene.view_layers:
        if layer.use:
            return layer
    raise ValueError(f"scene {scene.name!r} has no view layer enabled for rendering")


def assign_pass_indices(scene: bpy.types.Scene, view_layer: str | None = None) -> dict[int, str]:
    """Give every mesh object the scene can render a unique ``pass_index`` 1..N, by name.

    Objects are the scene's own, those its collection instances bring in (the instanced
    collection need not be linked to the scene), recursively, and those the view
    layer's evaluated depsgraph instances (geometry nodes, particles), when it has
    been evaluated. Every other object (instancing empties, curves, ...) gets 0.
    Returns ``{pass_index: object name}``.
    """
    found, stack = {}, list(scene.objects)
    while stack:
        obj = stack.pop()
        if obj.name in found:
            continue
        found[obj.name] = obj
        if obj.instance_type == "COLLECTION" and obj.instance_collection is not None:
            stack.extend(obj.instance_collection.all_objects)
    depsgraph = _render_layer(scene, view_layer).depsgraph   # None for a never-evaluated layer
    if depsgraph is not None:
        depsgraph.update()
        for instance in depsgraph.object_instances:
            original = instance.object.original
            if original is not None and original.name in bpy.data.objects:   # not made on the fly
                found.setdefault(original.name, bpy.data.objects[original.name])
    meshes = sorted(name for name, obj in found.items() if obj.type == "MESH")
    for name, obj in found.items():
        if obj.type != "MESH":
            obj.pass_index = 0
    names = {}
    for index, name in enumerate(meshes, start=1):
        found[name].pass_index = index
        names[index] = name
    return names


def _read_multilayer(path: str, layer: str) -> dict[str, np.ndarray]:
    """Every channel ``<layer>.<pass>.<channel>`` of a (multi-part) EXR, as (h, w) float32."""
    image = oiio.ImageInput.open(path)
    if image is None:
        raise OSError(f"cannot open {path}: {oiio.geterror()}")
    channels = {}
    try:
        subimage = 0
        while image.seek_subimage(subimage, 0):
            spec = image.spec()
            pixels = image.read_image(format="float")
            if pixels is None:
                raise OSError(f"cannot read {path}: {image.geterror()}")
            pixels = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
            for k, name in enumerate(spec.channelnames):
                if name.startswith(layer + "."):
                    channels[name[len(layer) + 1:]] = pixels[..., k]
            subimage += 1
    finally:
        image.close()
    return channels


def _find_pass(channels: dict, passes, components: str) -> np.ndarray:
    for name in passes:
        keys = [f"{name}.{c}" for c in components]
        if all(k in channels for k in keys):
            return np.stack([channels[k] for k in keys], axis=-1)
    raise KeyError(f"none of the passes {passes} with channels {components!r} in {sorted(channels)}")


def render_passes(scene: bpy.types.Scene, path: str | os.PathLike | None = None,
                  view_layer: str | None = None) -> dict:
    """Render the scene camera (Combined + Object Index) to a multilayer EXR and read it back.

    Returns ``{"radiance": (h, w, 3) float32 linear RGB, "alpha": (h, w) float32,
    "object_index": (h, w) int32, "names": {pass_index: object name}, "path": str | None}``
    with row 0 at the top of the image. Before rendering, each mesh object gets a
    unique ``pass_index`` (see ``assign_pass_indices``); afterwards the objects'
    previous indices and the scene's output settings are restored.

    Object Index semantics (measured, bpy 5.0.1): background pixels are 0; a pixel
    holds the index of an object one of its samples hit (not a coverage blend), so
    edge pixels are labelled with one of the objects they mix; erode masks
    (``per_object_mean``) before averaging. For a collection instance Cycles reports
    the *instanced* object's ``pass_index`` (the instancing empty's is ignored), so
    all instances of one mesh share one index and cannot be told apart.

    ``view_layer`` names the layer to render (default: the first enabled one); the
    others are disabled for the render and re-enabled after. ``path``, if given, is
    where the EXR is written (and kept; ".exr" is added); otherwise a temporary file
    is used and deleted. The render runs in this process, on the CPU.
    """
    layer = _render_layer(scene, view_layer)
    render, settings = scene.render, scene.render.image_settings
    saved_output = dict(filepath=render.filepath, use_file_extension=render.use_file_extension)
    saved_format = {k: getattr(settings, k) for k in
                    ("media_type", "file_format", "color_depth", "color_mode", "exr_codec")}
    saved_pass = layer.use_pass_object_index
    saved_indices = {obj.name: obj.pass_index for obj in bpy.data.objects}
    saved_use = {other.name: other.use for other in scene.view_layers}
    workdir = None
    if path is None:
        workdir = tempfile.mkdtemp(prefix="goral_cycles_")
        target = Path(workdir, "reference.exr")
    else:
        target = Path(path).with_suffix(".exr").resolve()
        target.parent.mkdir(parents=True, exist_ok=True)
    try:
        names = assign_pass_indices(scene, layer.name)
        layer.use_pass_combined = True
        layer.use_pass_object_index = True
        settings.media_type = "MULTI_LAYER_IMAGE"       # Blender 5.0: before file_format
        settings.file_format = "OPEN_EXR_MULTILAYER"
        settings.color_depth = "32"
        settings.exr_codec = "ZIP"                      # lossless
        render.use_file_extension = True
        render.filepath = str(target)
        if target.exists():
            target.unlink()
        # Only this layer renders (render(layer=...) cannot write the multilayer file
        # of a scene with several layers: "Each part should have a unique name").
        for other in scene.view_layers:
            other.use = other == layer
        bpy.ops.render.render(write_still=True, scene=scene.name)
        if not target.exists():
            raise RuntimeError(f"Cycles wrote no {target} (camera: {scene.camera!r})")
        channels = _read_multilayer(str(target), layer.name)
    finally:
        for key, value in saved_format.items():
            setattr(settings, key, value)
        for key, value in saved_output.items():
            setattr(render, key, value)
        layer.use_pass_object_index = saved_pass
        for name, use in saved_use.items():
            scene.view_layers[name].use = use
        for name, index in saved_indices.items():
            if name in bpy.data.objects:
                bpy.data.objects[name].pass_index = index
        if workdir is not None:
            shutil.rmtree(workdir, ignore_errors=True)
    rgba = _find_pass(channels, _COMBINED_PASS_NAMES, "RGBA")
    index = _find_pass(channels, _INDEX_PASS_NAMES, "X")[..., 0]
    return {
        "radiance": np.ascontiguousarray(rgba[..., :3], dtype=np.float32),
        "alpha": np.ascontiguousarray(rgba[..., 3], dtype=np.float32),
        "object_index": np.rint(index).astype(np.int32),
        "names": names,
        "path": None if workdir is not None else str(target),
    }


def interior_mask(object_index: np.ndarray, index: int, erode: int = 1) -> np.ndarray:
    """Pixels of ``index`` whose whole (2·erode+1)² neighbourhood is ``index`` too.

    The image border is not an object border: outside pixels count as their
    nearest pixel inside.
    """
    mask = np.asarray(object_index) == index
    if erode <= 0:
        return mask
    padded = np.pad(mask, erode, mode="edge")
    h, w = mask.shape
    out = np.ones_like(mask)
    for dy in range(2 * erode + 1):
        for dx in range(2 * erode + 1):
            out &= padded[dy:dy + h, dx:dx + w]
    return out


def per_object_mean(radiance: np.ndarray, object_index: np.ndarray, names: dict,
                    erode: int = 1) -> dict[str, list[float]]:
    """Mean radiance ``[r, g, b]`` over each object's interior pixels, keyed by object name.

    ``names`` maps pass index → name (``render_passes(...)["names"]``). A pixel
    counts when its whole (2·erode+1)² neighbourhood shows the same object, which
    drops anti-aliased edge pixels mixing objects. Objects left without a pixel
    are absent from the result.
    """
    radiance = np.asarray(radiance, dtype=np.float64)
    result = {}
    for index, name in names.items():
        mask = interior_mask(object_index, index, erode)
        if mask.any():
            result[name] = [float(v) for v in radiance[mask].mean(axis=0)]
    return result


def block_means(image: np.ndarray, block: int = 8) -> np.ndarray:
    """Means over ``block``×``block`` pixel blocks: (h, w, ...) → (h/block, w/block, ...).

    The image's height and width must be multiples of ``block``.
    """
    image = np.asarray(image, dtype=np.float64)
    h, w = image.shape[:2]
    if h % block or w % block:
        raise ValueError(f"image {w}×{h} is not a whole number of {block}×{block} blocks")
    return image.reshape(h // block, block, w // block, block, *image.shape[2:]).mean(axis=(1, 3))


def emission_material(attribute: str = "Goral", name: str = "Goral emission override") -> bpy.types.Material:
    """Color Attribute ``attribute`` → Emission (strength 1) → Material Output."""
    material = bpy.data.materials.new(name)
    tree = material.node_tree
    tree.nodes.clear()
    color = tree.nodes.new("ShaderNodeVertexColor")
    color.layer_name = attribute
    emission = tree.nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    output.target = "ALL"
    tree.links.new(color.outputs["Color"], emission.inputs["Color"])
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    return material


@contextlib.contextmanager
def emission_override(scene: bpy.types.Scene, attribute: str = "Goral"):
    """Render every surface as an emitter of its colour attribute ``attribute``.

    Uses each view layer's ``material_override``, which Cycles applies to every
    object's every material slot (instances and slot-less meshes included), so no
    object or mesh is edited; on exit the previous overrides come back and the
    temporary material is deleted. A mesh without the attribute renders black.
    Emission is two-sided and receives no light, so the rendered pixel *is* the
    attribute's value (interpolated across faces as Cycles interpolates attributes).
    Lights and the world are left alone: the world still shows where rays escape,
    and lights visible to the camera (area lights) still show as lights.
    Yields the material.
    """
    material = emission_material(attribute)
    saved = {layer.name: layer.material_override for layer in scene.view_layers}
    try:
        for layer in scene.view_layers:
            layer.material_override = material
        yield material
    finally:
        for layer in scene.view_layers:
            layer.material_override = saved.get(layer.name)
        bpy.data.materials.remove(material)


def diffuse_part(scene: bpy.types.Scene, path: str | os.PathLike | None = None) -> dict:
    """The diffuse light the camera sees, ``(DiffDir + DiffInd) × DiffCol``, without the
    specular layers' highlights: what Goral bakes and renders for glossy materials.

    This bpy writes only the Combined pass to a multilayer EXR (diffuse passes enabled or
    not), so the scene is rendered twice with the same seed: as it is, and with every
    Principled BSDF's base colour black for camera rays alone (Light Path → Is Camera Ray
    into a Mix), which removes exactly the diffuse part at the first hit and keeps the rest
    of every path. Returns ``render_passes``' dict with "radiance" the difference,
    "combined" the first render and "seconds" its wall time (what a render with diffuse
    passes costs). ``path`` keeps the first render's EXR. The materials are restored after.
    """
    import time

    clock = time.perf_counter()
    full = render_passes(scene, path)
    seconds = time.perf_counter() - clock
    links = []
    for material in bpy.data.materials:
        tree = material.node_tree
        if tree is None:
            continue
        for node in [n for n in tree.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled"]:
            base = node.inputs["Base Color"]
            path = tree.nodes.new("ShaderNodeLightPath")
            mix = tree.nodes.new("ShaderNodeMix")
            mix.data_type = "RGBA"
            mix.inputs["B"].default_value = (0.0, 0.0, 0.0, 1.0)
            source = base.links[0].from_socket if base.is_linked else None
            if source is not None:
                tree.links.new(source, mix.inputs["A"])
            else:
                mix.inputs["A"].default_value = tuple(base.default_value)
            tree.links.new(path.outputs["Is Camera Ray"], mix.inputs["Factor"])
            tree.links.new(mix.outputs["Result"], base)
            links.append((tree, node, path, mix, source, tuple(base.default_value)))
    try:
        dark = render_passes(scene)
    finally:
        for tree, node, path, mix, source, value in links:
            tree.nodes.remove(path)
            tree.nodes.remove(mix)
            if source is not None:
                tree.links.new(source, node.inputs["Base Color"])
    return {**full, "combined": full["radiance"], "radiance": full["radiance"] - dark["radiance"],
            "seconds": seconds}
