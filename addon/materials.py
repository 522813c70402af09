"""Blender materials to diffuse reflectance, emitted radiance and albedo textures."""

from __future__ import annotations

from dataclasses import dataclass, field

import bpy
import numpy as np

from ..core.errors import name_list
from ..core.layers import Layer, effective_eta

GREY = (0.8, 0.8, 0.8)
BLACK = (0.0, 0.0, 0.0)


@dataclass
class Surface:
    """What radiosity needs of a material: ρ, emitted radiance, and maybe a texture on ρ."""

    rho: tuple = GREY
    emission: tuple = BLACK
    texture: bpy.types.Image | None = None
    uv_map: str = ""          # "" means the mesh's active render UV map
    fallback: bool = False    # the node setup was not understood
    not_diffuse: bool = False  # transmissive: what it transmits is lost
    approximate: bool = False  # a layer's input is driven by nodes: its value there is used
    two_sided: bool = True    # Backface Culling on: the back is not a surface (a room's outside), unless it emits
    layer: Layer | None = None  # specular layer, metal and coat over the base (core/layers.py)
    painted: str | None = None  # the base colour is this Color Attribute ("": the render one)
    sampling: tuple = ("Linear", "REPEAT")  # the Image Texture node's interpolation, extension
    # Colours Cycles evaluates (addon/cycles_colours.py): ("base", BSDF node, colour input)
    # for a node-driven base colour, ("shader", "", "") for a set-up Goral does not read;
    # and whether the emission is node-driven.
    cycles_colour: tuple | None = None
    cycles_emission: bool = False


def two_sided(material: bpy.types.Material, surface: Surface | None = None) -> bool:
    """Whether a material's faces have a back surface: unless Backface Culling is on, and
    then still if it emits. Culling is a viewport setting Cycles ignores, and an emissive
    face's back emits and reflects there (a window quad 1 cm before a wall lit the gap and
    the room through its back); a culled face that does not emit is a room's outside."""
    if not material.use_backface_culling:
        return True
    surface = surface or _read_material(material)
    return max(surface.emission) > 0 or surface.cycles_emission


@dataclass
class MaterialReader:
    """Reads each material once, remembers what it found, and collects the warnings."""

    cache: dict = field(default_factory=dict)
    fallbacks: set = field(default_factory=set)
    lambert: set = field(default_factory=set)
    not_diffuse: set = field(default_factory=set)
    approximate: set = field(default_factory=set)
    missing_images: set = field(default_factory=set)

    def read(self, material: bpy.types.Material | None) -> Surface:
        if material is None:
            return Surface()
        if material.name not in self.cache:
            surface = _read_material(material)
            surface.two_sided = two_sided(material, surface)
            if surface.fallback:
                self.fallbacks.add(material.name)
            if surface.cycles_colour is not None and surface.cycles_colour[0] == "shader":
                self.lambert.add(material.name)
            if surface.not_diffuse:
                self.not_diffuse.add(material.name)
            if surface.approximate:
                self.approximate.add(material.name)
            if surface.texture is not None and not _has_pixels(surface.texture):
                self.missing_images.add(f"{surface.texture.name} (material {material.name})")
                surface.texture = None
            self.cache[material.name] = surface
        return self.cache[material.name]

    def warnings(self) -> list[str]:
        found = []
        if self.not_diffuse:
            found.append("transmissive materials: the light they transmit is lost (radiosity "
                         f"carries reflected light only): {name_list(self.not_diffuse)}")
        if self.approximate:
            found.append("materials read approximately (a Metallic, Roughness, IOR, Specular, Transmission "
                         "or Coat input driven by nodes, baked with the input's own value): "
                         f"{name_list(self.approximate)}")
        if self.lambert:
            found.append("materials with shader set-ups Goral does not read, baked as diffuse surfaces of "
                         f"the Diffuse Color Cycles gives them: {name_list(self.lambert)}")
        if self.fallbacks:
            found.append("materials with no material output Cycles renders, baked with their viewport "
                         f"colour: {name_list(self.fallbacks)}")
        if self.missing_images:
            found.append("image textures with no pixels (missing file?), baked with the base colour: "
                         f"{name_list(self.missing_images)}")
        return found


def _read_material(material) -> Surface:
    # Blender 4.x: with Use Nodes off Cycles shades the viewport colour (5.x always uses nodes)
    tree = material.node_tree if bpy.app.version >= (5, 0, 0) or material.use_nodes else None
    output = _active_output(tree) if tree is not None else None
    shader = _linked_node(output.inputs["Surface"]) if output is not None else None
    if shader is None:
        return Surface(rho=_viewport_colour(material), fallback=tree is not None and output is None)
    try:
        surface = _read_shader(shader)
    except _Unreadable:
        surface = None
    if surface is None:
        return Surface(rho=_viewport_colour(material), cycles_colour=("shader", "", ""), cycles_emission=True)
    return surface


