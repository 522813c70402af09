"""Solvers against the furnace's closed form and against each other."""

import numpy as np
import pytest

from goral.core import solvers
from goral.core.bake import BakeSettings, bake
from goral.core.errors import SceneError
from goral.core.formfactors import FormFactorSettings
from goral.core.samples import cornell_box, furnace_box

METHODS = ["lu", "jacobi", "gauss_seidel", "progressive"]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("rho, tolerance", [(0.5, 5e-3), (0.9, 2e-2)])
def test_furnace_gives_emission_over_one_minus_rho(method, rho, tolerance):
    emitted_radiance = 2.0
    result = bake(furnace_box(rho=rho, emission=emitted_radiance),
                  BakeSettings(patch_size=0.25, solver=method, tolerance=1e-7))
    expected = np.pi * emitted_radiance / (1 - rho)   # exitance B = E / (1 - ρ), E = π·L_e
    assert np.allclose(result.solution.radiosity, expected, rtol=tolerance)
    # and at the corners, as radiance L = B / π
    assert np.allclose(result.corner_radiance, emitted_radiance / (1 - rho), rtol=tolerance)


@pytest.fixture(scope="module")
def cornell_system():
    result = bake(cornell_box(), BakeSettings(patch_size=0.1, form_factors=FormFactorSettings(samples=1)))
    return result.form_factors, result.patches.rho, result.emitted, result.patches.areas


@pytest.mark.parametrize("method", ["jacobi", "gauss_seidel", "progressive"])
def test_iterative_solvers_agree_with_lu_on_a_cornell_box(cornell_system, method):
    F, rho, emitted, areas = cornell_system
    exact = solvers.solve("lu", F, rho, emitted, areas)
    other = solvers.solve(method, F, rho, emitted, areas, tolerance=1e-7)
    assert other.iterations > 1 and other.residual < 1e-6
    assert np.abs(other.radiosity - exact.radiosity).max() <= 1e-4 * np.abs(exact.radiosity).max()
    lit = exact.radiosity > 1e-3 * exact.radiosity.max()
    assert np.allclose(other.radiosity[lit], exact.radiosity[lit], rtol=1e-4)


def test_lu_reports_one_iteration_and_its_residual(cornell_system):
    F, rho, emitted, areas = cornell_system
    result = solvers.solve("lu", F, rho, emitted, areas)
    assert result.iterations == 1 and result.residual < 1e-12
    assert result.residual == solvers.residual(np.asarray(F, float), rho, emitted, result.radiosity)


def test_solution_satisfies_the_system_by_hand():
    # Two facing patches: B1 = E1 + ρ1 F12 B2, B2 = E2 + ρ2 F21 B1, solved on paper.
    F = np.array([[0.0, 0.2], [0.4, 0.0]])
    rho = np.array([[0.5] * 3, [0.8] * 3])
    emitted = np.array([[1.0] * 3, [0.0] * 3])
    b1 = 1.0 / (1 - 0.5 * 0.2 * 0.8 * 0.4)
    b2 = 0.8 * 0.4 * b1
    for method in METHODS:
        result = solvers.solve(method, F, rho, emitted, tolerance=1e-12)
        assert np.allclose(result.radiosity[:, 0], [b1, b2], rtol=1e-9), method


def test_progressive_previews_converge_with_the_ambient_term(cornell_system):
    F, rho, emitted, areas = cornell_system
    exact = solvers.solve("lu", F, rho, emitted, areas).radiosity
    previews = []
    solvers.solve("progressive", F, rho, emitted, areas, tolerance=1e-6,
                  preview=lambda B, shots: previews.append((shots, B.copy())))
    assert len(previews) >= 3
    power = [(areas[:, None] * B).sum(axis=0) / (areas[:, None] * exact).sum(axis=0) for _, B in previews]
    assert np.all(np.abs(power[0] - 1) < 0.1)            # already close to the final light
    errors = [np.abs(B - exact).mean() for _, B in previews]
    assert errors[-1] < errors[0]


def test_ambient_term_is_exact_in_total_power_for_a_closed_uniform_box():
    # In a closed box of uniform ρ every unshot watt will still be reflected ρ/(1-ρ)
    # times over, which is exactly what Cohen's ambient term adds.
    result = bake(furnace_box(rho=0.7), BakeSettings(patch_size=0.25))
    F, rho, emitted, areas = (result.form_factors, result.patches.rho, result.emitted,
                              result.patches.areas)
    exact_power = (areas[:, None] * result.solution.radiosity).sum(axis=0)
    previews = []
    solvers.solve("progressive", F, rho, emitted, areas, tolerance=1e-6,
                  preview=lambda B, shots: previews.append((areas[:, None] * B).sum(axis=0)))
    # Exact but for the form factors' own reciprocity error (shooting uses columns of F).
    assert previews and np.allclose(previews, exact_power, rtol=3e-3)


