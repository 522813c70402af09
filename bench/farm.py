"""Benchmark of the Dask farm: speed-up per stage, processes vs threads, local start-up cost, TLS vs TCP.

Usage: .venv/bin/python bench/farm.py [--out out/bench] [--quick]
Writes farm.json and farm.md to --out; the "Farm" section of docs/benchmarks.md explains them.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import pickle
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import ExitStack
from pathlib import Path

import numpy as np

import farm_ceiling
import farm_report
import run as bench_run
from farm_cluster import Cluster, CpuMeter, farm_pids, write_certificates
from farm_measure import (bake_and_render, empty_jobs, form_factor_stage, same_f_twice_on_one_runner,
                          solve_and_render, summary)
from goral.core import samples
from goral.core.bake import BakeSettings, bake, run_here
from goral.core.formfactors import FormFactorSettings, row_blocks, rows_per_block
from goral.core.geometry import PatchGeometry
from goral.core.patches import subdivide
from goral.core.raycast import Tracer
from goral.core.scene import check
from goral.farm import session
from goral.farm.local import LocalFarm
from goral.farm.runner import IN_FLIGHT, WATCH, DaskRunner, check_workers
from goral.farm.session import OnDemandFarm, farm_runner

# Baranoski & Garcia, Table 2: form factors of the 992-patch Cornell box on 5 processors.
PAPER_TABLE_2 = {"processors": 5, "speedup": 4.52, "efficiency": 0.90}

FULL = {
    "scenes": {"1k": {"patch_size": 0.0465, "method": "analytic", "rays": 1024, "solver": "lu", "repeats": 5},
               "10k": {"target": 10_000, "method": "hemisphere", "rays": 1024, "solver": "jacobi",
                       "repeats": 3}},
    "resolution": (1152, 900), "threads_repeats": 3, "startup_repeats": 5, "tls_repeats": 5,
    "sweep": [0.1, 0.08, 0.065, 0.055], "sweep_repeats": 3, "small": 0.1,
    "ceiling_repeats": 3, "ceiling_every": {"1k": 2, "10k": 4},
}
QUICK = {
    "scenes": {"1k": {"patch_size": 0.1, "method": "analytic", "rays": 1024, "solver": "lu", "repeats": 1},
               "10k": {"patch_size": 0.0465, "method": "hemisphere", "rays": 256, "solver": "jacobi",
                       "repeats": 1}},
    "resolution": (288, 225), "threads_repeats": 1, "startup_repeats": 2, "tls_repeats": 1,
    "sweep": [0.1, 0.08], "sweep_repeats": 1, "small": 0.1,
    "ceiling_repeats": 1, "ceiling_every": {"1k": 2, "10k": 4},
}
# Sizes searched for the ~10k scene, metres (0.0141 m gives 9,976 patches).
FINE_GRID = np.round(np.arange(0.0130, 0.0151, 0.0001), 4)


def log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def steal_and_busy() -> tuple[float, float, float]:
    """Cumulative (steal, busy, total) CPU jiffies from /proc/stat: the VM's stolen share."""
    fields = [float(x) for x in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    user, nice, system, idle, iowait, irq, softirq, steal = fields[:8]
    return steal, user + nice + system + irq + softirq, sum(fields[:8])


def scene_settings(spec: dict) -> tuple[float, int, BakeSettings]:
    """Patch size (searched on FINE_GRID when a target count is given), count, bake settings."""
    checked = check(samples.cornell_box())
    if "target" in spec:
        tried = [(float(s), len(subdivide(checked, s))) for s in FINE_GRID]
        size, count = min(tried, key=lambda t: abs(t[1] - spec["target"]))
    else:
        size = spec["patch_size"]
        count = len(subdivide(checked, size))
    ff = FormFactorSettings(method=spec["method"], rays=spec["rays"])
    return size, count, BakeSettings(patch_size=size, form_factors=ff, solver=spec["solver"])


class ProductFarm:
    """The farm a bake gets from ``farm_runner(workers=N)``, kept up for as long as asked.

    Each bake gets a fresh DaskRunner on its client, as each bake of the command line does.
    """

    def __init__(self, workers: int):
        self.workers, self.label = workers, f"{workers} worker{'s' if workers > 1 else ''}"
        self._context = None

    def __enter__(self):
        clock = time.perf_counter()
        self._context = farm_runner(workers=self.workers)
        self.client = self._context.__enter__().client
        self.startup = time.perf_counter() - clock
        return self

    def __exit__(self, *exc):
        self._context.__exit__(*exc)

    def runner(self) -> DaskRunner:
        return DaskRunner(self.client)


def lane_count(client) -> int:
    return sum(client.nthreads().values())


def meter_for(farms: dict) -> tuple[CpuMeter, callable]:
    """One meter over this process and every farm's processes, and a function that sums a
    reading into client / scheduler / workers of the active farm and the farms left idle."""
    pids = {"client": os.getpid()}
    for key, farm in farms.items():
        pids.update({f"{key}|{name}": pid for name, pid in farm_pids(farm.client).items()})
    meter = CpuMeter(pids)

    def grouped(cpu: dict, active: str | None) -> dict:
        out = {"client": 0.0, "scheduler": 0.0, "workers": 0.0, "idle farms": 0.0}
        for name, seconds in cpu.items():
            if name == "client":
                out["client"] += seconds
            elif name.split("|")[0] != active:
                out["idle farms"] += seconds
            else:
                out["scheduler" if name.endswith("|scheduler") else "workers"] += seconds
        return out

    return meter, grouped


def group_cpu(result: dict, grouped, active: str | None) -> None:
    for stage in result["calls"].values():
        stage["cpu"] = grouped(stage["cpu"], active)


def speedup(config: dict) -> dict:
    """Section 1: each scene baked and rendered here, on 1 worker and on 2, in rotating order.

    Each farm bake gets a farm of its own, started before its clock and torn down after,
    so that no idle farm shares the cores (one took ~4 % of a core in an earlier run)."""
    camera = samples.cornell_camera(*config["resolution"])
    out = {}
    for key, spec in config["scenes"].items():
        size, count, settings = scene_settings(spec)
        log(f"speed-up: {key} scene, {count} patches (patch_size {size}), {spec['method']}, {spec['solver']}")
        names = ["here", "farm 1", "farm 2"]
        runs = {name: [] for name in names}
        for repeat in range(spec["repeats"]):
            for name in names[repeat % len(names):] + names[:repeat % len(names)]:
                if name == "here":
                    meter, grouped = meter_for({})
                    result = bake_and_render(samples.cornell_box(), settings, camera, run_here, None, meter)
                    group_cpu(result, grouped, None)
                else:
                    with ProductFarm(int(name.split()[1])) as farm:
                        meter, grouped = meter_for({name: farm})
                        result = bake_and_render(samples.cornell_box(), settings, camera, farm.runner(),
                                                 farm.client, meter, lane_count(farm.client))
                        group_cpu(result, grouped, name)
                runs[name].append(result)
                log(f"  {name}: " + ", ".join(f"{k} {v:.3f}" for k, v in result["seconds"].items()))
        out[key] = {"patch_size": size, "patches": count, "settings": _settings(settings, count),
                    "jobs": {"form_factors": len(row_blocks(count, settings.form_factors)),
                             "render": len(_tiles(camera))},
                    "runs": runs}
    return out


def threads(config: dict, farms: dict, meter, grouped) -> dict:
    """Section 2: the form-factor stage on 1 process × 1 thread, 1 × 2 and 2 × 1."""
    out = {}
    for key, spec in config["scenes"].items():
        size, count, settings = scene_settings(spec)
        patches = subdivide(check(samples.cornell_box()), size)
        log(f"threads: {key} scene, {count} patches")
        names = list(farms)
        runs = {name: [] for name in names}
        for repeat in range(config["threads_repeats"]):
            for name in names[repeat % len(names):] + names[:repeat % len(names)]:
                farm = farms[name]
                result = form_factor_stage(patches, settings.form_factors, farm.runner(), farm.client, meter,
                                           lane_count(farm.client), digest=key == "1k")
                group_cpu({"calls": {"form_factors": result["calls"]}}, grouped, name)
                runs[name].append(result)
                log(f"  {name}: {result['seconds']:.3f} s, {result['rays']:,} rays")
        out[key] = {"patches": count, "method": spec["method"], "runs": runs}
    return out


def overhead(config: dict, farm2: ProductFarm, scenes: dict) -> dict:
    """Section 3: start-up of a local farm, scatter of the geometry, small bakes here and there."""
    out: dict = {"startup": [], "imports": []}
    for _ in range(config["startup_repeats"]):
        clock = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import distributed, goral.farm.services, goral.core.bake"],
                       check=True)
        out["imports"].append(time.perf_counter() - clock)
        out["startup"].append(_startup_once())
    log(f"start-up: {[round(s['code_checked'], 3) for s in out['startup']]}")

    checked = check(samples.cornell_box())
    out["scatter"] = []
    for size in sorted({config["small"], *(scene_settings(s)[0] for s in scenes.values())}, reverse=True):
        patches = subdivide(checked, size)
        geometry = PatchGeometry(patches)
        clock = time.perf_counter()
        Tracer(geometry.triangles)
        build = time.perf_counter() - clock
        times = []
        for _ in range(config["startup_repeats"]):
            fresh = PatchGeometry(patches)
            clock = time.perf_counter()
            future = farm2.runner()._send(fresh)  # as a bake sends its scene: a job carrying it
            arrived = threading.Event()
            future.add_done_callback(lambda _: arrived.set())
            arrived.wait()
            times.append(time.perf_counter() - clock)
            future.release()
        out["scatter"].append({"patches": len(patches), "triangles": len(geometry.triangles),
                               "pickled_bytes": len(pickle.dumps(geometry, protocol=5)),
                               "scatter_seconds": summary(times), "embree_build_seconds": build})

    camera = samples.cornell_camera(*config["resolution"])
    small = BakeSettings(patch_size=config["small"])
    out["small"] = {"here": [], "farm": [], "on_demand": []}
    for _ in range(config["sweep_repeats"]):
        out["small"]["here"].append(bake_and_render(samples.cornell_box(), small, camera, run_here)["seconds"])
        out["small"]["farm"].append(bake_and_render(samples.cornell_box(), small, camera, farm2.runner(),
                                                    farm2.client, None, lane_count(farm2.client))["seconds"])
        out["small"]["on_demand"].append(_on_demand_once(small, camera))
    log(f"small: here {[round(s['bake_wall'] + s['render'], 3) for s in out['small']['here']]}, "
        f"on demand {[round(s['total'], 3) for s in out['small']['on_demand']]}")

    out["sweep"] = []
    for size in config["sweep"]:
        settings = BakeSettings(patch_size=size)
        here, farm = [], []
        for _ in range(config["sweep_repeats"]):
            here.append(_bake_wall(settings, run_here))
            farm.append(_bake_wall(settings, farm2.runner()))
        count = len(subdivide(checked, size))
        out["sweep"].append({"patch_size": size, "patches": count, "jobs": len(row_blocks(count, settings.form_factors)),
                             "here": summary(here), "farm": summary(farm)})
        log(f"sweep {count} patches: here {np.median(here):.3f}, farm {np.median(farm):.3f}")

    out["stale_keys"] = same_f_twice_on_one_runner(
        samples.cornell_box(), BakeSettings(patch_size=0.08, form_factors=FormFactorSettings(samples=2)),
        BakeSettings(patch_size=0.08, form_factors=FormFactorSettings(samples=1)), farm2.runner())
    return out


