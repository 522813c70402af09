"""The farm with real worker processes on loopback: same bits on any worker count, survives a
killed worker, and says clearly when there is no farm to run on."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from goral.core import render
from goral.core.bake import BakeSettings, bake, form_factor_matrix, run_here, usable_cores
from goral.core.errors import FarmError
from goral.core.formfactors import FormFactorSettings
from goral.core.geometry import PatchGeometry
from goral.core.patches import subdivide
from goral.core.samples import cornell_box, cornell_camera
from goral.core.scene import check
from goral.farm.local import LocalFarm
from goral.farm.session import farm_runner

SETTINGS = BakeSettings(patch_size=0.08, form_factors=FormFactorSettings(block_rows=16))


def baked(run):
    """A bake and its image; F is fetched while the farm that holds its blocks still runs."""
    result = bake(cornell_box(), SETTINGS, run=run)
    image = render.render(result.geometry, result.node_irradiance, np.zeros(3), cornell_camera(48, 48),
                          aa=2, run=run)
    result.F = result.form_factors
    return result, image


@pytest.fixture(scope="module")
def in_process():
    return baked(run_here)


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_any_worker_count_gives_the_same_bits(in_process, workers):
    expected, expected_image = in_process
    with farm_runner(workers=workers) as run:
        result, image = baked(run)
    assert np.array_equal(result.F, expected.F)
    assert np.array_equal(result.corner_radiance, expected.corner_radiance)
    assert np.array_equal(image, expected_image)


SPARSE = BakeSettings(patch_size=0.08, method="sparse", gather_rays=16,
                      form_factors=FormFactorSettings(rays=64, block_rows=16))


@pytest.fixture(scope="module")
def sparse_in_process():
    return bake(cornell_box(), SPARSE)


def test_a_sparse_bake_gives_the_same_bits_on_any_worker_count_and_after_a_kill(sparse_in_process):
    expected = sparse_in_process
    for workers in (1, 2, 3):
        with farm_runner(workers=workers) as run:
            result = bake(cornell_box(), SPARSE, run=run)
            assert np.array_equal(result.form_factors, expected.form_factors)
        assert np.array_equal(result.solution.radiosity, expected.solution.radiosity)
        assert np.array_equal(result.corner_radiance, expected.corner_radiance)
    with LocalFarm(workers=3) as farm, farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
        victim = farm.worker_processes()[1]

        def kill_once(stage, done, total):
            if stage == "form_factors" and done >= 2 and victim.poll() is None:
                victim.send_signal(signal.SIGKILL)

        result = bake(cornell_box(), SPARSE, run=run, progress=kill_once)
    assert victim.poll() is not None
    assert np.array_equal(result.corner_radiance, expected.corner_radiance)


def test_jacobi_on_the_bake_s_own_farm_sweeps_here_with_no_round_trip_a_sweep(sparse_in_process):
    """F's rows made on the bake's local farm come here once for the Jacobi sweeps: the
    scheduler's task stream shows no product job per sweep, only the three after the solve
    (irradiance, the bright patches' choice and the final gather), and the bits are those of
    the bake in one process."""
    from distributed import get_task_stream

    from goral.farm.session import OnDemandFarm

    expected = sparse_in_process
    with OnDemandFarm(workers=1) as run:
        run.start()
        with get_task_stream(run._runner.client) as stream:
            result = bake(cornell_box(), SPARSE, run=run)
    products = [task for task in stream.data if "block_product" in str(task["key"])]
    sweeps = result.solution.iterations
    assert result.solution.method == "jacobi" and sweeps >= 4, result.solution
    assert any("compute_sparse" in str(task["key"]) or "compute_block" in str(task["key"])
               for task in stream.data)                               # F was made on the farm...
    assert len(products) == 3, [task["key"] for task in products]    # ...and swept here
    assert np.array_equal(result.solution.radiosity, expected.solution.radiosity)
    assert np.array_equal(result.corner_radiance, expected.corner_radiance)


def test_a_worker_killed_during_form_factors_changes_nothing(in_process):
    expected, _ = in_process
    with LocalFarm(workers=3) as farm, farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
        victim = farm.worker_processes()[1]

        def kill_once(stage, done, total):
            if stage == "form_factors" and done >= 2 and victim.poll() is None:
                os.kill(victim.pid, signal.SIGKILL)

        result = bake(cornell_box(), SETTINGS, run=run, progress=kill_once)
        assert victim.poll() is not None                 # it really died mid-stage
        F = result.form_factors
    assert np.array_equal(F, expected.F)
    assert np.array_equal(result.corner_radiance, expected.corner_radiance)


def test_a_farm_that_loses_every_worker_finishes_on_a_new_one(in_process):
    # What the lost workers held (the scene, F's blocks) is made again from the jobs.
    expected, _ = in_process
    with LocalFarm(workers=1) as farm, farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
        victim, = farm.worker_processes()
        replacement = []

        def replace_once(stage, done, total):
            if stage == "form_factors" and done >= 2 and not replacement:
                os.kill(victim.pid, signal.SIGKILL)
                replacement.append(subprocess.Popen(
                    [sys.executable, "-m", "goral", "worker", "--scheduler", farm.address, "--nthreads", "1",
                     "--tls-dir", str(farm.tls_dir)],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

        try:
            result = bake(cornell_box(), SETTINGS, run=run, progress=replace_once)
            F = result.form_factors
        finally:
            for worker in replacement:
                worker.kill()
                worker.wait(timeout=30)
    assert replacement and victim.poll() is not None
    assert np.array_equal(F, expected.F)
    assert np.array_equal(result.corner_radiance, expected.corner_radiance)


def test_a_scheduler_without_workers_gives_up_after_the_timeout():
    with LocalFarm(workers=1) as farm:
        for worker in farm.worker_processes():
            worker.kill()
            worker.wait(timeout=30)
        with pytest.raises(FarmError, match="no worker"):
            with farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir, timeout=3) as run:
                bake(cornell_box(), SETTINGS, run=run)


def test_an_unreachable_scheduler_is_a_farm_error_that_leaves_no_thread_behind():
    import threading

    before = set(threading.enumerate())
    for _ in range(2):  # a Blender session may try again and again
        with pytest.raises(FarmError, match="cannot reach the scheduler at tcp://127.0.0.1:9"):
            with farm_runner(scheduler="tcp://127.0.0.1:9", timeout=2):
                pass
    assert set(threading.enumerate()) <= before


def test_bake_exits_3_when_the_farm_is_unreachable(tmp_path):
    source = Path(__file__).resolve().parents[2] / "sample_scenes" / "furnace_box.blend"
    done = subprocess.run([sys.executable, "-m", "goral", "bake", str(source), "-o", str(tmp_path / "o.blend"),
                           "--scheduler", "tcp://127.0.0.1:9", "--timeout", "2", "--no-cache"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 3, done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith("goral: error: cannot reach the scheduler")
    assert not (tmp_path / "o.blend").exists()


def test_a_worker_whose_scheduler_never_answers_gives_up_after_its_death_timeout():
    """A batch job's worker (dask-jobqueue passes --death-timeout 60) does not hold its
    slot forever when the head node is gone: exit 3, one line naming the address."""
    done = subprocess.run([sys.executable, "-m", "goral", "worker", "tcp://127.0.0.1:9", "--death-timeout", "1"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 3, done.stderr
    assert done.stderr.strip().splitlines()[-1] == (
        "goral: error: no scheduler answered at tcp://127.0.0.1:9 within 1 s (--death-timeout): check the "
        "address, and that the scheduler runs")


def test_two_bakes_at_once_on_one_farm_match_bakes_alone(in_process):
    from concurrent.futures import ThreadPoolExecutor

    expected, _ = in_process
    other_settings = BakeSettings(patch_size=0.1, form_factors=FormFactorSettings(block_rows=16, seed=3))
    alone = bake(cornell_box(), other_settings)
    with LocalFarm(workers=2) as farm:
        def bake_on_farm(settings):
            with farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
                return bake(cornell_box(), settings, run=run).form_factors
        with ThreadPoolExecutor(2) as pool:
            first, second = pool.map(bake_on_farm, [SETTINGS, other_settings])
    assert np.array_equal(first, expected.F)
    assert np.array_equal(second, alone.form_factors)


def test_a_worker_can_live_in_a_blender_python(tmp_path):
    # The worker process imports bpy first, as a headless Blender running Goral would.
    with LocalFarm(workers=1) as farm:
        script = ("import bpy, sys; from goral.farm.services import run_worker; "
                  "from goral.farm.security import security_for; "
                  f"run_worker({farm.address!r}, name='blender', "
                  f"security=security_for('worker', {str(farm.tls_dir)!r}))")
        blender = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.DEVNULL)
        try:
            with farm.client() as client:
                client.wait_for_workers(2, timeout=60)
                names = {w["name"] for w in client.scheduler_info()["workers"].values()}
                assert "blender" in names
                where = client.run(lambda: "bpy" in sys.modules)
                assert sorted(where.values()) == [False, True]
            with farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
                result = bake(cornell_box(), SETTINGS, run=run)
            assert np.isfinite(result.corner_radiance).all()
        finally:
            blender.terminate()
            blender.wait(timeout=30)


def test_jobs_are_handed_out_as_workers_free_up_never_all_at_once():
    """What lets a fast machine take more jobs than a slow one (bench/balance.py measures
    the shares): the farm never holds more than IN_FLIGHT jobs per worker thread of a stage."""
    from goral.farm.runner import IN_FLIGHT

    with LocalFarm(workers=2) as farm, farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
        held = []

        def look(stage, done, total):
            if stage == "form_factors":
                held.append(sum(len(keys) for keys in run.client.processing().values()))

        settings = BakeSettings(patch_size=0.05, form_factors=FormFactorSettings(block_rows=8))
        bake(cornell_box(), settings, run=run, progress=look)
    assert len(held) >= 50 and 1 <= max(held) <= IN_FLIGHT * 2, (len(held), max(held))   # 2 threads


def test_an_open_scheduler_without_tls_refuses_to_start():
    done = subprocess.run([sys.executable, "-m", "goral", "scheduler", "--host", "0.0.0.0", "--port", "0"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("goral: error:") and "remote code execution" in last and "--tls-dir" in last


def test_the_scheduler_serves_its_dashboard_on_loopback_when_asked(tmp_path):
    import urllib.request

    scheduler = subprocess.Popen([sys.executable, "-m", "goral", "scheduler", "--port", "0", "--dashboard"],
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in scheduler.stdout:
            if "dashboard" in line and "goral:" in line:
                break
        assert "dashboard at http://127.0.0.1:" in line, line
        url = line.split("dashboard at ", 1)[1].strip()
        with urllib.request.urlopen(url, timeout=30) as page:
            assert page.status == 200 and b"Dask" in page.read()
    finally:
        scheduler.terminate()
        scheduler.wait(timeout=30)


def test_farm_certs_command_writes_a_ca_and_three_identities(tmp_path):
    done = subprocess.run([sys.executable, "-m", "goral", "farm-certs", str(tmp_path / "tls")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    names = sorted(p.name for p in (tmp_path / "tls").iterdir())
    assert names == sorted(["ca.pem", "scheduler.pem", "scheduler-key.pem", "worker.pem", "worker-key.pem",
                            "client.pem", "client-key.pem"])
    again = subprocess.run([sys.executable, "-m", "goral", "farm-certs", str(tmp_path / "tls")],
                           capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "already exists" in again.stderr


def no_editable(script: str) -> str:
    """A Python snippet run without this checkout's editable install of goral."""
    return ("import sys; sys.meta_path = [f for f in sys.meta_path "
            "if 'editable' not in getattr(f, '__module__', '')]\n" + script)


@pytest.fixture
def stale_worker(tmp_path):
    """Starts, on a farm, a worker running a copy of Goral one comment apart from this one."""

    stale = tmp_path / "stale" / "goral"
    shutil.copytree(Path(__file__).resolve().parents[2], stale,
                    ignore=shutil.ignore_patterns(".venv", ".venv-lts", ".git", "out", "tests", "sample_scenes",
                                                  "bench", "build", "dist"))
    with open(stale / "core" / "errors.py", "a") as source:
        source.write("\n# an older build of Goral\n")
    started = []

    def start(farm: LocalFarm) -> subprocess.Popen:
        script = no_editable(f"sys.path.insert(0, {str(stale.parent)!r})\n"
                             "from goral.farm.services import run_worker\n"
                             "from goral.farm.security import security_for\n"
                             f"run_worker({farm.address!r}, name='stale', "
                             f"security=security_for('worker', {str(farm.tls_dir)!r}))")
        started.append(subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.DEVNULL))
        return started[-1]

    yield start
    for worker in started:
        worker.terminate()
        worker.wait(timeout=30)


