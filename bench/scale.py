"""Benchmark of the engine at the size of real scenes: time and memory against patch count.

Every run is one ``python -m goral bake`` of the sample Cornell box (its .blend, so export
and write-back count) at a patch size that gives the wanted count, with a 1152×900 render
as in the paper's Table 1. The wall time of the whole command, its report's seconds per
stage, and the peak resident memory of every process it starts (the bake, and the farm's
scheduler and workers when it starts one) are measured by polling them with psutil every
50 ms; `/usr/bin/time -v` gives the bake process's own peak for comparison where present.

    .venv/bin/python bench/scale.py --out out/bench/scale                 # 1k … 220k patches
    .venv/bin/python bench/scale.py --sizes 0.0014 --workers 2 --out …    # ~2M patches on 2 workers
    .venv/bin/python bench/scale.py --quick --out /tmp/scale               # two small runs
    .venv/bin/python bench/scale.py --plot-runs A/scale.json B/scale.json --plot-to docs/scaling.png

Results go to OUT/scale.json (every figure and the command lines) and OUT/scale.png (time
and memory against patches, log-log).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parent.parent
SCENE = ROOT / "sample_scenes" / "cornell_box.blend"
# Patch sizes (metres) of the Cornell box: 0.0465 m is the paper's scene (1001 patches);
# 0.0042 m is ~220k patches.
SIZES = (0.0465, 0.02, 0.01, 0.0065, 0.0042)
QUICK = (0.0465, 0.02)


class PeakMemory:
    """Peak RSS of a process and of all its descendants, each on its own, sampled in a thread."""

    def __init__(self, pid: int, every: float = 0.05):
        self.root = psutil.Process(pid)
        self.every = every
        self.peaks: dict[int, tuple[str, int]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        while not self._stop.is_set():
            try:
                processes = [self.root] + self.root.children(recursive=True)
            except psutil.Error:
                return
            for process in processes:
                try:
                    rss = process.memory_info().rss
                    name = " ".join(process.cmdline()[1:4])
                except psutil.Error:
                    continue
                if rss > self.peaks.get(process.pid, ("", 0))[1]:
                    self.peaks[process.pid] = (name, rss)
            self._stop.wait(self.every)

    def stop(self) -> dict:
        self._stop.set()
        self._thread.join()
        return {str(pid): {"command": name, "peak_rss_bytes": rss} for pid, (name, rss) in self.peaks.items()}


def bake_once(patch_size: float, workers: int | None, out: Path, extra: list[str]) -> dict:
    """One bake through the CLI; its wall time, report and peak memory per process."""
    folder = Path(tempfile.mkdtemp(prefix="scale-", dir=out))
    report = folder / "report.json"
    command = [sys.executable, "-m", "goral", "bake", str(SCENE), "-o", str(folder / "baked.blend"),
               "--render", str(folder / "render.exr"), "--resolution", "1152x900", "--aa", "1",
               "--patch-size", str(patch_size), "--no-cache", "--quiet", "--report", str(report), *extra]
    if workers is not None:
        command += ["--workers", str(workers)]
    timed = ["/usr/bin/time", "-v", *command] if Path("/usr/bin/time").exists() else command
    clock = time.perf_counter()
    process = subprocess.Popen(timed, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    watcher = PeakMemory(process.pid)
    _, stderr = process.communicate(timeout=3600)
    wall = time.perf_counter() - clock
    peaks = watcher.stop()
    if process.returncode != 0:
        raise SystemExit(f"bake failed ({process.returncode}):\n{stderr}")
    found = re.search(r"Maximum resident set size \(kbytes\): (\d+)", stderr)
    result = json.loads(report.read_text())
    goral = [p for p in peaks.values() if "goral" in p["command"]]
    bake = [p["peak_rss_bytes"] for p in goral if "goral bake" in p["command"]]
    return {"patch_size": patch_size, "workers": workers, "command": " ".join(command), "wall_seconds": wall,
            "report": result, "time_v_max_rss_bytes": int(found.group(1)) * 1024 if found else None,
            "processes": peaks,
            "peak_rss_bytes": max(bake, default=None),
            # each process's own peak, added: an upper bound on the whole farm's peak
            "summed_peak_rss_bytes": sum(p["peak_rss_bytes"] for p in goral),
            "stage_seconds": sum(result["stages"].values())}


def plot(runs: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    patches = [r["report"]["patches"] for r in runs]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    left.loglog(patches, [r["wall_seconds"] for r in runs], "o-", label="whole command")
    left.loglog(patches, [r["stage_seconds"] for r in runs], "s--", label="bake stages")
    left.set_xlabel("patches")
    left.set_ylabel("seconds")
    left.grid(True, which="both", alpha=0.3)
    left.legend()
    right.loglog(patches, [r["peak_rss_bytes"] / 2**20 for r in runs], "o-", label="peak RSS, bake process")
    right.loglog(patches, [r["summed_peak_rss_bytes"] / 2**20 for r in runs], "s--",
                 label="peak RSS, all processes (summed)")
    right.set_xlabel("patches")
    right.set_ylabel("MiB")
    right.grid(True, which="both", alpha=0.3)
    right.legend()
    fig.suptitle("Goral, sparse method: Cornell box bake + 1152×900 render, 2 cores")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "bench" / "scale")
    parser.add_argument("--sizes", type=float, nargs="+", help=f"patch sizes in metres (default: {SIZES})")
    parser.add_argument("--workers", type=int, help="--workers of the bake (default: the bake's own choice)")
    parser.add_argument("--quick", action="store_true", help=f"only {QUICK}")
    parser.add_argument("--goral-args", default="", help="more flags for the bake, e.g. '--quality draft'")
    parser.add_argument("--plot-runs", type=Path, nargs="+", metavar="SCALE.json",
                        help="plot the runs of earlier results (several files make one curve) and stop")
    parser.add_argument("--plot-to", type=Path, help="where --plot-runs writes the PNG (default OUT/scale.png)")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.plot_runs:
        runs = [run for path in args.plot_runs for run in json.loads(path.read_text())["runs"]]
        plot(sorted(runs, key=lambda run: run["report"]["patches"]), args.plot_to or args.out / "scale.png")
        return 0
    sizes = args.sizes or (QUICK if args.quick else SIZES)
    runs = []
    for size in sizes:
        run = bake_once(size, args.workers, args.out, args.goral_args.split())
        runs.append(run)
        stages = {k: round(v, 2) for k, v in run["report"]["stages"].items()}
        print(f"{run['report']['patches']:>9} patches  {run['wall_seconds']:7.2f} s wall  "
              f"{run['stage_seconds']:7.2f} s stages  peak {run['peak_rss_bytes'] / 2**20:6.0f} MiB bake, "
              f"{run['summed_peak_rss_bytes'] / 2**20:6.0f} MiB all processes  {stages}",
              flush=True)
    results = {"argv": sys.argv, "machine": {"cpus": os.cpu_count(), "python": platform.python_version(),
                                             "memory_bytes": psutil.virtual_memory().total},
               "runs": runs}
    (args.out / "scale.json").write_text(json.dumps(results, indent=2) + "\n")
    plot(runs, args.out / "scale.png")
    print(args.out / "scale.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
