"""What `goral check` measures, on arrays whose answers are known: scaled radiance, noise
that cancels in block means, renders that are not finite, and the JUnit report's shape."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from goral.core.errors import GoralError
from goral.core.check import drift, junit, tolerances

LIMITS = tolerances.Tolerances(objects=0.02, per_object={"Floor": 0.1}, pixels=0.1, blocks=0.02)


def test_each_band_of_each_object_is_its_relative_change_against_that_object_s_limit():
    before = {"Floor": np.array([0.2, 0.4, 0.1]), "Wall": np.array([0.5, 0.5, 0.5])}
    after = {"Floor": np.array([0.218, 0.4, 0.1]), "Wall": np.array([0.5, 0.5, 0.4905])}
    found = {(m.test, m.band): m for m in drift.compare_objects(before, after, LIMITS)}
    assert len(found) == 6
    assert found["Floor", "R"].change == pytest.approx(0.09) and not found["Floor", "R"].drifted  # its own 10 %
    assert found["Wall", "B"].change == pytest.approx(-0.019) and not found["Wall", "B"].drifted
    after["Wall"] = np.array([0.5, 0.5, 0.48])
    found = {(m.test, m.band): m for m in drift.compare_objects(before, after, LIMITS)}
    assert found["Wall", "B"].drifted and not found["Wall", "G"].drifted
    after["Wall"] = np.array([0.5, np.nan, 0.5])                      # not a number is never a pass
    assert [m.band for m in drift.compare_objects(before, after, LIMITS) if m.drifted] == ["G"]


def test_a_render_scaled_by_five_percent_changes_five_percent_per_pixel_and_per_block():
    rng = np.random.default_rng(0)
    before = rng.uniform(0.2, 1.0, (48, 64, 3)).astype(np.float32)
    measures, heat = drift.compare_renders(before, before * 1.05, LIMITS)
    floor = drift.PIXEL_FLOOR * before.sum(axis=2).mean()
    expected = 0.05 * before.sum(axis=2) / (before.sum(axis=2) + floor)     # Σ|Δ| / (Σ|before| + floor)
    assert heat.shape == (48, 64) and np.allclose(heat, expected, rtol=1e-5)
    pixels, blocks = measures
    assert pixels.change == pytest.approx(expected.mean(), rel=1e-5) and not pixels.drifted
    assert blocks.change == pytest.approx(0.05 * 1 / (1 + drift.PIXEL_FLOOR), rel=0.02) and blocks.drifted


def test_noise_that_averages_out_in_blocks_moves_pixels_not_blocks():
    before = np.full((64, 64, 3), 0.5, np.float32)
    signs = np.where(np.indices((64, 64)).sum(axis=0) % 2, 1.0, -1.0)[..., None]   # a checkerboard of ±20 %
    pixels, blocks = drift.compare_renders(before, before * (1 + 0.2 * signs), LIMITS)[0]
    assert pixels.change == pytest.approx(0.2 / (1 + drift.PIXEL_FLOOR), rel=1e-5)
    assert blocks.change == pytest.approx(0.0, abs=1e-6)


def test_block_means_cut_the_view_in_an_8_by_8_grid_whatever_its_size():
    image = np.arange(20 * 12 * 3, dtype=np.float64).reshape(12, 20, 3)
    blocks = drift.block_means(image)
    assert blocks.shape == (8, 8, 3)
    assert blocks.mean(axis=(0, 1)) == pytest.approx(image.mean(axis=(0, 1)), rel=0.05)
    assert drift.block_means(image[:3, :5]).shape == (3, 5, 3)               # smaller than the grid
    assert np.array_equal(drift.block_means(image[:3, :5]), image[:3, :5])


def test_a_render_that_is_not_finite_or_of_another_size_never_passes():
    before = np.full((8, 8, 3), 0.5, np.float32)
    after = before.copy()
    after[2, 3, 1] = np.inf
    assert all(m.drifted for m in drift.compare_renders(before, after, LIMITS)[0])
    with pytest.raises(GoralError, match="the render is 8x4 and the baseline's 8x8"):
        drift.compare_renders(before, before[:4], LIMITS)


def test_limits_parse_as_fractions_or_percentages_and_the_last_of_each_wins():
    assert tolerances.object_limit("2%") == (None, pytest.approx(0.02))
    assert tolerances.object_limit("Shelf=A=0.05") == ("Shelf=A", 0.05)     # the name may hold "="
    assert tolerances.image_limit("blocks=3%") == ("blocks", pytest.approx(0.03))
    for bad in ("-1", "0", "nan", "Floor=", "lots"):
        with pytest.raises(ValueError, match="--tolerance must look like"):
            tolerances.object_limit(bad)
    with pytest.raises(ValueError, match="--image-tolerance must look like"):
        tolerances.image_limit("edges=0.1")
    asked = tolerances.tolerances([(None, 0.01), ("Floor", 0.2), (None, 0.03)], [("pixels", 0.4)])
    limits = asked.resolved("medium")
    assert (limits.objects, limits.of("Floor"), limits.pixels) == (0.03, 0.2, 0.4)
    assert limits.blocks == tolerances.DEFAULTS["medium"].blocks


def test_the_junit_report_counts_a_testcase_per_object_and_fails_the_drifted_one():
    before = {"Floor": np.array([0.2, 0.2, 0.2]), "Wall": np.array([0.5, 0.5, 0.5])}
    after = {"Floor": np.array([0.2, 0.2, 0.2]), "Wall": np.array([0.55, 0.5, 0.5])}
    limits = tolerances.Tolerances().resolved("medium")
    measures = drift.compare_objects(before, after, limits)
    image = np.full((8, 8, 3), 0.5, np.float32)
    measures += drift.compare_renders(image, image, limits)[0]
    root = ET.fromstring(ET.tostring(junit.report("room", measures, 2.5, {"patches": "10 -> 10"}).getroot()))
    assert (root.tag, root.get("tests"), root.get("failures"), root.get("errors")) == ("testsuites", "3", "1", "0")
    suite = root.find("testsuite")
    assert [suite.get(key) for key in ("name", "tests", "failures", "time")] == ["room", "3", "1", "2.500"]
    cases = {case.get("name"): case for case in suite.iter("testcase")}
    assert set(cases) == {"Floor", "Wall", "render"}
    assert cases["Floor"].find("failure") is None and cases["render"].find("failure") is None
    failure = cases["Wall"].find("failure")
    assert failure.get("message") == f"Wall drifted: R +10.00 % (limit {100 * limits.objects:.3g} %)"