def test_a_farm_of_other_goral_code_only_is_refused(stale_worker):
    with LocalFarm(workers=1) as farm:
        farm.worker_processes()[0].kill()
        stale_worker(farm)
        with farm.client() as client:
            for _ in range(100):
                names = {w["name"] for w in client.scheduler_info()["workers"].values()}
                if names == {"stale"}:
                    break
                time.sleep(0.1)
        with pytest.raises(FarmError, match=r"worker tls://127\.0\.0\.1:\d+ runs Goral 0\.1\.0 \(code "):
            with farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir):
                pass


def test_a_worker_of_other_code_beside_good_ones_gets_no_job(in_process, stale_worker):
    """It is checked where it runs (sources, numpy, embreex, BLAS) and never offered a job;
    the bake runs on the good worker and gives the same bits."""
    expected, _ = in_process
    with LocalFarm(workers=1) as farm:
        stale_worker(farm)
        with farm.client() as client:
            client.wait_for_workers(2, timeout=60)
        with farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
            result = bake(cornell_box(), SETTINGS, run=run)
            F = result.form_factors
            ran = {name: sum(1 for entry in run.client.run(lambda dask_worker: [
                       k for k in dask_worker.state.tasks if str(k).startswith("goral.")])[address])
                   for address, info in run.client.scheduler_info()["workers"].items()
                   for name in [info["name"]]}
    assert np.array_equal(F, expected.F)
    assert ran["stale"] == 0 and ran["local-0"] > 0, ran


