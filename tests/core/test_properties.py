"""The engine on random scenes (hypothesis): it returns finite, non-negative light that
no patch exceeds the closed-form bound of, or it raises a GoralError naming the problem."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from goral.core.bake import BakeSettings, bake
from goral.core.errors import GoralError
from goral.core.formfactors import FormFactorSettings
from goral.core.scene import Scene

coordinate = st.floats(-2.0, 2.0, allow_nan=False)
edge = st.floats(-1.0, 1.0, allow_nan=False)
band = st.floats(0.0, 0.95, allow_nan=False)


@st.composite
def quads(draw):
    """A parallelogram c ± u ± v, any size, orientation and flatness (degenerate too)."""
    centre = np.array(draw(st.tuples(coordinate, coordinate, coordinate)))
    u = np.array(draw(st.tuples(edge, edge, edge)))
    v = np.array(draw(st.tuples(edge, edge, edge)))
    return np.array([centre - u - v, centre + u - v, centre + u + v, centre - u + v])


@st.composite
def scenes(draw):
    count = draw(st.integers(1, 6))
    polygons = [draw(quads()) for _ in range(count)]
    rho = np.array([draw(st.tuples(band, band, band)) for _ in range(count)])
    glowing = draw(st.lists(st.booleans(), min_size=count, max_size=count))
    strength = np.array([draw(st.floats(0.0, 5.0, allow_nan=False)) if g else 0.0 for g in glowing])
    two_sided = draw(st.lists(st.booleans(), min_size=count, max_size=count))
    return Scene.from_polygons(polygons, rho, strength[:, None] * np.ones(3), two_sided=np.array(two_sided))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_random_scenes_give_bounded_finite_light_or_a_clear_error(scene):
    try:
        result = bake(scene, BakeSettings(patch_size=0.4, gather_rays=0,
                                          form_factors=FormFactorSettings(samples=1)))
    except GoralError as error:
        assert str(error) and "\n" not in str(error)
        return
    radiance = result.corner_radiance
    assert np.isfinite(radiance).all() and radiance.min() >= -1e-9
    # B = E + ρFB with rows of F summing to at most 1: no radiance above L_e / (1 − ρ) at
    # the brightest emission and reflectance, and nothing at all without emission.
    emission, rho = scene.emission.max(), scene.rho.max()
    assert radiance.max() <= emission / (1.0 - rho) * (1 + 1e-6) + 1e-12
