"""Markdown tables of the farm benchmark's results (bench/farm.py writes them to farm.md)."""

from __future__ import annotations

import statistics

STAGES = (("form factors", "form_factors"), ("solve", "solve"), ("render", "render"),
          ("bake + render", "total"))


def med(values) -> float:
    return statistics.median(values)


def secs(seconds: float) -> str:
    return f"{seconds:.4g}"


def stage_seconds(run: dict, stage: str) -> float:
    s = run["seconds"]
    return s["bake_wall"] + s["render"] if stage == "total" else s[stage]


def markdown(results: dict) -> str:
    parts = [run_text(results)]
    for key, scene in results["speedup"].items():
        parts += [speedup_table(key, scene, results["paper_table_2"]), lanes_table(key, scene)]
    parts += [ceiling_table(results), empty_jobs_table(results["empty_jobs"], results["machine"]["runner"]),
              threads_table(results["threads"]), overhead_tables(results["overhead"]), tls_table(results["tls"])]
    return "\n\n".join(parts) + "\n"


def run_text(results: dict) -> str:
    m = results["machine"]
    start, end = m["code_start"], m["code_end"]
    code = start["commit"][:10] + (f" with changes to {', '.join(start['changed'])}" if start["changed"] else "")
    if start != end:
        code += f" (at the end: {end['commit'][:10]} {', '.join(end['changed'])})"
    steal0, busy0, total0 = m["proc_stat_start"]
    steal1, busy1, total1 = m["proc_stat_end"]
    loads = m["load_averages"]
    ticks = m["clock_ticks"]
    capacity = (total1 - total0) / ticks
    foreign = (busy1 - busy0) / ticks - m["own_cpu_seconds"]
    return (f"`{results['command']}` took {results['total_seconds']:.0f} s.\n\n"
            f"Machine: {m['cpu']} at {m['cpu_mhz']} MHz, {m['usable_cpus']} of {m['logical_cpus']} CPUs "
            f"usable; Python {m['python']}, numpy {m['numpy']} ({m['blas']}), embreex {m['embreex']}, "
            f"distributed {m['distributed']}; thread variables {m['thread_env'] or 'none'}. "
            f"Load average (1 min) {loads['start'][0]:.2f} at the start, "
            + ", ".join(f"{v[0]:.2f} {k.replace('_', ' ')}" for k, v in loads.items() if k not in ("start", "end"))
            + f", {loads['end'][0]:.2f} at the end. CPU time stolen by the hypervisor during the run: "
            f"{100 * (steal1 - steal0) / max(total1 - total0, 1):.1f} % of all CPU time; the two CPUs were busy "
            f"{100 * (busy1 - busy0) / max(total1 - total0, 1):.0f} % of the time; processes other than this "
            f"benchmark's used {foreign:.0f} CPU-seconds ({100 * foreign / capacity:.1f} % of the two CPUs' "
            f"{capacity:.0f} s). "
            f"Runner constants: IN_FLIGHT {m['runner']['IN_FLIGHT']} per worker thread, WATCH {m['runner']['WATCH']} s, "
            f"FARM_MIN_JOBS {m['runner']['FARM_MIN_JOBS']}. Code: {code}.")