def _read_shader(node) -> Surface | None:
    """ρ and emission of a shader node; None (or _Unreadable) where Goral cannot tell."""
    kind = node.bl_idname
    if kind == "ShaderNodeBsdfPrincipled":
        surface = _diffuse_base(node, "Base Color")
        surface.emission, surface.cycles_emission = _emission(node.inputs["Emission Color"],
                                                              node.inputs["Emission Strength"])
        layer, approximate, transmissive = _principled_layer(node, surface.rho)
        surface.layer = None if layer.plain else layer           # Lambert: nothing laid over the base
        surface.not_diffuse = transmissive
        # a metal's tint is its base colour: one Goral reads only where it is a plain value
        surface.approximate = approximate or (surface.cycles_colour is not None and layer.metal != (0, 0, 0))
        return surface
    if kind == "ShaderNodeBsdfDiffuse":
        return _diffuse_base(node, "Color")
    if kind == "ShaderNodeEmission":
        emission, driven = _emission(node.inputs["Color"], node.inputs["Strength"])
        return Surface(BLACK, emission, cycles_emission=driven)
    if kind == "ShaderNodeMixShader":
        fac = _plain_value(node.inputs[0])
        first, second = (_linked_node(node.inputs[k]) for k in (1, 2))
        a = _read_shader(first) if first is not None else Surface(BLACK, BLACK)
        b = _read_shader(second) if second is not None else Surface(BLACK, BLACK)
        if a is None or b is None or a.cycles_colour or b.cycles_colour:
            return None
        texture = a.texture or b.texture
        if (texture is not None or a.painted is not None or b.painted is not None) and fac not in (0.0, 1.0):
            return None  # a texture blended with another shader: not one albedo image
        first_shown = fac < 1
        layer = a.layer if fac <= 0.5 and a.layer is not None else (b.layer or a.layer)
        return Surface(_mix(a.rho, b.rho, fac), _mix(a.emission, b.emission, fac),
                       texture if (first_shown and a.texture) or (fac > 0 and b.texture) else None,
                       a.uv_map or b.uv_map, not_diffuse=a.not_diffuse or b.not_diffuse,
                       approximate=a.approximate or b.approximate or (a.layer != b.layer and 0 < fac < 1),
                       layer=layer, painted=a.painted if first_shown else b.painted,
                       sampling=a.sampling if a.texture is not None else b.sampling,
                       cycles_emission=a.cycles_emission or b.cycles_emission)
    return None


def _diffuse_base(node, input_name: str) -> Surface:
    """The diffuse base of a BSDF node: read from its colour input where Goral can (a value,
    a flat UV-mapped Image Texture, a Color Attribute), else left to Cycles to evaluate."""
    try:
        rho, texture, uv_map, painted, sampling = _base_colour(node.inputs[input_name])
    except _Unreadable:
        rho, texture, uv_map, painted, sampling = GREY, None, "", None, None
    if sampling is None:       # procedural, mixed, mapped or projected: Cycles evaluates it
        return Surface(GREY, cycles_colour=("base", node.name, input_name))
    return Surface(rho, BLACK, texture, uv_map, painted=painted, sampling=sampling)


def _emission(colour, strength) -> tuple[tuple, bool]:
    """Emitted radiance from plain colour and strength inputs, or (black, True) where nodes
    drive either (Cycles evaluates it)."""
    if colour.is_linked or strength.is_linked:
        return BLACK, True
    return _scaled(tuple(colour.default_value[:3]), float(strength.default_value)), False


def _principled_layer(node, base) -> tuple[Layer, bool, bool]:
    """What a Principled BSDF lays over its base colour, as Cycles shades it (docs/materials.md):
    the dielectric specular layer, the metallic lobe, transmission and the clear coat.
    Sheen and subsurface are left to the diffuse base. Also whether any input was driven,
    and whether it transmits."""
    inputs = node.inputs
    value = {name: _own_value(inputs[name]) for name in
             ("Metallic", "Roughness", "IOR", "Specular IOR Level", "Transmission Weight",
              "Coat Weight", "Coat Roughness", "Coat IOR")}
    number = {name: v for name, (v, _) in value.items()}
    metallic = min(max(number["Metallic"], 0.0), 1.0)
    transmission = min(max(number["Transmission Weight"], 0.0), 1.0)
    layer = Layer(diffuse=(1.0 - metallic) * (1.0 - transmission),
                  roughness=min(max(number["Roughness"], 0.0), 1.0),
                  eta=effective_eta(max(number["IOR"], 1.0), number["Specular IOR Level"]),
                  metal=tuple(metallic * float(c) for c in base),
                  coat=min(max(number["Coat Weight"], 0.0), 1.0),
                  coat_roughness=min(max(number["Coat Roughness"], 0.0), 1.0),
                  coat_eta=max(number["Coat IOR"], 1.0))
    return layer, any(linked for _, linked in value.values()), transmission > 0