def test_a_worker_of_other_code_that_joins_mid_bake_gets_no_job(stale_worker):
    """The good worker killed and a stale one started mid-bake: the jobs wait for a worker
    of this code, and the bake ends within its timeout saying so, not run on the stale one."""
    with LocalFarm(workers=1) as farm:
        good, = farm.worker_processes()
        with farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir, timeout=5) as run:

            def swap(stage, done, total):
                if stage == "form_factors" and done >= 2 and good.poll() is None:
                    good.kill()
                    stale_worker(farm)

            started = time.monotonic()
            with pytest.raises(FarmError, match="no worker running this Goral"):
                bake(cornell_box(), SETTINGS, run=run, progress=swap)
            assert time.monotonic() - started < 60
            names = {w["name"] for w in run.client.scheduler_info()["workers"].values()}
    assert names == {"stale"}


def test_a_client_that_dies_leaves_nothing_on_the_workers():
    from distributed import Client

    with LocalFarm(workers=2) as farm:
        script = ("from goral.core.bake import bake, BakeSettings\n"
                  "from goral.core.formfactors import FormFactorSettings\n"
                  "from goral.core.samples import cornell_box\n"
                  "from goral.farm.session import farm_runner\n"
                  "import os, signal\n"
                  f"with farm_runner(scheduler={farm.address!r}, tls_dir={str(farm.tls_dir)!r}) as run:\n"
                  "    def die(stage, done, total):\n"
                  "        if stage == 'form_factors' and done >= 3:\n"
                  "            os.kill(os.getpid(), signal.SIGKILL)\n"
                  "    bake(cornell_box(), BakeSettings(patch_size=0.06, "
                  "form_factors=FormFactorSettings(block_rows=16)), run=run, progress=die)\n")
        client_process = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=300)
        assert client_process.returncode == -signal.SIGKILL
        with farm.client() as client:
            held = None
            for _ in range(100):
                held = client.run(lambda dask_worker: len(dask_worker.data))
                if not any(held.values()):
                    break
                time.sleep(0.1)
            assert not any(held.values()), held


