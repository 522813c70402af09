"""The final gather against closed forms: the lamp law, the furnace, and the exact gather
of a dense solution by contour integrals."""

import numpy as np
import pytest

from goral.core import gather, samples
from goral.core.bake import BakeSettings, bake
from goral.core.formfactors import FormFactorSettings, point_to_polygons
from goral.core.geometry import PatchGeometry
from goral.core.lighting import DirectLights, face_emitters
from goral.core.patches import subdivide
from goral.core.samples import cornell_box, furnace_box
from goral.core.scene import AreaEmitters, Lamps, Scene, check
from goral.core.sampling import job_rng, stratified_square


def test_a_lamp_over_a_plane_follows_the_inverse_square_cosine_law_at_every_node():
    plane = Scene.from_polygons([np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0]], float)],
                                rho=(0.5,) * 3, two_sided=False,
                                lamps=Lamps.make([{"kind": "point", "position": (0.3, -0.2, 1.5),
                                                   "power": (100.0,) * 3, "soft_falloff": False}]))
    patches = subdivide(check(plane), 0.5)
    geometry = PatchGeometry(patches)
    lights = DirectLights(plane.lamps, AreaEmitters.none(), AreaEmitters.none(), np.zeros(3))
    frames = gather.node_frames(patches)
    matrix = gather.gather_matrix(geometry, frames, rays=16)
    found = gather.GatherMap(frames, matrix, gather.gathered_points(matrix), matrix.summaries()[0], 16)
    irradiance = gather.irradiance(found, gather.direct(geometry, lights, found), np.zeros((len(patches), 3)),
                                   np.zeros(3))
    offset = np.array([0.3, -0.2, 1.5]) - found.points
    distance = np.linalg.norm(offset, axis=1)
    by_hand = 100.0 / (4 * np.pi) * offset[:, 2] / distance ** 3    # I·cosθ / d²
    assert irradiance[:, 0] == pytest.approx(by_hand, rel=1e-9)


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_furnace_corners_show_emission_over_one_minus_rho(method):
    """Every node gathers the whole box: direct light from the walls, exactly, and their
    reflection through the rays."""
    result = bake(furnace_box(rho=0.7, emission=1.5),
                  BakeSettings(patch_size=0.25, method=method, tolerance=1e-9, gather_rays=64))
    assert np.allclose(result.corner_radiance, 1.5 / (1 - 0.7), rtol=1e-2)


