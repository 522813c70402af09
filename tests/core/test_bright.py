"""The gather's brightest patches, integrated exactly: nothing counted twice, and no blotches.

The scenes are the ones artists make and Goral had blotches on: a Cornell box of Lambert
walls whose lamp is a two-sided Emission quad (black, no BSDF) a little under the ceiling,
which lights the ceiling right above and around it nearly as brightly as itself. The
smoothness measure is bench/cycles_compare.py's block error: relative L1 of 8×8-pixel
block means over the lit pixels. Its reference here is Goral itself with the same patches
and solution and 16× the gather rays (its own noise a quarter of the medium preset's),
so only the final gather's noise is measured; bench/blotches.py holds it against Cycles.
"""

from dataclasses import replace

import numpy as np
import pytest

from goral.core import bright, render, samples
from goral.core.bake import BakeSettings, bake
from goral.core.formfactors import FormFactorSettings
from goral.core.scene import Scene

CORNELL = 0.5592                                  # the measured box's depth, metres
MEDIUM_RAYS = 256
REFERENCE_RAYS = 16 * MEDIUM_RAYS


def lamp_box(scale: float, gap: float) -> Scene:
    """Cornell's box scaled to ``scale`` metres, its lamp a two-sided emitter of no
    reflectance ``gap`` metres under the ceiling, with the radiance that keeps the room's
    light the same at every scale."""
    factor = scale / CORNELL
    box = samples.cornell_box()
    starts = box.face_starts
    polygons = [box.vertices[box.corner_vertices[a:b]] * factor for a, b in zip(starts[:-1], starts[1:])]
    lamp = list(samples._CORNELL_MM).index("light")
    ceiling = list(samples._CORNELL_MM).index("ceiling")
    polygons[lamp][:, 2] = polygons[ceiling][0, 2] - gap
    rho, emission = box.rho.copy(), box.emission / factor ** 2
    rho[lamp] = 0.0
    two_sided = np.zeros(len(polygons), bool)
    two_sided[lamp] = True
    return Scene.from_polygons(polygons, rho=rho, emission=emission, two_sided=two_sided)


def camera(scale: float, size: int = 64):
    view = samples.cornell_camera(size, size)
    matrix = np.array(view.matrix_world, float)
    matrix[:3, 3] *= scale / CORNELL
    return replace(view, matrix_world=matrix, clip_start=view.clip_start * scale / CORNELL)


def settings(scale: float, gather_rays: int, **more) -> BakeSettings:
    """The medium preset's light transport (addon/headless.py QUALITY), unrefined: patches
    1/24 of the box's diagonal, 256 rays a patch."""
    return BakeSettings(patch_size=np.sqrt(3) * scale / 24, method="sparse", tolerance=1e-4,
                        form_factors=FormFactorSettings(rays=MEDIUM_RAYS), gather_rays=gather_rays, refine_passes=1,
                         **more)


def image(result, scale: float, size: int = 64) -> np.ndarray:
    return render.render(result.geometry, result.node_irradiance, result.checked.scene.sky, camera(scale, size),
                         aa=2)