def test_two_bakes_through_one_runner_stay_apart():
    # The first bake's blocks are still held when the second runs: its jobs must not be
    # mistaken for the first's.
    coarse = BakeSettings(patch_size=0.1, form_factors=FormFactorSettings(block_rows=16, samples=2))
    finer = BakeSettings(patch_size=0.1, form_factors=FormFactorSettings(block_rows=16, samples=1))
    with farm_runner(workers=2) as run:
        first = bake(cornell_box(), coarse, run=run)
        second = bake(cornell_box(), finer, run=run)
        F1, F2 = first.form_factors, second.form_factors
    assert np.array_equal(F1, bake(cornell_box(), coarse).form_factors)
    assert np.array_equal(F2, bake(cornell_box(), finer).form_factors)
    assert not np.array_equal(F1, F2)


def test_a_jacobi_bake_leaves_only_f_and_its_scene_on_the_farm():
    # Each sweep sends a new B to the workers, which must not outlive its sweep there;
    # the scene is sent once and stays while the bake that holds it lives.
    settings = BakeSettings(patch_size=0.08, solver="jacobi", form_factors=FormFactorSettings(block_rows=16))

    def in_memory(dask_scheduler):
        return sorted(key for key, task in dask_scheduler.tasks.items() if task.state == "memory")

    with farm_runner(workers=1) as run:
        result = bake(cornell_box(), settings, run=run)
        render.render(result.geometry, result.node_irradiance, np.zeros(3), cornell_camera(48, 48), run=run)
        assert result.solution.iterations > 5
        blocks = {handle.key for handle in result.matrix.handles}
        for _ in range(50):  # releases reach the scheduler a moment after the bake returns
            others = [key for key in run.client.run_on_scheduler(in_memory) if key not in blocks]
            if len(others) <= 1:
                break
            time.sleep(0.1)
        sent = [key for key in run.client.run_on_scheduler(lambda dask_scheduler: list(dask_scheduler.tasks))
                if key.startswith("goral.shared-")]
    assert len(others) == 1 and others[0].startswith("goral.shared-"), others
    assert len(sent) == 1  # the scene was sent once, for the bake and the render