def _bake_wall(settings: BakeSettings, runner) -> float:
    clock = time.perf_counter()
    baked = bake(samples.cornell_box(), settings, run=runner)
    seconds = time.perf_counter() - clock
    baked.matrix.release()
    return seconds


def _startup_once() -> dict:
    """The steps farm_runner(workers=2) takes to a usable farm, each timed, then its teardown."""
    from distributed import Client

    clock = time.perf_counter()
    local = LocalFarm(2)
    try:
        address = local.start()
        spawned = time.perf_counter() - clock
        client = Client(address, timeout=60, set_as_default=False)
        connected = time.perf_counter() - clock
        client.wait_for_workers(2, timeout=60)
        ready = time.perf_counter() - clock
        check_workers(client)
        checked = time.perf_counter() - clock
        client.close()
    finally:
        closing = time.perf_counter()
        local.close()
    return {"scheduler_ready_workers_spawned": spawned, "client_connected": connected,
            "workers_ready": ready, "code_checked": checked, "teardown": time.perf_counter() - closing}


def _on_demand_once(settings: BakeSettings, camera) -> dict:
    """The CLI's default runner (a farm started once a stage has FARM_MIN_JOBS jobs): bake and render."""
    from goral.core import render

    clock = time.perf_counter()
    with OnDemandFarm() as run:
        baked = bake(samples.cornell_box(), settings, run=run)
        after_bake = time.perf_counter() - clock
        started_in_bake = run._runner is not None
        render.render(baked.geometry, baked.node_irradiance, baked.checked.scene.sky, camera, aa=1, run=run)
        after_render = time.perf_counter() - clock
        started = run._runner is not None
    return {"bake": after_bake, "render": after_render - after_bake, "total": time.perf_counter() - clock,
            "farm_started_in_bake": started_in_bake, "farm_started": started}


