"""Blender lights, world and camera to Goral's lamps, area emitters, sky and camera."""

from __future__ import annotations

import bpy
import numpy as np

from ..core.camera import Camera
from ..core.errors import SceneError
from ..core.scene import AreaEmitters, Lamps

# Disk and ellipse lights become polygons of this many sides, scaled to keep the area.
ROUND_SIDES = 32


def export_lights(depsgraph: bpy.types.Depsgraph, dark: list[str]) -> tuple[Lamps, AreaEmitters]:
    """Every light enabled for render, in Cycles' units (colour × power × 2^exposure);
    appends to ``dark`` a line for each light that gives nothing although it has power."""
    lamps, polygons, radiance, spreads = [], [], [], []
    for instance in depsgraph.object_instances:
        obj = instance.object
        if obj.type != "LIGHT" or hidden_from_render(instance):
            continue
        light = obj.data
        matrix = np.array(instance.matrix_world, float)
        power = np.array(light.color[:3], float) * light.energy * 2.0 ** getattr(light, "exposure", 0.0)
        axis = -matrix[:3, 2] / np.linalg.norm(matrix[:3, 2])
        position = matrix[:3, 3]
        if not np.isfinite(matrix).all():
            raise SceneError(f"light {obj.name!r} has a NaN or infinite location, rotation or scale: fix its "
                             "transform (Object > Clear), or delete it")
        if not (np.isfinite(power).all() and (power >= 0).all()):
            raise SceneError(f"light {obj.name!r} has a power of {light.energy:g} W and colour "
                             f"{[round(c, 3) for c in light.color[:3]]}: set both to 0 or more")
        if light.type in {"POINT", "SPOT"}:
            lamp = {"kind": light.type.lower(), "position": position, "direction": axis, "power": power,
                    "radius": light.shadow_soft_size, "soft_falloff": getattr(light, "use_soft_falloff", True)}
            if light.type == "SPOT":
                lamp.update(spot_size=light.spot_size, spot_blend=light.spot_blend)
            lamps.append(lamp)
        elif light.type == "SUN":
            lamps.append({"kind": "sun", "direction": axis, "power": power, "angle": light.angle})
        elif light.type == "AREA":
            polygon = _area_polygon(light, matrix)
            area = _polygon_area(polygon)
            if area <= 0:
                if light.energy > 0:
                    dark.append(f"area light {obj.name!r} has a size of 0, so its {light.energy:g} W come from "
                                "no surface and light nothing: give it a Size (Light Properties)")
                continue
            per_area = power / area if getattr(light, "normalize", True) else power
            polygons.append(polygon)
            radiance.append(per_area / np.pi)
            spreads.append(light.spread)
    emitters = AreaEmitters(np.array(polygons).reshape(-1, ROUND_SIDES, 3), np.array(radiance).reshape(-1, 3),
                            np.array(spreads)) if polygons else AreaEmitters.none()
    return Lamps.make(lamps), emitters


def _area_polygon(light, matrix: np.ndarray) -> np.ndarray:
    """World corners of an area light, wound so the right-hand normal is its lit side (-Z)."""
    sx = light.size
    sy = light.size_y if light.shape in {"RECTANGLE", "ELLIPSE"} else light.size
    if light.shape in {"DISK", "ELLIPSE"}:
        angle = -2 * np.pi * np.arange(ROUND_SIDES) / ROUND_SIDES   # clockwise from above: faces -Z
        scale = np.sqrt(2 * np.pi / (ROUND_SIDES * np.sin(2 * np.pi / ROUND_SIDES)))
        local = np.stack([0.5 * sx * scale * np.cos(angle), 0.5 * sy * scale * np.sin(angle),
                          np.zeros(ROUND_SIDES)], axis=1)
    else:
        corners = np.array([[-1, -1], [-1, 1], [1, 1], [1, -1]], float) * [0.5 * sx, 0.5 * sy]
        # pad a quad to ROUND_SIDES corners by repeating its last one (zero-length edges)
        local = np.concatenate([corners, np.repeat(corners[-1:], ROUND_SIDES - 4, axis=0)])
        local = np.concatenate([local, np.zeros((ROUND_SIDES, 1))], axis=1)
    return local @ matrix[:3, :3].T + matrix[:3, 3]