def lit_pixels(result, scale: float, size: int = 64) -> np.ndarray:
    """(h, w) bool: pixels that see lit geometry, neither on nor next to (3×3) the lamp,
    as bench/cycles_compare.py masks them: the render with no light shows emitters alone."""
    lamp = image(replace(result, node_irradiance=np.zeros_like(result.node_irradiance)), scale, size)
    near = np.pad(lamp.sum(axis=2) > 0, 1)
    near = np.any([near[1 + dy:near.shape[0] - 1 + dy, 1 + dx:near.shape[1] - 1 + dx]
                   for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0)
    return ~near


def block_error(image: np.ndarray, reference: np.ndarray, mask: np.ndarray, block: int = 8) -> float:
    """bench/cycles_compare.py's block error: relative L1 of block means over the blocks
    all of whose pixels are in ``mask`` and see light."""
    h, w = (n - n % block for n in image.shape[:2])
    means = lambda x: x[:h, :w].reshape(h // block, block, w // block, block, -1).mean(axis=(1, 3))
    inside = means((mask & (reference.sum(axis=2) > 0))[..., None].astype(float))[..., 0] == 1.0
    x, r = means(image)[inside], means(reference)[inside]
    return float(np.abs(x - r).sum() / r.sum())


@pytest.fixture(scope="module")
def references():
    """A reference bake per scene: 16× the gather rays, every patch sampled by them."""
    made = {}

    def reference(scale: float, gap: float):
        if (scale, gap) not in made:
            made[scale, gap] = bake(lamp_box(scale, gap), settings(scale, REFERENCE_RAYS, bright_patches=0))
        return made[scale, gap]
    return reference


# (scale m, gap m). The blotches grow with the gap against the box: sampled by rays alone,
# the first three were 0.43, 1.36 and 1.12 % off; the 30 m box's 20 mm gap 0.53 %.
BOXES = [(0.3, 0.0001), (0.3, 0.005), (3.0, 0.01), (30.0, 0.02)]


@pytest.mark.parametrize("scale, gap", BOXES)
def test_a_lamp_under_the_ceiling_leaves_no_blotches(references, scale, gap):
    """At the medium preset's 256 gather rays the 8×8-block error against 16× the rays is
    under 0.75 %, half the issue's 1.5 % against Cycles: the ceiling round the lamp is
    integrated, not found by chance (0.2-0.5 % now)."""
    reference = references(scale, gap)
    medium = bake(lamp_box(scale, gap), settings(scale, MEDIUM_RAYS), reuse=reference)
    assert len(medium.patches) == len(reference.patches)          # the same patches and solution
    np.testing.assert_array_equal(medium.solution.radiosity, reference.solution.radiosity)
    assert block_error(image(medium, scale), image(reference, scale), lit_pixels(reference, scale)) < 0.0075
    assert len(medium.bright.columns) > 0


@pytest.mark.parametrize("scale, gap", [(0.3, 0.0001), (30.0, 0.02)])
def test_the_bright_patches_are_counted_once(references, scale, gap):
    """Integrated exactly or found by rays, the light the nodes gather is the same: the
    chosen patches are left out of what the rays read. The mean over nodes agrees within
    the rays' noise (a patch counted twice would add its whole share, 5-20 %)."""
    reference = references(scale, gap)
    exact = bake(lamp_box(scale, gap), settings(scale, REFERENCE_RAYS), reuse=reference)
    chosen = exact.bright.columns
    assert exact.gather is reference.gather and len(chosen) > 0
    found = reference.gather.matrix.product(np.eye(len(reference.patches))[:, chosen])   # share of rays on them
    share = float((found * reference.solution.radiosity[chosen, 0]).sum()
                  / (reference.node_irradiance[:, 0] * np.pi).sum())
    assert share > 0.05                                             # counting them twice would show
    assert exact.node_irradiance.mean(axis=0) == pytest.approx(reference.node_irradiance.mean(axis=0), rel=0.005)


def test_an_even_light_chooses_no_patch():
    """A furnace, whose rays gather it exactly whatever they hit, integrates nothing more:
    taking a patch out would add the noise of how many rays hit it."""
    result = bake(samples.furnace_box(rho=0.7, emission=1.5),
                  BakeSettings(patch_size=0.25, method="sparse", tolerance=1e-9, gather_rays=64))
    assert len(result.bright.columns) == 0
    assert np.allclose(result.corner_radiance, 1.5 / (1 - 0.7), rtol=1e-2)


def test_choosing_gains_only_where_a_patch_outshines_what_is_gathered():
    landing = np.array([0.5, 0.3, 0.1, 0.1])
    exitance = np.array([[1.0] * 3, [1.0] * 3, [1.5] * 3, [40.0] * 3])
    assert bright.chosen(landing, exitance).tolist() == [3]
    assert bright.chosen(landing, exitance, most=0).tolist() == []
    assert bright.chosen(np.zeros(4), exitance).tolist() == []       # nothing seen: nothing gained
    # A lamp's hot spot a few times the mean is left to the rays (a room's, 4-6×, raised
    # its error when integrated), however much of the variance it holds.
    spot = np.array([[1.0] * 3, [1.0] * 3, [1.5] * 3, [5.0] * 3])
    mean = landing @ spot[:, 0] / landing.sum()
    assert bright.chosen(landing, spot).tolist() == [] and 5.0 < bright.BRIGHTER * mean
    assert bright.chosen(landing, spot, brighter=2.0).tolist() == [3]
    # A patch no ray found gains nothing, and is not chosen for a tie at zero.
    unseen = np.array([0.5, 0.5, 0.0, 0.0])
    assert bright.chosen(unseen, np.array([[0.0] * 3, [0.0] * 3, [2.0] * 3, [2.0] * 3])).tolist() == []


def test_a_re_solve_keeps_the_rows_and_gives_a_fresh_bakes_bits():
    """A brighter lamp chooses the same patches: their rows are reused (the lamp's own
    shadow rays are cast again, its light changed). New paints may choose others: only
    those cast rays. Either way the bits are a fresh bake's."""
    scene = lamp_box(3.0, 0.01)
    quick = replace(settings(3.0, 64), refine_passes=0, patch_size=0.25)
    first = bake(scene, quick)
    brighter = bake(replace(scene, emission=3 * scene.emission), quick, reuse=first)
    assert len(first.bright.columns) > 0 and brighter.bright is first.bright
    repainted = replace(scene, rho=np.where(scene.rho > 0, scene.rho[:, ::-1], 0.0))
    for again, fresh in ((brighter, bake(replace(scene, emission=3 * scene.emission), quick)),
                         (bake(repainted, quick, reuse=first), bake(repainted, quick))):
        np.testing.assert_array_equal(again.bright.columns, fresh.bright.columns)
        np.testing.assert_array_equal(again.corner_radiance, fresh.corner_radiance)


def sphere_of_quads(cuts: int = 4) -> Scene:
    """A cube's faces cut into cuts² quads with every corner pushed onto the unit sphere:
    convex, and every quad warped (its corners off one plane), two-sided."""
    polygons = []
    steps = np.linspace(-1, 1, cuts + 1)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            for i in range(cuts):
                for j in range(cuts):
                    quad = []
                    for a, b in ((i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)):
                        point = np.insert([steps[a], steps[b]], axis, sign)
                        quad.append(point / np.linalg.norm(point))
                    quad = np.array(quad)
                    outward = np.cross(quad[1] - quad[0], quad[2] - quad[0]) @ quad.mean(axis=0) > 0
                    polygons.append(quad if outward else quad[::-1])
    return Scene.from_polygons(polygons, rho=(0.6, 0.5, 0.4), two_sided=True, sky=np.ones(3))


def test_a_convex_shape_of_warped_quads_under_the_sky_shows_rho_times_the_sky(monkeypatch):
    """Outside, every node sees only sky: L = ρ·L_sky. The outside patches are integrated
    exactly at every node (chosen here by hand: no node's rays land on them, so the gather
    gains nothing from them and would choose none); a node on a warped quad sits off the
    quad's mean plane and must not see the quad itself (it saw it fill its hemisphere:
    1.4-1.6× the sky's light)."""
    outside = lambda landing, exitance, most: np.flatnonzero(np.max(exitance, axis=1) > 0)   # noqa: E731
    monkeypatch.setattr(bright, "chosen", outside)
    result = bake(sphere_of_quads(), BakeSettings(patch_size=1.0, method="sparse", gather_rays=64))
    assert len(result.bright.columns) > 0 and np.all(result.patches.side[result.bright.columns] > 0)
    assert np.allclose(result.corner_radiance, [0.6, 0.5, 0.4], rtol=1e-3)
