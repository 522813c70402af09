"""What a remote farm's network carries during a bake: bytes in and out of the scheduler and
of each worker, per engine call (form factors, their summaries, the cache's copy of F, the
solve's products, the final gather), and per patch.

Usage: .venv/bin/python bench/farm_traffic.py [--workers 2] [--quality medium]
                                              [--out docs/results/farm_traffic.json] [SCENE.blend ...]
(default scenes: sample_scenes/cornell_box.blend and furnished_room.blend)

Each scene is baked as `python -m goral bake SCENE --scheduler … --tls-dir …` bakes it
(addon/headless.bake_file, the form-factor cache on) on a local TLS farm of separate
processes, with the runner wrapped so that every call is metered. A process's bytes are
what it read and wrote through system calls in the call (rchar/wchar of /proc/PID/io):
a worker or scheduler does no file I/O of its own during a bake, so this is its network
traffic, TLS included, with a few kB of /proc reads by Dask's system monitor on top.
The loopback interface's own count over the same call (/proc/net/dev) is kept beside
it as a check: every byte one process writes to a socket crosses it once.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import psutil

import record
from farm_cluster import farm_pids
from farm_measure import Recorder
from goral.addon import headless
from goral.farm.local import LocalFarm
from goral.farm.runner import DaskRunner

ROOT = Path(__file__).resolve().parents[1]
SCENES = [ROOT / "sample_scenes" / "cornell_box.blend", ROOT / "sample_scenes" / "furnished_room.blend"]


class TrafficMeter:
    """Bytes read and written by named processes, and sent over loopback, between start() and stop()."""

    kind = "bytes"

    def __init__(self, pids: dict[str, int]):
        self.processes = {name: psutil.Process(pid) for name, pid in pids.items()}
        self._start: dict[str, tuple[int, int]] = {}

    def _now(self) -> dict[str, tuple[int, int]]:
        now = {}
        for name, process in self.processes.items():
            counters = process.io_counters()
            now[name] = (counters.read_chars, counters.write_chars)
        now["loopback"] = (_loopback_bytes(), 0)
        return now

    def start(self) -> None:
        self._start = self._now()

    def stop(self) -> dict[str, dict[str, int]]:
        return {name: {"in": now[0] - self._start[name][0], "out": now[1] - self._start[name][1]}
                for name, now in self._now().items()}


def _loopback_bytes() -> int:
    for line in Path("/proc/net/dev").read_text().splitlines():
        name, _, counters = line.partition(":")
        if name.strip() == "lo":
            return int(counters.split()[8])          # bytes transmitted
    return 0


def traffic_of(scene: Path, workers: int, quality: str, folder: Path) -> dict:
    """Bake ``scene`` twice on a fresh farm and meter the second bake: bytes per engine
    call, summed over the calls of each function. The first bake leaves every process
    with the modules and compiled kernels a bake reads from disk, so that what the
    second one reads is what came over the network."""
    with LocalFarm(workers=workers) as farm, farm.client() as client:
        client.wait_for_workers(workers, timeout=120)
        original = headless.runner
        try:
            for cache in (None, folder / f"{scene.stem}-cache"):
                recorder = Recorder(DaskRunner(client), TrafficMeter(farm_pids(client)))
                headless.runner = lambda options, announce=None: contextlib.nullcontext(recorder)
                options = headless.BakeOptions(input=scene, output=folder / f"{scene.stem}_baked.blend",
                                               quality=quality, refine=0, cache=cache, use_cache=cache is not None,
                                               scheduler=farm.address, tls_dir=farm.tls_dir)
                report = headless.bake_file(options, warn=lambda message: None)
        finally:
            headless.runner = original

    calls: dict[str, dict] = {}
    for call in recorder.calls:
        entry = calls.setdefault(call["function"], {"calls": 0, "jobs": 0, "seconds": 0.0,
                                                    "bytes": defaultdict(lambda: {"in": 0, "out": 0})})
        entry["calls"] += 1
        entry["jobs"] += call["jobs"]
        entry["seconds"] += call["seconds"]
        for name, moved in call["bytes"].items():
            entry["bytes"][name]["in"] += moved["in"]
            entry["bytes"][name]["out"] += moved["out"]
    for entry in calls.values():
        entry["bytes"] = dict(entry["bytes"])
    return {"scene": scene.name, "patches": report["patches"], "method": report["method"],
            "workers": workers, "quality": quality, "calls": calls}


def per_worker(entry: dict) -> tuple[float, float]:
    """Mean bytes in and out of one worker over an entry's calls."""
    workers = [moved for name, moved in entry["bytes"].items() if name.startswith("worker")]
    return (sum(m["in"] for m in workers) / len(workers), sum(m["out"] for m in workers) / len(workers))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="*", type=Path, default=SCENES)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quality", default="medium")
    parser.add_argument("--out", type=Path, help="write the results as JSON here")
    args = parser.parse_args(argv)

    results = []
    with tempfile.TemporaryDirectory() as folder:
        for scene in args.scenes:
            found = traffic_of(scene, args.workers, args.quality, Path(folder))
            results.append(found)
            print(f"{found['scene']}: {found['patches']} patches ({found['method']}), {args.workers} workers",
                  flush=True)
            for function, entry in found["calls"].items():
                inward, outward = per_worker(entry)
                moved = entry["bytes"]
                sent = sum(m["out"] for name, m in moved.items() if name != "loopback")
                print(f"  {function:>24}: {entry['calls']} calls, {entry['jobs']} jobs, {entry['seconds']:.2f} s; "
                      f"per worker {inward / 2**20:.2f} MiB in, {outward / 2**20:.2f} MiB out "
                      f"({(inward + outward) / found['patches']:.0f} B per patch); scheduler "
                      f"{moved['scheduler']['in'] / 2**20:.2f} MiB in, {moved['scheduler']['out'] / 2**20:.2f} MiB "
                      f"out; sent by the farm {sent / 2**20:.2f} MiB, over loopback (the client's too) "
                      f"{moved['loopback']['in'] / 2**20:.2f} MiB", flush=True)
    record.write(args.out, "farm_traffic.py", argv, results=results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