def _polygon_area(polygon: np.ndarray) -> float:
    vectors = np.cross(polygon - polygon[0], np.roll(polygon, -1, axis=0) - polygon[0])
    return 0.5 * float(np.linalg.norm(vectors.sum(axis=0)))


def hidden_from_render(instance) -> bool:
    """Whether a depsgraph instance (or the object instancing it) is disabled for render."""
    source = instance.object.original
    parent = instance.parent.original if instance.is_instance and instance.parent else None
    return bool(source.hide_render or (parent is not None and parent.hide_render))


def export_sky(scene: bpy.types.Scene, warnings: list[str], dark: list[str]) -> np.ndarray:
    """The world's Background colour × strength, as uniform sky radiance, (3,); a world
    that lights through its Volume output only is a line in ``dark``."""
    world = scene.world
    if world is None or world.node_tree is None:
        return np.zeros(3)
    outputs = [n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeOutputWorld"
               and n.target in {"ALL", "CYCLES"}]
    output = ([n for n in outputs if n.is_active_output] or outputs or [None])[0]
    if output is not None and output.inputs["Volume"].is_linked and not output.inputs["Surface"].is_linked:
        dark.append(f"world {world.name!r} lights the scene through its Volume output only, which Goral does "
                    "not bake: connect a Background to the World Output's Surface")
    if output is None or not output.inputs["Surface"].is_linked:
        return np.zeros(3)
    node = output.inputs["Surface"].links[0].from_node
    if node.bl_idname != "ShaderNodeBackground":
        warnings.append(f"world {world.name!r} is not a plain Background: baked as black sky")
        return np.zeros(3)
    colour, strength = node.inputs["Color"], node.inputs["Strength"]
    if colour.is_linked or strength.is_linked:
        warnings.append(f"world {world.name!r} has a texture or nodes on its Background: baked with "
                        "its unconnected colour as a uniform sky")
    return np.array(colour.default_value[:3], float) * float(strength.default_value)


def check_camera(scene: bpy.types.Scene) -> None:
    """A scene camera that is a camera, or a SceneError naming what stands in its place."""
    if scene.camera is None:
        raise SceneError(f"scene {scene.name!r} has no camera to render from: add one and make it "
                         "the scene camera, or bake without --render")
    if scene.camera.type != "CAMERA":
        raise SceneError(f"the scene camera {scene.camera.name!r} is {_article(scene.camera.type)}, not a camera: "
                         "make a camera the scene camera (Scene Properties > Camera), or bake without --render")


def _article(kind: str) -> str:
    word = kind.lower().replace("_", " ")
    return f"{'an' if word[0] in 'aeiou' else 'a'} {word}"


def export_camera(scene: bpy.types.Scene, depsgraph, resolution: tuple[int, int] | None = None) -> Camera:
    """The scene camera as Goral's camera model; SceneError if there is none usable."""
    check_camera(scene)
    obj = scene.camera.evaluated_get(depsgraph)
    data = obj.data
    if data.type not in {"PERSP", "ORTHO"}:
        raise SceneError(f"camera {obj.name!r} is {data.type.lower()}: Goral renders perspective and "
                         "orthographic cameras only")
    render = scene.render
    if resolution is None:
        percent = render.resolution_percentage / 100
        resolution = (max(1, int(render.resolution_x * percent)), max(1, int(render.resolution_y * percent)))
    return Camera(np.array(obj.matrix_world, float),
                  projection="perspective" if data.type == "PERSP" else "orthographic",
                  lens_mm=data.lens, sensor_width_mm=data.sensor_width, sensor_height_mm=data.sensor_height,
                  sensor_fit=data.sensor_fit, ortho_scale=data.ortho_scale, shift_x=data.shift_x,
                  shift_y=data.shift_y, resolution_x=resolution[0], resolution_y=resolution[1],
                  pixel_aspect_x=render.pixel_aspect_x, pixel_aspect_y=render.pixel_aspect_y,
                  clip_start=data.clip_start, clip_end=data.clip_end)
