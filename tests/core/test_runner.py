"""The in-process runner: jobs on threads give the sequential results, in order, and a
failure stops the stage instead of running it to the end."""

import threading
import time

import pytest

from goral.core.bake import Here


def test_threads_give_the_results_in_job_order_and_count_every_job():
    done = []
    results = Here(threads=2)(lambda i: (time.sleep(0.001 * (i % 3)), i * i)[1], [(i,) for i in range(20)], done.append)
    assert results == [i * i for i in range(20)] == Here(threads=1)(lambda i: i * i, [(i,) for i in range(20)])
    assert done == list(range(1, 21))


def test_a_failing_job_stops_the_stage_before_the_jobs_behind_it_start():
    started = []
    lock = threading.Lock()

    def job(i):
        with lock:
            started.append(i)
        if i == 1:
            raise ValueError("job 1 failed")
        time.sleep(0.05)
        return i

    with pytest.raises(ValueError, match="job 1 failed"):
        Here(threads=2)(job, [(i,) for i in range(40)])
    assert len(started) < 10


@pytest.mark.parametrize("limit, expected", [("max 100000", None), ("150000 100000", 2), ("50000 100000", 1),
                                             ("garbage", None)])
def test_usable_cores_follow_affinity_and_the_cgroup_quota(tmp_path, monkeypatch, limit, expected):
    import os

    from goral.core import bake as core_bake

    cpu_max = tmp_path / "cpu.max"
    cpu_max.write_text(limit + "\n")
    monkeypatch.setattr(core_bake, "CGROUP_CPU_MAX", cpu_max)
    affinity = len(os.sched_getaffinity(0))
    assert core_bake.usable_cores() == (affinity if expected is None else min(affinity, expected))