def tls(config: dict, scene: dict) -> dict:
    """Section 4: the same 2-worker farm over tcp:// and over tls://, side by side."""
    size, count, _ = scene_settings(scene)
    settings = BakeSettings(patch_size=size, solver="jacobi")
    camera = samples.cornell_camera(*config["resolution"])
    out: dict = {"patches": count}
    with tempfile.TemporaryDirectory(prefix="goral-bench-certs-") as folder, ExitStack() as stack:
        certs = write_certificates(Path(folder) / "certs")
        clusters = {"tcp": stack.enter_context(Cluster(2)), "tls": stack.enter_context(Cluster(2, tls_dir=certs))}
        bakes = {}
        for name, cluster in clusters.items():
            runner = cluster.runner()
            bakes[name] = (bake(samples.cornell_box(), settings, run=runner), runner)
            out[name] = {"startup": cluster.startup, "runs": [], "empty_jobs": None}
            log(f"tls: {name} farm up in {cluster.startup['code_checked']:.2f} s, F computed")
        names = list(clusters)
        for repeat in range(config["tls_repeats"]):
            for name in names[repeat % 2:] + names[:repeat % 2]:
                baked, runner = bakes[name]
                result = solve_and_render(baked, camera, runner, clusters[name].client, 2)
                out[name]["runs"].append(result)
                log(f"  {name}: jacobi {result['solve']:.3f} s ({result['iterations']} sweeps), "
                    f"render {result['render']:.3f} s")
        for name, cluster in clusters.items():
            out[name]["empty_jobs"] = empty_jobs(cluster.runner(), cluster.client)
            baked, _ = bakes[name]
            baked.matrix.release()
    return out