def _own_value(socket) -> tuple[float, bool]:
    """A value socket's own number, and whether nodes drive it instead."""
    return float(socket.default_value), socket.is_linked


def _base_colour(socket) -> tuple:
    """A base colour socket: its value, or an Image Texture's image, UV map and sampling
    (None where Goral does not map it itself: a projection other than Flat, or
    coordinates from nodes other than a UV Map), or the name of the Color Attribute
    (vertex paint) plugged into it. Raises _Unreadable for any other node."""
    node = _linked_node(socket)
    if node is not None and node.bl_idname == "ShaderNodeVertexColor":
        return GREY, None, "", node.layer_name, ("Linear", "REPEAT")
    rho, image, uv_map = _colour_input(socket)
    sampling = ("Linear", "REPEAT")
    if image is not None:
        vector = _linked_node(node.inputs["Vector"])
        exact = node.projection == "FLAT" and (vector is None or vector.bl_idname == "ShaderNodeUVMap")
        sampling = (node.interpolation, node.extension) if exact else None
    return rho, image, uv_map, None, sampling


def _colour_input(socket) -> tuple[tuple, bpy.types.Image | None, str]:
    """A colour socket's value, or the image of an Image Texture node plugged into it."""
    node = _linked_node(socket)
    if node is None:
        return tuple(socket.default_value[:3]), None, ""
    if node.bl_idname == "ShaderNodeTexImage" and node.image is not None:
        uv_node = _linked_node(node.inputs["Vector"])
        uv_map = uv_node.uv_map if uv_node is not None and uv_node.bl_idname == "ShaderNodeUVMap" else ""
        return GREY, node.image, uv_map
    raise _Unreadable


class _Unreadable(Exception):
    """A socket is driven by nodes Goral does not evaluate."""


def _plain_value(socket) -> float:
    if socket.is_linked:
        raise _Unreadable
    return float(socket.default_value)


def _active_output(tree):
    outputs = [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"
               and n.target in {"ALL", "CYCLES"}]
    active = [n for n in outputs if n.is_active_output]
    return (active or outputs or [None])[0]


def _linked_node(socket):
    if not socket.is_linked:
        return None
    node = socket.links[0].from_node
    while node.bl_idname == "NodeReroute":
        if not node.inputs[0].is_linked:
            return None
        node = node.inputs[0].links[0].from_node
    return node


def _viewport_colour(material) -> tuple:
    return tuple(material.diffuse_color[:3])


def _scaled(colour, strength) -> tuple:
    return tuple(float(c) * strength for c in colour)


def _mix(a, b, fac) -> tuple:
    return tuple((1 - fac) * x + fac * y for x, y in zip(a, b))


def _has_pixels(image) -> bool:
    try:
        return image.has_data or (image.size[0] > 0 and len(image.pixels) > 0)
    except RuntimeError:
        return False


def image_pixels(image: bpy.types.Image, config_path: str | None) -> np.ndarray:
    """An image's pixels as Goral's texture, (h, w, 3), row 0 at the top.

    Float and linear images give linear Rec.709 float32. Byte images come out of
    Blender in their own colour space: sRGB ones stay sRGB-encoded uint8, which the
    engine interpolates before decoding, as Cycles does; any other colour space is
    converted to linear float32 through OpenColorIO (Cycles converts those on loading).
    """
    import OpenImageIO as oiio

    width, height = image.size
    pixels = np.empty(width * height * 4, np.float32)
    image.pixels.foreach_get(pixels)
    rgb = np.ascontiguousarray(pixels.reshape(height, width, 4)[::-1, :, :3])  # Blender: bottom row first
    space = image.colorspace_settings.name
    if image.is_float or space in {"Linear Rec.709", "Non-Color", "scene_linear"}:
        return rgb  # Blender keeps float images in scene linear already
    if space == "sRGB" or config_path is None:
        return np.round(np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)
    buf = oiio.ImageBuf(oiio.ImageSpec(width, height, 3, oiio.FLOAT))
    buf.set_pixels(oiio.ROI(), rgb)
    converted = oiio.ImageBufAlgo.colorconvert(buf, space, "Linear Rec.709", colorconfig=config_path)
    return converted.get_pixels(oiio.FLOAT).reshape(height, width, 3).astype(np.float32)
