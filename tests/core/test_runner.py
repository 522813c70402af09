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