def speedup_table(key: str, scene: dict, paper: dict) -> str:
    runs = scene["runs"]
    s = scene["settings"]
    method = (f"analytic, {s['samples']}×{s['samples']} points" if s["method"] == "analytic"
              else f"hemisphere, {s['rays']} rays/patch")
    repeats = len(runs["here"])
    lines = [f"**{key} scene**: Cornell box, {scene['patches']:,} patches (patch_size {s['patch_size']} m), "
             f"{method}, {scene['jobs']['form_factors']} form-factor jobs of {s['block_rows']} rows, solver "
             f"{s['solver']}, render {scene['jobs']['render']} tiles at aa=1. Seconds: median (min) of "
             f"{repeats}; speed-up S and efficiency E = S / 2 from the medians.", "",
             "| stage | here | 1 worker | 2 workers | S 2w vs 1w | E | S 2w vs here | E | 1w vs here |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for label, stage in STAGES:
        values = {name: [stage_seconds(r, stage) for r in rs] for name, rs in runs.items()}
        h, one, two = (med(values[n]) for n in ("here", "farm 1", "farm 2"))
        cells = [f"{secs(med(v))} ({secs(min(v))})" for v in values.values()]
        lines.append(f"| {label} | {' | '.join(cells)} | {one / two:.2f} | {one / two / 2:.2f} | "
                     f"{h / two:.2f} | {h / two / 2:.2f} | {h / one:.2f} |")
    if key == "1k":
        lines.append(f"| paper, Table 2: form factors, {paper['processors']} processors | | | | "
                     f"{paper['speedup']} | {paper['efficiency']:.2f} | | | |")
    rays = {name: sorted({r["rays"] for r in rs}) for name, rs in runs.items()}
    iterations = sorted({r["iterations"] for rs in runs.values() for r in rs})
    jobs = {"here": med([r["here_job_seconds"]["median"] for r in runs["here"]])}
    jobs.update({n: med([r["lanes"]["form_factors"]["job_seconds"]["median"] for r in runs[n]])
                 for n in ("farm 1", "farm 2")})
    lines += ["", f"Rays cast: {', '.join(f'{n} {v}' for n, v in rays.items())}; solver iterations {iterations}. "
              "One compute_block job, median seconds (here: between the runner's on_done calls; farms: "
              "Dask's task stream): " + ", ".join(f"{n} {secs(v)}" for n, v in jobs.items()) + "."]
    return "\n".join(lines)


def lanes_table(key: str, scene: dict) -> str:
    """Where each farm's time went, from the task stream of the median repeat."""
    lines = [f"Where the {key} scene's farm time went (the repeat with the median form-factor time). Lanes are "
             "worker threads; lead, busy, gaps and tail are means over lanes and add up to the call's wall "
             "time; CPU is seconds per process during the calls:", "",
             "| farm | calls | wall s | jobs | lead | busy | gaps | tail | utilisation | job s median (min–max) "
             "| transfer s | CPU client | CPU scheduler | CPU workers | CPU idle farms |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name in ("farm 1", "farm 2"):
        runs = scene["runs"][name]
        run = sorted(runs, key=lambda r: r["seconds"]["form_factors"])[len(runs) // 2]
        ff = run["calls"]["form_factors"]
        summaries = ff["by_function"]["block_summary"]
        lines.append(f"| {name} | form-factor stage, as the bake times it | {secs(run['seconds']['form_factors'])} "
                     f"| {ff['jobs']} | | | | | | | | {_cpu(ff['cpu'])} |")
        lines.append(_lane_row(name, "&emsp;compute_block jobs (runner.keep)", run["lanes"]["form_factors"]))
        lines.append(f"| {name} | &emsp;block_summary jobs (escape, rays) | {secs(summaries['seconds'])} | "
                     f"{summaries['jobs']} | | | | | | | | | | | |")
        if run["lanes"].get("lu_bands"):
            lines.append(_lane_row(name, "solve_band_lu jobs (one per colour band)", run["lanes"]["lu_bands"]))
        products = run["lanes"]["jacobi_products"]
        if products:
            lines.append(f"| {name} | block_product jobs, F·B ({products['calls']} calls) | "
                         f"{secs(products['wall'])} | {products['jobs']} | | | | | {products['utilisation']:.1%} | "
                         f"{secs(products['compute_per_job'])} (mean) | | {_cpu(run['calls']['solve']['cpu'])} |")
        lines.append(_lane_row(name, "render_tile jobs", run["lanes"]["render"], run["calls"]["render"]["cpu"]))
    one = med([r["lanes"]["form_factors"]["compute_sum"] for r in scene["runs"]["farm 1"]])
    two = med([r["lanes"]["form_factors"]["compute_sum"] for r in scene["runs"]["farm 2"]])
    u1 = med([r["lanes"]["form_factors"]["utilisation"] for r in scene["runs"]["farm 1"]])
    u2 = med([r["lanes"]["form_factors"]["utilisation"] for r in scene["runs"]["farm 2"]])
    lines += ["", f"Form-factor jobs' compute seconds summed over all jobs (median of repeats): {secs(one)} s on "
              f"1 worker, {secs(two)} s on 2 ({two / one:.3f}×). The compute_block window's efficiency factors "
              f"as (compute 1w / compute 2w) × (utilisation 2w / utilisation 1w) = {one / two:.3f} × "
              f"{u2 / u1:.3f} = {one / two * u2 / u1:.3f}."]
    return "\n".join(lines)


def _cpu(cpu: dict) -> str:
    return " | ".join(secs(cpu[k]) for k in ("client", "scheduler", "workers", "idle farms"))


def _lane_row(name: str, label: str, lane: dict, cpu: dict | None = None) -> str:
    part, job = lane["mean_per_lane"], lane["job_seconds"]
    return (f"| {name} | {label} | {secs(lane['wall'])} | {lane['jobs']} | {secs(part['lead'])} | "
            f"{secs(part['busy'])} | {secs(part['gaps'])} | {secs(part['tail'])} | {lane['utilisation']:.1%} | "
            f"{secs(job['median'])} ({secs(job['min'])}–{secs(job['max'])}) | {secs(lane['transfer_sum'])} | "
            + (_cpu(cpu) if cpu else " | | | ") + " |")


def ceiling_table(results: dict) -> str:
    lines = ["Without Dask: the same blocks in one plain process, then in two at once (form-factor "
             "compute only, Embree scene built beforehand; alternating; efficiency = alone / slower of the pair):",
             "", "| scene | blocks | alone s median (min) | pair s median (slower) | efficiency median (min–max) |",
             "|---|---:|---:|---:|---:|"]
    for key, c in results["ceiling"].items():
        slower = [max(p) for p in c["pair_seconds"]]
        lines.append(f"| {key} | {len(c['blocks'])} | {secs(med(c['alone_seconds']))} "
                     f"({secs(min(c['alone_seconds']))}) | {secs(med(slower))} | {med(c['efficiency']):.3f} "
                     f"({min(c['efficiency']):.3f}–{max(c['efficiency']):.3f}) |")
    return "\n".join(lines)


def empty_jobs_table(empty: dict, runner: dict) -> str:
    lines = [f"Jobs that do nothing (`operator.index`), {next(iter(empty.values()))['jobs']} at a time: "
             "milliseconds per job through Goral's runner (at most IN_FLIGHT per worker thread at once, "
             "the next sent when Dask reports one done) and through Dask alone (client.map + gather, "
             "all at once), and, median (min) of 20: one submit-to-result round trip, a gather of a job "
             "already done, and `client.nthreads()` (the runner counts threads once a call and once "
             "a WATCH):", "",
             "| farm | runner ms/job | Dask map ms/job | round trip ms | gather of a done job ms | "
             "nthreads ms |", "|---|---:|---:|---:|---:|---:|"]
    for name, e in empty.items():
        lines.append(f"| {name} | {1e3 * e['runner_per_job']:.2f} | {1e3 * e['dask_map_per_job']:.2f} | "
                     + " | ".join(f"{1e3 * e[k]['median']:.2f} ({1e3 * e[k]['min']:.2f})"
                                  for k in ("round_trip", "result_of_done_job", "nthreads")) + " |")
    return "\n".join(lines)


def threads_table(threads: dict) -> str:
    lines = ["Form-factor stage alone (jobs and summaries, fresh geometry so sending it and the Embree build "
             "included), per farm shape (processes × threads); median (min):", "",
             "| scene | 1 × 1 s | 1 × 2 s | 2 × 1 s | S threads | S processes | utilisation 1 × 2 | "
             "utilisation 2 × 1 | gaps per lane 1 × 2 / 2 × 1 s | job s median 1 × 1 / 1 × 2 / 2 × 1 | "
             "rays reported 1 × 1 / 1 × 2 / 2 × 1 |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for key, t in threads.items():
        v = {n: [r["seconds"] for r in rs] for n, rs in t["runs"].items()}
        m = {n: med(x) for n, x in v.items()}
        u = {n: med([r["lanes"]["utilisation"] for r in rs]) for n, rs in t["runs"].items()}
        rays = " / ".join(f"{sorted({r['rays'] for r in rs})}" for rs in t["runs"].values())
        gaps = {n: med([r["lanes"]["mean_per_lane"]["gaps"] for r in rs]) for n, rs in t["runs"].items()}
        job = {n: med([r["lanes"]["job_seconds"]["median"] for r in rs]) for n, rs in t["runs"].items()}
        lines.append(f"| {key} ({t['patches']:,}, {t['method']}) | "
                     + " | ".join(f"{secs(m[n])} ({secs(min(v[n]))})" for n in ("1 × 1", "1 × 2", "2 × 1"))
                     + f" | {m['1 × 1'] / m['1 × 2']:.2f} | {m['1 × 1'] / m['2 × 1']:.2f} | {u['1 × 2']:.1%} | "
                     f"{u['2 × 1']:.1%} | {secs(gaps['1 × 2'])} / {secs(gaps['2 × 1'])} | "
                     + " / ".join(secs(job[n]) for n in ("1 × 1", "1 × 2", "2 × 1")) + f" | {rays} |")
    digests = {n: sorted({r["f_sha256"] for r in rs}) for n, rs in threads["1k"]["runs"].items()
               if all("f_sha256" in r for r in rs)}
    if digests:
        same = len({d for ds in digests.values() for d in ds}) == 1
        lines += ["", f"F of the 1k scene, sha256 prefix per shape: "
                  + ", ".join(f"{n} {ds}" for n, ds in digests.items()) + f" (all identical: {same})."]
    return "\n".join(lines)


def overhead_tables(o: dict) -> str:
    steps = ("scheduler_ready_workers_spawned", "client_connected", "workers_ready", "code_checked", "teardown")
    lines = [f"Start-up of a 2-worker local farm, the steps of farm_runner (seconds from the start, median (min) "
             f"of {len(o['startup'])}); one `python -c 'import distributed, goral…'` takes "
             f"{secs(med(o['imports']))} s ({secs(min(o['imports']))}):", "",
             "| step | median s | min s |", "|---|---:|---:|"]
    for step in steps:
        values = [s[step] for s in o["startup"]]
        lines.append(f"| {step.replace('_', ' ')} | {secs(med(values))} | {secs(min(values))} |")
    lines += ["", "Sending a bake's geometry to the farm (the runner's job that carries it, until it is in a "
              "worker's memory; median (min)) and the Embree scene "
              "each worker builds on first use:", "",
              "| patches | triangles | pickled MB | send s | Embree build s |", "|---:|---:|---:|---:|---:|"]
    for s in o["scatter"]:
        lines.append(f"| {s['patches']:,} | {s['triangles']:,} | {s['pickled_bytes'] / 1e6:.2f} | "
                     f"{secs(s['scatter_seconds']['median'])} ({secs(s['scatter_seconds']['min'])}) | "
                     f"{secs(s['embree_build_seconds'])} |")
    small = o["small"]
    here = [s["bake_wall"] + s["render"] for s in small["here"]]
    farm = [s["bake_wall"] + s["render"] for s in small["farm"]]
    demand = [s["total"] for s in small["on_demand"]]
    lines += ["", "Small scene (240-patch Cornell box, analytic, LU) bake + render, median (min):", "",
              "| runner | bake s | render s | total s |", "|---|---:|---:|---:|",
              f"| here (run_here) | {secs(med([s['bake_wall'] for s in small['here']]))} | "
              f"{secs(med([s['render'] for s in small['here']]))} | {secs(med(here))} ({secs(min(here))}) |",
              f"| 2-worker farm already running | {secs(med([s['bake_wall'] for s in small['farm']]))} | "
              f"{secs(med([s['render'] for s in small['farm']]))} | {secs(med(farm))} ({secs(min(farm))}) |",
              f"| OnDemandFarm() (the CLI default), start-up and teardown included | "
              f"{secs(med([s['bake'] for s in small['on_demand']]))} | "
              f"{secs(med([s['render'] for s in small['on_demand']]))} | {secs(med(demand))} ({secs(min(demand))}) |",
              "", f"OnDemandFarm started its farm during the bake: "
              f"{sorted({s['farm_started_in_bake'] for s in small['on_demand']})}; by the end: "
              f"{sorted({s['farm_started'] for s in small['on_demand']})}."]
    cost = med([s["code_checked"] + s["teardown"] for s in o["startup"]])
    lines += ["", f"Bake alone, here against a running 2-worker farm (median (min)); the farm pays off once "
              f"'saved' exceeds the start-up and teardown, {secs(cost)} s:", "",
              "| patches | form-factor jobs | here s | farm s | saved s |", "|---:|---:|---:|---:|---:|"]
    for s in o["sweep"]:
        lines.append(f"| {s['patches']:,} | {s['jobs']} | {secs(s['here']['median'])} ({secs(s['here']['min'])}) | "
                     f"{secs(s['farm']['median'])} ({secs(s['farm']['min'])}) | "
                     f"{secs(s['here']['median'] - s['farm']['median'])} |")
    even = break_even(o["sweep"], cost)
    lines += ["", f"Break-even (linear between the rows): {even}."]
    st = o["stale_keys"]
    lines += ["", f"Two bakes with different form-factor settings (samples 2, then 1) on one runner: second F "
              f"identical to the first: {st['second_equals_first']}; identical to the in-process bake of the "
              f"second settings: {st['second_equals_in_process']}; rays reported {st['rays']}."]
    return "\n".join(lines)


def break_even(sweep: list[dict], cost: float) -> str:
    points = [(s["patches"], s["jobs"], s["here"]["median"] - s["farm"]["median"]) for s in sweep]
    for (n0, j0, d0), (n1, j1, d1) in zip(points, points[1:]):
        if d0 < cost <= d1:
            share = (cost - d0) / (d1 - d0)
            return (f"about {n0 + share * (n1 - n0):.0f} patches, {j0 + share * (j1 - j0):.1f} form-factor "
                    "jobs (jobs sized by their work, so their count grows as patches²)")
    if points and points[0][2] >= cost:
        return f"below {points[0][0]} patches"
    return f"above {points[-1][0]} patches (not reached in the sweep)"


def tls_table(t: dict) -> str:
    lines = [f"The same 2-worker farm over tcp:// and over tls:// ({t['patches']:,}-patch scene, F kept on "
             f"the farm; alternating; median (min) of {len(t['tcp']['runs'])}):", "",
             "| | tcp | tls | tls / tcp |", "|---|---:|---:|---:|"]

    def row(label, get, scale=1.0, unit=""):
        a = [get(r) * scale for r in t["tcp"]["runs"]]
        b = [get(r) * scale for r in t["tls"]["runs"]]
        lines.append(f"| {label} | {secs(med(a))}{unit} ({secs(min(a))}) | {secs(med(b))}{unit} ({secs(min(b))}) | "
                     f"{med(b) / med(a):.2f} |")

    row("Jacobi solve s", lambda r: r["solve"])
    row("  F·B product job, wall ms per job", lambda r: r["products"]["wall_per_job"], 1e3)
    row("  F·B product job, compute ms per job", lambda r: r["products"]["compute_per_job"], 1e3)
    row("render s", lambda r: r["render"])
    row("  render, lane utilisation", lambda r: r["render_lanes"]["utilisation"])
    for label, get in (("start-up to code checked s", lambda x: x["startup"]["code_checked"]),
                       ("empty job through runner ms", lambda x: 1e3 * x["empty_jobs"]["runner_per_job"]),
                       ("empty job through Dask map ms", lambda x: 1e3 * x["empty_jobs"]["dask_map_per_job"]),
                       ("round trip ms", lambda x: 1e3 * x["empty_jobs"]["round_trip"]["median"]),
                       ("gather of a done job ms", lambda x: 1e3 * x["empty_jobs"]["result_of_done_job"]["median"]),
                       ("nthreads ms", lambda x: 1e3 * x["empty_jobs"]["nthreads"]["median"])):
        a, b = get(t["tcp"]), get(t["tls"])
        lines.append(f"| {label} (once) | {secs(a)} | {secs(b)} | {b / a:.2f} |")
    iterations = sorted({r["iterations"] for k in ("tcp", "tls") for r in t[k]["runs"]})
    lines += ["", f"Jacobi sweeps: {iterations}."]
    return "\n".join(lines)
