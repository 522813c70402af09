"""A long session: many bakes in one Blender, as an artist's day has them.

50 bakes of the sample Cornell box through the operators, alternating In Blender and
Local Workers, one of them cancelled half-way: every bake gives the same bits, and the
process's memory, threads, open files and child processes come back to where they
were after the first bakes (that warmed the caches, imports and thread pools).
"""

import os
import shutil
import time
from pathlib import Path
from types import SimpleNamespace

import bpy
import numpy as np
import psutil
import pytest

from goral.addon import job, operators, preferences

SAMPLES = Path(__file__).resolve().parents[2] / "sample_scenes"
# 50 in `make test` on Blender 5.3; its run on 4.5 LTS makes the session shorter (see the
# Makefile): the same bits and nothing left behind on that Blender need no fifty bakes.
BAKES = int(os.environ.get("GORAL_SOAK_BAKES", "50"))
RSS_GROWTH = 64 << 20          # bytes the resident set may grow over the session


class Operator(SimpleNamespace):
    def __init__(self):
        super().__init__(reports=[], _timer=None)

    def report(self, kinds, message):
        self.reports.append((set(kinds), message))


def colours(scene) -> bytes:
    values = []
    for obj in sorted((o for o in scene.objects if o.type == "MESH"), key=lambda o: o.name):
        attribute = obj.data.color_attributes["Goral"]
        data = np.empty(len(attribute.data) * 4, np.float32)
        attribute.data.foreach_get("color", data)
        values.append(data)
    return np.concatenate(values).tobytes()


def level(process: psutil.Process) -> dict:
    return {"rss": process.memory_info().rss, "threads": process.num_threads(), "files": process.num_fds(),
            "children": len(process.children(recursive=True))}


def cancel_half_way(context) -> None:
    context.scene.goral.quality = "HIGH"
    operator = Operator()
    assert operators.start(operator, context)
    while not (job.running.progress.stage == "form_factors" and job.running.progress.done > 0):
        assert operators.GORAL_OT_bake.modal(operator, context, SimpleNamespace(type="TIMER")) == {"RUNNING_MODAL"}
        time.sleep(0.02)
    outcome = operators.GORAL_OT_bake.modal(operator, context, SimpleNamespace(type="ESC"))
    while outcome == {"RUNNING_MODAL"}:              # "Cancelling…" until the thread has stopped
        time.sleep(0.02)
        outcome = operators.GORAL_OT_bake.modal(operator, context, SimpleNamespace(type="TIMER"))
    assert outcome == {"CANCELLED"} and job.running is None
    context.scene.goral.quality = "DRAFT"


def test_fifty_bakes_in_one_session_give_the_same_bits_and_leave_nothing_growing(tmp_path):
    path = tmp_path / "cornell_box.blend"
    shutil.copy(SAMPLES / "cornell_box.blend", path)
    bpy.ops.preferences.addon_enable(module="goral")
    process = psutil.Process()
    try:
        bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False)
        scene = bpy.context.scene
        scene.goral.quality, scene.goral.use_cache = "DRAFT", False
        prefs = preferences.get()
        prefs.local_workers, prefs.worker_memory = 1, 1.0
        first, levels = None, []
        for index in range(BAKES):
            prefs.farm = "HERE" if index % 2 == 0 else "LOCAL"
            if index == BAKES // 2:
                cancel_half_way(bpy.context)
            assert bpy.ops.goral.bake() == {"FINISHED"}
            baked = colours(scene)
            first = first or baked
            assert baked == first, f"bake {index} ({prefs.farm}) differs"
            for _ in range(50):                       # the farm's processes are being reaped
                if not process.children(recursive=True):
                    break
                time.sleep(0.1)
            levels.append(level(process))
        prefs.farm = "HERE"
    finally:
        bpy.ops.preferences.addon_disable(module="goral")
    settled, end = levels[1], levels[-1]               # after one bake of each kind
    assert end["children"] == 0
    assert end["threads"] <= settled["threads"] + 2, levels
    assert end["files"] <= settled["files"] + 4, levels
    assert end["rss"] - settled["rss"] <= RSS_GROWTH, [(l["rss"] >> 20) for l in levels]
