"""Dynamic load balancing: the share of form-factor blocks a worker slowed to half speed takes.

Worker 0 shares core 0 with a CPU-burning neighbour; worker 1 has core 1 to itself. With
jobs handed out as workers free up (DaskRunner, IN_FLIGHT per thread), the slow worker
should take about a third of the blocks rather than half. Needs two cores.

    .venv/bin/python bench/balance.py --out docs/results/balance.json
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

from distributed import get_task_stream

import record
from goral.core.bake import BakeSettings, bake
from goral.core.formfactors import FormFactorSettings
from goral.core.samples import cornell_box
from goral.farm.local import LocalFarm
from goral.farm.session import farm_runner


def pin(pid: int, core: int) -> None:
    """Every thread of a process onto one core (affinity is per thread)."""
    for thread in Path(f"/proc/{pid}/task").iterdir():
        os.sched_setaffinity(int(thread.name), {core})


def slow_share() -> tuple[float, int]:
    cores = sorted(os.sched_getaffinity(0))[:2]
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        with LocalFarm(workers=2) as farm:
            slow, fast = farm.worker_processes()
            settings = BakeSettings(patch_size=0.05, form_factors=FormFactorSettings(block_rows=8))
            with farm_runner(scheduler=farm.address, tls_dir=farm.tls_dir) as run:
                run.client.wait_for_workers(2, timeout=60)
                for pid, core in ((slow.pid, cores[0]), (burner.pid, cores[0]), (fast.pid, cores[1])):
                    pin(pid, core)
                names = {address: info["name"] for address, info in run.client.scheduler_info()["workers"].items()}
                with get_task_stream(run.client) as stream:
                    bake(cornell_box(), settings, run=run)
        blocks = [names[task["worker"]] for task in stream.data if "compute_block" in task["key"]]
    finally:
        burner.kill()
        burner.wait(timeout=30)
    return blocks.count("local-0") / len(blocks), len(blocks)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    if len(os.sched_getaffinity(0)) < 2:
        print("needs two cores", file=sys.stderr)
        return 2
    shares = []
    for _ in range(args.repeat):
        share, blocks = slow_share()
        shares.append(share)
        print(f"slowed worker took {share:.1%} of {blocks} blocks", flush=True)
    print(f"median {statistics.median(shares):.1%} (an even split would be 50 %)")
    record.write(args.out, "balance.py", argv, shares=shares, blocks=blocks)
    return 0


if __name__ == "__main__":
    sys.exit(main())
