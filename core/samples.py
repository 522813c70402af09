"""Built-in scenes as arrays: the Cornell box and a closed furnace box."""

from __future__ import annotations

import numpy as np

from .camera import Camera
from .scene import Scene

# Cornell University's measured Cornell box, millimetres, y up, camera looking along +z.
_CORNELL_MM = {
    "floor": [[552.8, 0, 0], [0, 0, 0], [0, 0, 559.2], [549.6, 0, 559.2]],
    "ceiling": [[556, 548.8, 0], [556, 548.8, 559.2], [0, 548.8, 559.2], [0, 548.8, 0]],
    "back": [[549.6, 0, 559.2], [0, 0, 559.2], [0, 548.8, 559.2], [556, 548.8, 559.2]],
    "right": [[0, 0, 559.2], [0, 0, 0], [0, 548.8, 0], [0, 548.8, 559.2]],
    "left": [[552.8, 0, 0], [549.6, 0, 559.2], [556, 548.8, 559.2], [556, 548.8, 0]],
    "light": [[343, 548.7, 227], [343, 548.7, 332], [213, 548.7, 332], [213, 548.7, 227]],
}
_SHORT_BLOCK_MM = [[130, 165, 65], [82, 165, 225], [240, 165, 272], [290, 165, 114]]
_TALL_BLOCK_MM = [[423, 330, 247], [265, 330, 296], [314, 330, 456], [472, 330, 406]]
CORNELL_CAMERA_MM = {"position": [278, 273, -800], "focal_mm": 35.0, "sensor_mm": 25.0}

# Reflectances of the box's paints, reduced to linear Rec.709 RGB, and the lamp's radiance.
WHITE = (0.725, 0.71, 0.68)
RED = (0.63, 0.065, 0.05)
GREEN = (0.14, 0.45, 0.091)
LIGHT_RADIANCE = (17.0, 12.0, 4.0)


def to_blender(points_mm) -> np.ndarray:
    """Cornell's y-up millimetres to Blender's z-up metres (a proper rotation: x→−x, z→y)."""
    p = np.asarray(points_mm, float) / 1000.0
    return np.stack([-p[..., 0], p[..., 2], p[..., 1]], axis=-1)


def cornell_box() -> Scene:
    """The Cornell box with its two blocks; every face one-sided, normals facing the room."""
    polygons, rho, emission = [], [], []
    room_centre = to_blender([278, 274.4, 279.6])
    colours = {"left": RED, "right": GREEN}
    for name, corners in _CORNELL_MM.items():
        polygons.append(_facing(to_blender(corners), room_centre, inward=True))
        rho.append(colours.get(name, WHITE if name != "light" else (0.78, 0.78, 0.78)))
        emission.append(LIGHT_RADIANCE if name == "light" else (0, 0, 0))
    for top in (_SHORT_BLOCK_MM, _TALL_BLOCK_MM):
        for face in _block_faces(to_blender(top)):
            polygons.append(face)
            rho.append(WHITE)
            emission.append((0, 0, 0))
    surface = np.arange(len(polygons))
    return Scene.from_polygons(polygons, rho=rho, emission=emission, surface=surface, two_sided=False)


def _block_faces(top: np.ndarray) -> list[np.ndarray]:
    """Top and four sides of a block standing on the floor (z = 0), facing outwards."""
    bottom = top.copy()
    bottom[:, 2] = 0.0
    centre = 0.5 * (top.mean(axis=0) + bottom.mean(axis=0))
    faces = [top]
    for k in range(4):
        j = (k + 1) % 4
        faces.append(np.array([bottom[k], bottom[j], top[j], top[k]]))
    return [_facing(face, centre, inward=False) for face in faces]


def _facing(polygon: np.ndarray, centre: np.ndarray, inward: bool) -> np.ndarray:
    """The polygon, its corner order reversed if needed so its normal faces (away from) centre."""
    normal = np.cross(polygon[1] - polygon[0], polygon[2] - polygon[0])
    towards = np.dot(normal, centre - polygon.mean(axis=0)) > 0
    return polygon if towards == inward else polygon[::-1].copy()


def cornell_camera(width: int = 512, height: int = 512) -> Camera:
    """Cornell's camera: 35 mm lens on a 25 mm square sensor, looking into the box."""
    matrix = np.eye(4)
    matrix[:3, 0] = (1, 0, 0)     # camera right: world +x
    matrix[:3, 1] = (0, 0, 1)     # camera up: world +z
    matrix[:3, 2] = (0, -1, 0)    # camera looks down its -z: world +y, into the box
    matrix[:3, 3] = to_blender(CORNELL_CAMERA_MM["position"])
    return Camera(matrix, lens_mm=CORNELL_CAMERA_MM["focal_mm"],
                  sensor_width_mm=CORNELL_CAMERA_MM["sensor_mm"],
                  sensor_height_mm=CORNELL_CAMERA_MM["sensor_mm"],
                  resolution_x=width, resolution_y=height, clip_start=0.01)


def furnace_box(rho: float = 0.5, emission: float = 1.0, size: float = 1.0) -> Scene:
    """A closed cube whose inside has uniform reflectance and emitted radiance.

    Every patch then has B = π·L_e / (1 − ρ), the furnace test's closed form.
    """
    corners = np.array([[x, y, z] for z in (0, size) for y in (0, size) for x in (0, size)], float)
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    centre = np.full(3, size / 2)
    polygons = [_facing(corners[q], centre, inward=True) for q in quads]
    return Scene.from_polygons(polygons, rho=(rho,) * 3, emission=(emission,) * 3, two_sided=False)