def exact_gather(geometry: PatchGeometry, exitance: np.ndarray, points: np.ndarray, normals: np.ndarray,
                 lift: np.ndarray, own_face: np.ndarray, per_axis: int = 4) -> np.ndarray:
    """H(x) = Σ_j B_j · F(x → A_j) · V, the contour integral over every patch but those of
    the point's own face, with per_axis² visibility rays to stratified points of each: the
    gather's exact answer, (k, 3)."""
    patches = geometry.patches
    n = len(patches)
    total = np.zeros((len(points), 3))
    rng = job_rng(0, 99)
    for index in range(len(points)):
        x = np.broadcast_to(points[index], (n, 3))
        nx = np.broadcast_to(normals[index], (n, 3))
        value = point_to_polygons(x, nx, patches.corners, patches.normals)
        value[patches.face == own_face[index]] = 0.0  # its own (flat) face it cannot see
        seen = np.flatnonzero(value > 0)
        uv = stratified_square(len(seen), per_axis, rng)
        targets = patches.points_on(seen, uv) + geometry.lift(seen)[:, None, None] * patches.normals[seen, None]
        origin = points[index] + lift[index] * normals[index]
        blocked = geometry.tracer.occluded(np.broadcast_to(origin, (targets.size // 3, 3)), targets.reshape(-1, 3))
        value[seen] *= 1.0 - blocked.reshape(len(seen), -1).mean(axis=1)
        total[index] = value @ exitance
    return total


def test_the_gather_of_a_dense_solution_agrees_with_its_exact_gather():
    result = bake(cornell_box(), BakeSettings(patch_size=0.1, form_factors=FormFactorSettings(samples=2)))
    geometry = result.geometry
    frames = gather.node_frames(result.patches)
    points, normals, patch = frames.points, frames.normals, frames.patch
    # Nodes clear of other surfaces: near a contact the segments of the exact gather graze
    # the floor's float32 triangles and its visibility is the less reliable of the two.
    face = result.patches.face
    distance = np.linalg.norm(points[:, None] - result.patches.centres[None], axis=2)
    other = face[None, :] != face[patch][:, None]
    clear = np.flatnonzero(np.where(other, distance, np.inf).min(axis=1) > 0.1)
    chosen = np.sort(np.random.default_rng(3).choice(clear, 40, replace=False))
    # the lamp of the box integrated exactly, as bakes do; rays gather the rest
    lamp = DirectLights(Lamps.none(), AreaEmitters.none(), face_emitters(result.checked), np.zeros(3), 64)
    B = result.solution.radiosity
    rest = B - np.pi * result.patches.emission

    blocks = [gather.gather_block(geometry, frames, i, i + 1, 4096, 0) for i in chosen]
    sampled = np.concatenate([rows.product(rest) + gather.node_direct(geometry, lamp, rows.points, frames, i, i + 1, 0)
                              for i, rows in zip(chosen, blocks)])
    used = np.concatenate([rows.points for rows in blocks])   # a node over the lamp's back moves
    exact = exact_gather(geometry, B, used, normals[chosen], geometry.lift(patch[chosen]),
                         face[patch[chosen]])
    # 4096 stratified rays against 16 visibility rays per patch: a per cent and a half on
    # average; single bands of single points differ by up to ~18 % (both sides are noisy)
    assert np.abs(sampled - exact).sum() / exact.sum() < 0.015
    assert np.all(np.abs(sampled - exact) <= 0.25 * exact + 0.02 * exact.mean())


def test_a_node_buried_in_another_object_gathers_from_inside_its_own_patches():
    """A plank's corners inside a post (as modelled furniture has them) see the post's
    inside; they gather again from further inside the plank instead of going black."""
    floor = [[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]]
    plank = [[-0.5, 0, 0.5], [0.5, 0, 0.5], [0.5, 0, 1.0], [-0.5, 0, 1.0]]   # facing -y
    post = samples._block_faces(np.array([[0.4, -0.1, 1.2], [0.6, -0.1, 1.2], [0.6, 0.1, 1.2], [0.4, 0.1, 1.2]]))
    scene = Scene.from_polygons([np.array(floor, float), np.array(plank, float)] + post, rho=(0.5,) * 3,
                                two_sided=False, sky=np.ones(3))
    patches = subdivide(check(scene), 2.0)                       # the plank is one patch
    geometry = PatchGeometry(patches)
    frames = gather.node_frames(patches)
    plank_patch = np.flatnonzero(patches.face == 1)[0]
    corner = patches.nodes[plank_patch]
    inside = [n for n in corner if patches.node_positions[n, 0] > 0.45]
    rows = gather.gather_block(geometry, frames, 0, len(frames), 64, 0)
    for node in inside:
        assert np.allclose(rows.points[node], frames.inner[node])    # moved off the buried spot
        assert rows.escape[node] > 0.3                                # and it sees the sky again
    outside = [n for n in corner if patches.node_positions[n, 0] < -0.45]
    for node in outside:
        assert np.allclose(rows.points[node], frames.points[node])


def uv_sphere(radius=0.5, segments=16, rings=8, centre=(0.0, 0.0, 0.0)):
    """Quads (and pole triangles) of a UV sphere, facing out."""
    theta = np.linspace(0, np.pi, rings + 1)
    phi = np.linspace(0, 2 * np.pi, segments + 1)
    point = lambda t, p: np.asarray(centre) + radius * np.array([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p),
                                                                 np.cos(t)])
    faces = []
    for i in range(rings):
        for j in range(segments):
            corners = [point(theta[i], phi[j]), point(theta[i + 1], phi[j]), point(theta[i + 1], phi[j + 1]),
                       point(theta[i], phi[j + 1])]
            if i == 0:
                corners = corners[:3]
            elif i == rings - 1:
                corners = [corners[0], corners[1], corners[3]]
            faces.append(np.array(corners))
    return faces


def test_a_smooth_spheres_nodes_gather_from_its_surface_not_inside_it():
    """A node's gathering point moves onto one of its patches: the mean centre of all of
    them lies inside a curved surface, where every shadow ray is blocked."""
    faces = uv_sphere()
    lamp = (0.0, 0.0, 3.0)
    scene = Scene.from_polygons(faces, rho=(0.5,) * 3, surface=np.zeros(len(faces), np.int64),
                                lamps=Lamps.make([{"kind": "point", "position": lamp, "power": (100.0,) * 3,
                                                   "soft_falloff": False}]))
    patches = subdivide(check(scene), 1.0)                        # one patch per face
    geometry = PatchGeometry(patches)
    frames = gather.node_frames(patches)
    lights = DirectLights(scene.lamps, AreaEmitters.none(), AreaEmitters.none(), np.zeros(3))
    matrix = gather.gather_matrix(geometry, frames, rays=16)
    found = gather.GatherMap(frames, matrix, gather.gathered_points(matrix), matrix.summaries()[0], 16)
    direct = gather.direct(geometry, lights, found)[:, 0]
    front = np.unique(patches.nodes[patches.side > 0])
    offset = np.asarray(lamp) - found.points[front]
    cosine = np.einsum("kd,kd->k", frames.normals[front], offset) / np.linalg.norm(offset, axis=1)
    lit = cosine > 0.2                                            # well inside the lit half
    by_hand = 100.0 / (4 * np.pi) * cosine / np.einsum("kd,kd->k", offset, offset)
    assert lit.sum() > 20
    assert direct[front][lit] == pytest.approx(by_hand[lit], rel=1e-9)