def _settings(settings: BakeSettings, count: int) -> dict:
    ff = settings.form_factors
    return {"patch_size": settings.patch_size, "solver": settings.solver, "method": ff.method,
            "samples": ff.samples, "rays": ff.rays, "block_rows": rows_per_block(count, ff)}


def _tiles(camera):
    from goral.core.render import tiles

    return tiles(camera)


def save(folder: Path, results: dict) -> None:
    """farm.json as far as the run has got (a crash late in the run keeps the sections before it)."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "farm.json").write_text(json.dumps(results, indent=2, default=str) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench"), help="directory for results")
    parser.add_argument("--quick", action="store_true", help="small scenes and image, one repeat")
    args = parser.parse_args(argv)
    config = QUICK if args.quick else FULL
    # Stopped with SIGTERM, unwind like Ctrl-C so every farm this run started is torn down.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))

    started = time.perf_counter()
    facts = bench_run.machine()
    facts["proc_stat_start"] = steal_and_busy()
    own_start = os.times()
    facts["distributed"] = importlib.metadata.version("distributed")
    facts["runner"] = {"IN_FLIGHT": IN_FLIGHT, "WATCH": WATCH, "FARM_MIN_JOBS": session.FARM_MIN_JOBS}
    loads = {"start": os.getloadavg()}
    results: dict = {"command": shlex.join([os.path.relpath(sys.executable), *sys.argv]),
                     "quick": args.quick, "config": config, "paper_table_2": PAPER_TABLE_2}

    results["speedup"] = speedup(config)
    loads["after_speedup"] = os.getloadavg()
    save(args.out, results)

    with ExitStack() as stack:
        farms = {"farm 1": stack.enter_context(ProductFarm(1)), "farm 2": stack.enter_context(ProductFarm(2))}
        results["product_farm_startup"] = {k: f.startup for k, f in farms.items()}
        results["empty_jobs"] = {k: empty_jobs(f.runner(), f.client) for k, f in farms.items()}

        threaded = stack.enter_context(Cluster(1, nthreads=2))
        shapes = {"1 × 1": farms["farm 1"], "1 × 2": threaded, "2 × 1": farms["farm 2"]}
        meter, grouped = meter_for(shapes)
        results["empty_jobs"]["1 × 2"] = empty_jobs(threaded.runner(), threaded.client)
        results["threads"] = threads(config, shapes, meter, grouped)
        threaded.close()
        loads["after_threads"] = os.getloadavg()
        save(args.out, results)

        results["overhead"] = overhead(config, farms["farm 2"], config["scenes"])
        loads["after_overhead"] = os.getloadavg()
        save(args.out, results)

    results["ceiling"] = {}
    for key, spec in config["scenes"].items():
        size, count, settings = scene_settings(spec)
        blocks = list(range(0, len(row_blocks(count, settings.form_factors)), config["ceiling_every"][key]))
        log(f"ceiling: {key}, {len(blocks)} blocks")
        results["ceiling"][key] = farm_ceiling.measure(size, spec["method"], spec["rays"], blocks,
                                                       config["ceiling_repeats"])
        save(args.out, results)
    loads["after_ceiling"] = os.getloadavg()

    results["tls"] = tls(config, config["scenes"]["1k"])
    loads["end"] = os.getloadavg()

    facts["load_average_end"] = loads["end"]
    facts["load_averages"] = loads
    facts["proc_stat_end"] = steal_and_busy()
    own = os.times()
    # This process and every child it waited for (all farm processes, once torn down).
    facts["own_cpu_seconds"] = sum(getattr(own, k) - getattr(own_start, k)
                                   for k in ("user", "system", "children_user", "children_system"))
    facts["clock_ticks"] = os.sysconf("SC_CLK_TCK")
    facts["code_end"] = bench_run.code_version()
    results["machine"] = facts
    results["total_seconds"] = time.perf_counter() - started

    save(args.out, results)
    text = farm_report.markdown(results)
    (args.out / "farm.md").write_text(text)
    print(text)
    log(f"{results['total_seconds']:.0f} s in all; wrote {args.out / 'farm.json'} and farm.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
