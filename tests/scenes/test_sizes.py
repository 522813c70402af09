"""Sizes that cannot fit: a patch size or a render resolution past the memory budget is
refused by `python -m goral bake` before any work, in one line naming the fix (issue 22)."""

from __future__ import annotations

import re
import shutil
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: find the helpers
import blends  # noqa: E402

# Blender's start and the .blend's opening take about 2 s here; an export, a form-factor
# pass or a render, let alone an allocation of terabytes, take longer.
QUICK_SECONDS = 30
# The old code rendered 40000x40000 for hours; the test gives up long before.
PATIENCE = 60


@pytest.fixture()
def furnace(tmp_path) -> Path:
    copy = tmp_path / "furnace_box.blend"
    shutil.copy(blends.SAMPLES / "furnace_box.blend", copy)
    return copy


def refused_at_once(tmp_path: Path, *arguments) -> str:
    """Bake expecting a refusal before any work; returns its one error line."""
    before = {p.name: blends.digest(p) for p in tmp_path.iterdir() if p.is_file()}
    clock = time.perf_counter()
    done = blends.bake(*arguments, "--no-cache", "--workers", "0", cwd=tmp_path, timeout=PATIENCE)
    seconds = time.perf_counter() - clock
    assert done.returncode == 2, done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("goral: error:")]
    assert errors == [blends.last_line(done)] and "Traceback" not in done.stderr, done.stderr
    stages = [line for line in done.stderr.splitlines()
              if line.split(":")[0] in ("export", "form factors", "solve", "final gather", "render")
              or "memory budget" in line and "method" in line and "goral: error" not in line]
    assert stages == [], done.stderr                                  # no stage began, no plan was printed
    assert seconds < QUICK_SECONDS, seconds
    after = {p.name: blends.digest(p) for p in tmp_path.iterdir() if p.is_file()}
    assert after == before                                            # nothing written, the input untouched
    return errors[0]


def test_a_patch_size_no_memory_holds_is_refused_at_once_with_the_size_that_fits(tmp_path, furnace):
    line = refused_at_once(tmp_path, furnace, "--patch-size", "1e-6")
    # The furnace's six 1 m faces, 10⁶ × 10⁶ patches each on both sides (they emit, so their
    # backs do too, as in Cycles, whatever their Backface Culling), 4× that refined (medium).
    assert re.fullmatch(r"goral: error: 12000000000000 patches by the sparse method need about [\d.,e+]+ TiB "
                        r"\(refined up to 48000000000000 elements\), more than the memory budget of [\d.]+ GiB: "
                        r"raise --patch-size to at least [\d.]+, or raise --memory-budget if the machine has "
                        r"the memory", line), line


def test_a_render_no_memory_holds_is_refused_at_once_with_the_resolution_that_fits(tmp_path, furnace):
    line = refused_at_once(tmp_path, furnace, "--patch-size", "0.5", "--render", "x.png",
                           "--resolution", "40000x40000", "--memory-budget", "4GiB")
    # 40000² pixels: the float image alone is 19 GB, its tiles as much again, the PNG's copies more.
    assert re.fullmatch(r"goral: error: a 40000x40000 render at 4x4 samples a pixel needs about (\d+)\.\d\d GiB on "
                        r"top of the bake's \d+ MiB, more than the memory budget of 4.00 GiB: render at most "
                        r"(\d+)x\2 \(--resolution \2x\2\), or raise --memory-budget if the machine has the memory",
                        line), line
    assert int(re.search(r"about (\d+)", line).group(1)) >= 2 * 40000 ** 2 * 12 / 2 ** 30


def test_a_bake_at_the_patch_size_named_still_bakes(tmp_path, furnace):
    budget = ["--memory-budget", "40MiB", "--refine", "0"]
    line = refused_at_once(tmp_path, furnace, "--patch-size", "1e-6", *budget)
    least = float(re.search(r"--patch-size to at least ([\d.]+),", line).group(1))
    # Two digits rounded up: a fifth below the size named is below the smallest that fits.
    assert "more than the memory budget of 40 MiB" in refused_at_once(tmp_path, furnace, "--patch-size",
                                                                     str(least / 1.2), *budget)
    done = blends.bake(furnace, "--patch-size", str(least), *budget, "--no-cache", "--workers", "0",
                       "--report", tmp_path / "r.json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert blends.report(tmp_path / "r.json")["patches"] > 0
    plan = next(line for line in done.stderr.splitlines() if "memory budget" in line)
    assert plan.endswith("of the 40 MiB memory budget"), plan


def test_a_render_at_the_resolution_named_still_renders(tmp_path, furnace):
    budget = ["--patch-size", "0.5", "--memory-budget", "120MiB", "--aa", "1"]
    line = refused_at_once(tmp_path, furnace, *budget, "--render", "x.png", "--resolution", "40000x20000")
    width, height = map(int, re.search(r"--resolution (\d+)x(\d+)", line).groups())
    assert 300 < width < 40000 and abs(width - 2 * height) <= 1      # the same shape
    done = blends.bake(furnace, *budget, "--render", tmp_path / "x.png", "--resolution", f"{width}x{height}",
                       "--no-cache", "--workers", "0", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "x.png").is_file()