def test_f_held_by_workers_that_all_died_is_made_again_on_a_new_one(in_process):
    expected, _ = in_process
    with LocalFarm(workers=1) as farm, farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
        matrix = form_factor_matrix(PatchGeometry(subdivide(check(cornell_box()), SETTINGS.patch_size)),
                                    SETTINGS.form_factors, run)
        victim, = farm.worker_processes()
        victim.kill()
        victim.wait(timeout=30)
        replacement = subprocess.Popen([sys.executable, "-m", "goral", "worker", "--scheduler", farm.address,
                                        "--tls-dir", str(farm.tls_dir)],
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            F = matrix.dense()
        finally:
            replacement.kill()
            replacement.wait(timeout=30)
    assert np.array_equal(F, expected.F)


def goral_children() -> list[str]:
    """Command lines of this process's goral scheduler and worker children still running."""
    import psutil

    return [" ".join(child.cmdline()) for child in psutil.Process().children(recursive=True)
            if child.is_running() and "goral" in " ".join(child.cmdline())]


def test_the_default_runner_keeps_small_bakes_here_and_starts_a_farm_where_it_measures_that_it_pays(
        in_process, monkeypatch):
    """A big stage's first jobs (one per core) run here and are timed; the local farm then
    starts if ``farm_pays`` says so from that measurement. Its cost is set here to nothing
    or to forever, so the decision is certain; the farm's own figures are in farm_pays' test."""
    from goral.farm import session
    from goral.farm.session import FARM_MIN_JOBS, OnDemandFarm

    small = BakeSettings(patch_size=0.25)
    seen = []
    with OnDemandFarm() as run:
        bake(cornell_box(), small, run=run, progress=lambda *_: seen.append(goral_children()))
    assert seen and not any(seen) and run.decisions == []   # a few jobs: not even measured

    expected, _ = in_process
    assert len(expected.matrix.handles) >= FARM_MIN_JOBS
    monkeypatch.setattr(session, "FARM_START_SECONDS", float("inf"))
    seen.clear()
    with OnDemandFarm() as run:
        result = bake(cornell_box(), SETTINGS, run=run, progress=lambda *_: seen.append(goral_children()))
    assert not any(seen) and run.decisions and not any(d["started"] for d in run.decisions), run.decisions
    assert run.decisions[0]["job"] == "compute_block" and run.decisions[0]["probed"] == 2 * usable_cores()
    assert np.array_equal(result.corner_radiance, expected.corner_radiance)

    monkeypatch.setattr(session, "FARM_START_SECONDS", float("-inf"))
    seen.clear()
    with OnDemandFarm() as run:
        result = bake(cornell_box(), SETTINGS, run=run,
                      progress=lambda stage, done, total: seen.append(goral_children()))
        F = result.form_factors
    assert [d["started"] for d in run.decisions] == [True] and run.started_for == "compute_block"
    workers = [line for line in seen[-1] if " worker " in line]
    assert len(workers) == usable_cores()  # one worker per usable core, started for the stage
    assert np.array_equal(F, expected.F) and np.array_equal(result.corner_radiance, expected.corner_radiance)
    for _ in range(50):  # torn down with the runner
        if not goral_children():
            break
        time.sleep(0.1)
    assert goral_children() == []


@pytest.mark.parametrize("cpu_share, jobs, warm_up, pays", [
    (1.42, 100, 0.0, True),    # analytic form factors hold the GIL: threads use 1.42 of 2 cores
    (1.42, 16, 0.0, False),    # the same, too few jobs to pay for the start
    (1.90, 200, 0.0, False),   # ray-traced rows: threads already use the cores
    (1.00, 40, 0.0, True),     # one core busy of two
    (1.00, 40, 3.0, False),    # the same, where each worker would first spend 3 s warming up
])
def test_a_local_farm_pays_where_threads_leave_cores_idle_by_more_than_its_start(cpu_share, jobs, warm_up, pays):
    from goral.farm.session import farm_pays

    job_seconds = 0.2                                          # CPU seconds a job
    wall = job_seconds * 2 / cpu_share                         # 2 jobs' CPU time, spread at cpu_share cores
    decided, here, farm = farm_pays(2, wall, 2 * job_seconds, jobs - 2, workers=2, warm_up=warm_up)
    assert decided == pays, (here, farm)
    assert here == pytest.approx(wall * (jobs - 2) / 2)
    if pays:                                                   # the idle cores were another program's
        assert not farm_pays(2, wall, 2 * job_seconds, jobs - 2, workers=2, warm_up=warm_up, idle=0.0)[0]
        free = 2 * wall - 2 * job_seconds                      # no other program: the rest of 2 cores idle
        assert farm_pays(2, wall, 2 * job_seconds, jobs - 2, workers=2, warm_up=warm_up, idle=free)[0]


def bake_losing_the_scheduler(tmp_path, *flags) -> tuple[int, str, Path]:
    """A CLI bake on a farm whose scheduler is killed during the form factors: its exit
    code, what it printed after the kill, and where its output would be."""
    source = Path(__file__).resolve().parents[2] / "sample_scenes" / "cornell_box.blend"
    output = tmp_path / "o.blend"
    with LocalFarm(workers=1) as farm:
        bake_process = subprocess.Popen(
            [sys.executable, "-m", "goral", "bake", str(source), "-o", str(output), "--scheduler", farm.address,
             "--tls-dir", str(farm.tls_dir), "--timeout", "10", "--no-cache", "--patch-size", "0.03", *flags],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            before = []
            for line in bake_process.stderr:
                before.append(line)
                if line.startswith("form factors:"):
                    farm.processes[0].kill()                  # the scheduler
                    break
            after = bake_process.stderr.read()
            code = bake_process.wait(timeout=300)
        finally:
            bake_process.kill()
    assert any(line.startswith("form factors:") for line in before), "".join(before)
    lines = [line for line in after.splitlines() if line.strip() and not line.startswith(("form factors:",
                                                                                              "final gather:"))]
    assert "Traceback" not in after, after
    return code, lines, output


def test_a_scheduler_lost_mid_bake_with_on_farm_loss_fail_exits_3_with_one_line_naming_it(tmp_path):
    code, lines, output = bake_losing_the_scheduler(tmp_path, "--on-farm-loss", "fail")
    assert code == 3 and len(lines) == 1, lines
    assert lines[0].startswith("goral: error:") and "scheduler" in lines[0] and "stopped answering" in lines[0]
    assert not output.exists()


def test_a_scheduler_lost_mid_bake_is_one_warning_and_the_bake_finishes_here(tmp_path):
    code, lines, output = bake_losing_the_scheduler(tmp_path)
    assert code == 0, lines
    warned = [line for line in lines if line.startswith("goral: warning:")]
    assert len(warned) == 1 and "stopped answering" in warned[0] and "finishing the bake in this process" in \
        warned[0], lines
    assert output.exists()


def test_a_bake_that_loses_its_farm_finishes_here_with_the_same_bits(in_process):
    """Every worker killed during the form factors, none to replace them: after the
    timeout the bake goes on in this process, making again the blocks the farm held."""
    from goral.farm.session import OnDemandFarm

    expected, _ = in_process
    heard = []
    with LocalFarm(workers=1) as farm:
        with OnDemandFarm(farm.address, tls_dir=farm.tls_dir, timeout=3, announce=heard.append) as run:
            victim, = farm.worker_processes()

            def kill_once(stage, done, total):
                if stage == "form_factors" and done >= 2 and victim.poll() is None:
                    victim.kill()

            result = bake(cornell_box(), SETTINGS, run=run, progress=kill_once)
            F = result.form_factors
            assert run.lost is not None
    assert len(heard) == 1 and "finishing the bake in this process" in heard[0], heard
    assert np.array_equal(F, expected.F)
    assert np.array_equal(result.corner_radiance, expected.corner_radiance)


@pytest.mark.parametrize("signum, code, stage", [
    (signal.SIGTERM, 143, "export:"), (signal.SIGTERM, 143, "form factors:"), (signal.SIGTERM, 143, "solve:"),
    (signal.SIGTERM, 143, "final gather:"), (signal.SIGTERM, 143, "writeback:"),
    (signal.SIGINT, 130, "form factors:")])
def test_a_bake_stopped_by_a_signal_leaves_no_farm_no_output_and_no_temporary_files(tmp_path, signum, code, stage):
    """What a render manager (SIGTERM) or Ctrl-C (SIGINT) does at each stage, with the
    bake's own local farm running: nothing written, nothing left, the cache still good."""
    import psutil

    source = Path(__file__).resolve().parents[2] / "sample_scenes" / "cornell_box.blend"
    output, scratch, cache = tmp_path / "out" / "o.blend", tmp_path / "tmp", tmp_path / "cache"
    scratch.mkdir()
    command = [sys.executable, "-m", "goral", "bake", str(source), "-o", str(output), "--workers", "2",
               "--cache", str(cache), "--patch-size", "0.03", "--render", str(tmp_path / "out" / "v.exr"),
               "--resolution", "64x64"]
    bake_process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                    env={**os.environ, "TMPDIR": str(scratch)})
    try:
        farm, seen = [], []
        for line in bake_process.stderr:
            seen.append(line)
            if line.startswith(stage):
                farm = psutil.Process(bake_process.pid).children(recursive=True)
                bake_process.send_signal(signum)
                break
        rest = bake_process.stderr.read()
        assert bake_process.wait(timeout=60) == code, "".join(seen) + rest
    finally:
        bake_process.kill()
    assert rest.strip().splitlines()[-1].startswith("goral: error:")
    assert "Traceback" not in rest, rest
    gone = psutil.wait_procs(farm, timeout=10)[1]
    assert not gone, [p.cmdline() for p in gone]
    assert not output.exists() and not list(output.parent.glob("*"))
    assert not list(scratch.iterdir())                      # no goral-farm-* folder left behind
    # The cache holds whole files only, and the next bake reads them without a complaint.
    assert all(path.suffix == ".goralff" for path in cache.glob("*")), list(cache.iterdir())
    again = subprocess.run(command[:4] + [str(source), "-o", str(output), "--workers", "0", "--cache", str(cache),
                                          "--patch-size", "0.03"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "goral: warning" not in again.stderr, again.stderr


INTRUDER = r'''
import sys, time
from pathlib import Path
from distributed import Client
from goral.farm.certs import write_farm_certificates
from goral.farm.security import security_for
address, marker, other = sys.argv[1:]
write_farm_certificates(Path(other), hosts=("127.0.0.1",))
attempts = [("plain tcp", address.replace("tls://", "tcp://"), None),
            ("tls without certificates", address, None),
            ("another farm's certificates", address, security_for("client", Path(other)))]
for label, where, security in attempts:
    started = time.monotonic()
    try:
        with Client(where, security=security, timeout=20, set_as_default=False) as client:
            client.submit(Path(marker).touch).result(timeout=20)
        print(label, "ACCEPTED")
    except Exception as error:
        print(label, "refused", type(error).__name__, f"{time.monotonic() - started:.2f}")
'''


def test_the_local_farm_refuses_a_client_without_its_credentials_and_runs_none_of_its_jobs(tmp_path):
    """Another process of this machine (another user, as far as the farm can tell) tries
    plain TCP, TLS without certificates, and TLS with another farm's: each attempt ends
    in an error well before its 20 s timeout, and its job never runs."""
    marker = tmp_path / "the intruder's job ran"
    with LocalFarm(workers=1) as farm:
        assert farm.address.startswith("tls://127.0.0.1:")
        assert (farm.folder.stat().st_mode & 0o777) == 0o700
        assert all((key.stat().st_mode & 0o077) == 0 for key in farm.tls_dir.glob("*-key.pem"))
        done = subprocess.run([sys.executable, "-c", INTRUDER, farm.address, str(marker), str(tmp_path / "other")],
                              capture_output=True, text=True, timeout=120)
        with farm.client() as client:                       # the farm itself still serves its own
            assert client.submit(sum, [1, 2]).result(timeout=30) == 3
    lines = done.stdout.splitlines()
    assert len(lines) == 3, done.stdout + done.stderr
    for line in lines:
        assert " refused " in line and float(line.split()[-1]) < 10.0, line
    assert not marker.exists()


def test_a_worker_stopped_mid_bake_is_dropped_and_the_bake_gives_the_same_bits(in_process):
    """SIGSTOP (a frozen machine, say): the jobs it was running are run again on the other
    worker once they are STRAGGLER_FACTOR times late, and the scheduler drops it after
    WORKER_TTL (20 s) without heartbeats, with what it held."""
    expected, _ = in_process
    with LocalFarm(workers=2) as farm, farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
        victim = farm.worker_processes()[1]
        stopped = []

        def stop_once(stage, done, total):
            if stage == "form_factors" and done >= 2 and not stopped:
                victim.send_signal(signal.SIGSTOP)
                stopped.append(time.monotonic())

        try:
            result = bake(cornell_box(), SETTINGS, run=run, progress=stop_once)
            F = result.form_factors
            took = time.monotonic() - stopped[0]
        finally:
            victim.send_signal(signal.SIGCONT)
    assert np.array_equal(F, expected.F)
    assert np.array_equal(result.corner_radiance, expected.corner_radiance)
    assert took < 60, took                                 # 20 s to notice, then the rest of the bake


def test_a_job_that_fails_on_every_worker_is_its_own_error_not_a_lost_farm():
    """Dask tries it three times; the error that stops the bake is the job's own, and the
    on-demand farm does not take it for a loss (it would fail here just the same)."""
    import math

    from goral.core.errors import FarmLost
    from goral.farm.session import OnDemandFarm

    with LocalFarm(workers=1) as farm:
        with farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
            with pytest.raises(FarmError, match="a sqrt job failed on the farm: math domain error") as raised:
                run(math.sqrt, [(4.0,), (-1.0,)])
            assert not isinstance(raised.value, FarmLost)
        with OnDemandFarm(farm.address, tls_dir=farm.tls_dir) as run:
            with pytest.raises(FarmError, match="math domain error"):
                run(math.sqrt, [(-1.0,)])
            assert run.lost is None


def test_waits_on_a_farm_whose_only_worker_died_end_within_the_timeout():
    """What hung before: fetching results a dead worker held (dense F, F streamed to the
    cache) and jobs sharing an array (a Jacobi sweep's B). Each now ends as a lost farm
    within a few timeouts."""
    from goral.core.errors import FarmLost

    with LocalFarm(workers=1) as farm, farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir, timeout=3) as run:
        handles = run.keep(np.ones, [(1000,), (2000,)])
        assert [len(a) for a in run.fetch(handles)] == [1000, 2000]
        farm.worker_processes()[0].kill()
        farm.worker_processes()[0].wait(timeout=30)
        for what, call in [("fetch", lambda: run.fetch(handles)),
                           ("shared array", lambda: run(np.add, [(np.ones(1 << 16), i) for i in range(4)]))]:
            started = time.monotonic()
            with pytest.raises(FarmLost):
                call()
            assert time.monotonic() - started < 15, what


def test_a_local_farm_that_fails_to_start_keeps_its_logs_and_names_them(tmp_path):
    """Started with an interpreter that cannot run Goral, the scheduler exits at once; the
    error names its log, which is still there, and the farm's other files are gone."""
    broken = tmp_path / "python"
    broken.write_text("#!/bin/sh\necho 'no Goral here' >&2\nexit 7\n")
    broken.chmod(0o755)
    farm = LocalFarm(workers=1, python=str(broken))
    with pytest.raises(FarmError, match=r"exited at start \(code 7\).*its log: (\S+scheduler\.log)") as raised:
        with farm:
            pass
    log = Path(re.search(r"its log: (\S+)", str(raised.value)).group(1))
    assert log.read_text().strip() == "no Goral here"
    assert sorted(p.name for p in log.parent.iterdir()) == ["scheduler.log"]
    shutil.rmtree(log.parent)


def slow_on_local_0(value):
    """Job: 30 s on the worker named local-0, at once elsewhere (sent by value)."""
    import time as clock

    from distributed import get_worker

    if get_worker().name == "local-0":
        clock.sleep(30)
    return value


def test_a_job_far_slower_than_its_siblings_is_run_again_elsewhere():
    """The scheduler's task stream shows it: a job's second run (its key ends "-again")
    finished on local-1, and the run returned while the first, on local-0, still slept."""
    import cloudpickle
    from distributed import get_task_stream

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        with LocalFarm(workers=2) as farm, farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
            run.client.wait_for_workers(2, timeout=60)
            names = {address: info["name"] for address, info in run.client.scheduler_info()["workers"].items()}
            with get_task_stream(run.client) as stream:
                assert run(slow_on_local_0, [(i,) for i in range(12)]) == list(range(12))
            finished = {task["key"]: names[task["worker"]] for task in stream.data}
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    again = {key: worker for key, worker in finished.items() if key.endswith("-again")}
    assert again and set(again.values()) == {"local-1"}, finished
    firsts = {key.removesuffix("-again") for key in again}
    assert not firsts & set(finished), finished           # their first runs had not finished


def test_a_worker_slowed_to_a_tenth_or_held_at_its_memory_limit_changes_no_bit(in_process):
    """Beside a normal worker: one stopped 90 ms in every 100 (a tenth of its speed, its
    heartbeats still on time), and one whose memory limit (200 MiB) it reaches, so Dask
    spills and pauses it. The bake gives the bits it gives in one process."""
    import threading

    expected, _ = in_process
    with LocalFarm(workers=1) as farm:
        slowed = subprocess.Popen([sys.executable, "-m", "goral", "worker", "--scheduler", farm.address,
                                   "--tls-dir", str(farm.tls_dir), "--name", "slowed"],
                                  stderr=subprocess.DEVNULL, env={**os.environ, **{"OMP_NUM_THREADS": "1"}})
        tight = subprocess.Popen([sys.executable, "-m", "goral", "worker", "--scheduler", farm.address,
                                  "--tls-dir", str(farm.tls_dir), "--name", "tight", "--memory-limit", "200MiB"],
                                 stderr=subprocess.DEVNULL)
        stop = threading.Event()

        def duty_cycle():
            while not stop.is_set():
                slowed.send_signal(signal.SIGSTOP)
                time.sleep(0.09)
                slowed.send_signal(signal.SIGCONT)
                time.sleep(0.01)

        try:
            with farm.client() as client:
                client.wait_for_workers(3, timeout=60)
            cycling = threading.Thread(target=duty_cycle, daemon=True)
            cycling.start()
            with farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
                result = bake(cornell_box(), SETTINGS, run=run)
                F = result.form_factors
        finally:
            stop.set()
            slowed.send_signal(signal.SIGCONT)
            for worker in (slowed, tight):
                worker.terminate()
                worker.wait(timeout=30)
    assert np.array_equal(F, expected.F)
    assert np.array_equal(result.corner_radiance, expected.corner_radiance)