def test_unknown_solver_lists_the_valid_ones(cornell_system):
    F, rho, emitted, areas = cornell_system
    with pytest.raises(SceneError, match="lu, jacobi, gauss_seidel, progressive"):
        solvers.solve("cholesky", F, rho, emitted, areas)


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="got"):
        solvers.solve("lu", np.zeros((3, 3)), np.zeros((2, 3)), np.zeros((3, 3)))


def test_the_live_preview_adds_one_bounce_per_jacobi_sweep_as_in_a_furnace(monkeypatch):
    """In a closed furnace of emission L and reflectance ρ, the light after the direct
    light and k bounces shows L·(1 + ρ + … + ρ^(k+1)) everywhere; the sweeps of the
    sparse method's Jacobi solve are those bounces, each shown as it ends."""
    import goral.core.bake as core_bake

    monkeypatch.setattr(core_bake, "PREVIEW_SECONDS", 0.0)
    rho, emission = 0.6, 1.5
    shown = []
    result = bake(furnace_box(rho=rho, emission=emission),
                  BakeSettings(patch_size=0.25, method="sparse", tolerance=1e-6, gather_rays=0),
                  preview=lambda what, corners: shown.append((what, corners.copy())))
    names = [what for what, _ in shown]
    assert names[0] == "direct light" and names[-1] == "solved"
    assert names[1:4] == ["1 bounce", "2 bounces", "3 bounces"]
    for k, (_, corners) in enumerate(shown[:-1]):
        expected = emission * sum(rho ** j for j in range(k + 2))
        assert np.allclose(corners, expected, rtol=1e-3), (k, corners.min(), corners.max(), expected)
    assert np.allclose(shown[-1][1], emission / (1 - rho), rtol=1e-3)
    assert len(shown) - 2 == result.solution.iterations


def test_a_direct_solve_previews_the_first_bounce_before_it_starts():
    rho, emission = 0.5, 1.0
    shown = []
    bake(furnace_box(rho=rho, emission=emission), BakeSettings(patch_size=0.25, solver="lu", gather_rays=0),
         preview=lambda what, corners: shown.append((what, corners.copy())))
    assert [what for what, _ in shown] == ["direct light", "one bounce", "solved"]
    # Emitters' light reaches the others through F here: no lamps, so direct light shows L alone.
    for (_, corners), expected in zip(shown, [emission, emission * (1 + rho), emission / (1 - rho)]):
        assert np.allclose(corners, expected, rtol=2e-3), (corners.min(), corners.max(), expected)


@pytest.mark.parametrize("method", METHODS)
def test_a_closed_furnace_that_reflects_everything_has_no_solution_and_says_so(method):
    """ρ = 1 with nothing escaping: I − ρF is singular and light never settles. Every
    solver's bake says so before solving (each row of ρF keeps all it gathers), with
    what to change, instead of handing back colours or sweeping to its limit."""
    with pytest.raises(SceneError, match="reflect all of it and none escapes") as raised:
        bake(furnace_box(rho=1.0, emission=1.0), BakeSettings(patch_size=0.5, solver=method, tolerance=1e-6))
    assert str(raised.value).startswith("every surface reflects all the red light it gathers")


@pytest.mark.parametrize("method", METHODS)
def test_the_solvers_themselves_refuse_a_system_without_a_steady_state(method):
    """Without the bake's check: LU finds I − ρF singular, the iterative solvers stop at
    their limit short of the tolerance, and each says so with what to change."""
    F = np.full((4, 4), 0.25)                       # four patches that see only each other
    with pytest.raises(SceneError, match="reflect all of it and none escapes") as raised:
        solvers.solve(method, F, np.ones((4, 3)), np.ones((4, 3)), np.ones(4), 1e-6, max_iterations=200)
    expected = "singular" if method == "lu" else "did not converge: residual"
    assert expected in str(raised.value)


def test_a_closed_furnace_just_below_full_reflection_solves_to_its_closed_form():
    rho = 1.0 - 1e-4                                # kept share 1 − 1e-4: not refused
    result = bake(furnace_box(rho=rho, emission=1.0), BakeSettings(patch_size=0.5, solver="lu"))
    np.testing.assert_allclose(result.solution.radiosity, np.pi / (1.0 - rho), rtol=1e-3)


def test_checked_refuses_non_finite_negative_and_unconverged_solutions():
    ok = solvers.Solution(np.ones((2, 3)), "jacobi", 5, 1e-7)
    assert solvers.checked(ok, 1e-6) is ok
    for bad, words in [(solvers.Solution(np.full((2, 3), np.nan), "lu", 1, 0.0), "non-finite"),
                       (solvers.Solution(np.array([[1.0] * 3, [-0.5] * 3]), "lu", 1, 0.0), "negative"),
                       (solvers.Solution(np.ones((2, 3)), "jacobi", 10_000, 1e-4), "did not converge")]:
        with pytest.raises(SceneError, match=words):
            solvers.checked(bad, 1e-6)
