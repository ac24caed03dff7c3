"""Bench section ``sweep``: the same sweep on local Dask clusters of 1 and 2 workers, side by side.

The sweep: copper, 1,000 particles (quick: 200 particles, 0.1 s), three volume fractions x 4 seeds = 12 runs, every
run computed afresh (new output folder each time). Configurations, each a LocalCluster started once and warmed
(every worker has imported the engine and loaded the numba cache before timing starts):

    1 worker x 1 numba thread     the baseline
    2 workers x 1 numba thread    one process per core: the speed-up a sweep is for
    1 worker x 2 numba threads    the alternative use of two cores: the engine splits each run over two threads
    2 workers x 2 numba threads   oversubscribed (4 threads on 2 cores)

and, in this process without Dask, the same runs one after another on 1 numba thread (what Dask adds to that is
its overhead). Repeats are interleaved (configurations in a rotating order) so that a slow spell on the shared
machine hits all of them; the speed-up is the median of the per-repeat ratios.

Scheduling overhead per task, two ways: (workers x wall - sum of the runs' own wall times) / runs, i.e. worker
time not spent running a scene (scheduling, transfer, storing, idle workers at the end); and 200 trivial tasks
(throughput: wall / 200) and one trivial task at a time (round-trip latency), which measure Dask alone.
"""

from __future__ import annotations

import io
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from ..scenes import load_scene
from ..sweep import (load_run, local_cluster, point_scene, run_path, run_sweep, simulate, sweep_from_dict,
                     warm_kernels)
from .framework import SectionResult, fmt_t, load_average, stats, table


def _noop(i):
    return i


def _warm_worker():
    """Import the engine and load its kernels from the numba cache in a worker (a few particles, two samples)."""
    t0 = time.perf_counter()
    simulate(point_scene(load_scene("copper"), {"particles": 8, "duration": 0.002}))
    return time.perf_counter() - t0


def _bench_sweep(quick: bool):
    fixed = {"particles": 200, "duration": 0.1} if quick else {"particles": 1000}
    alphas = [0.0089, 0.0178] if quick else [0.00445, 0.0089, 0.0178]
    data = {"sweep": {"name": "bench-sweep", "scene": "copper", "seeds": 2 if quick else 4},
            "fixed": fixed, "vary": {"volume_fraction": alphas}}
    return sweep_from_dict(data, source="bench sweep")


def _same_results(folders, sweep) -> bool:
    first = folders[0]
    for run in sweep.runs:
        a, _ = load_run(run_path(first, run.key))
        for other in folders[1:]:
            b, _ = load_run(run_path(other, run.key))
            if any(not np.array_equal(a[k], b[k], equal_nan=True) for k in a):
                return False
    return True


def section_sweep(cfg) -> SectionResult:
    """The same sweep on 1 and 2 local workers (and with 2 numba threads), speed-up and overhead per task."""
    import numba

    log = cfg.log
    sweep = _bench_sweep(cfg.quick)
    n_runs = len(sweep.runs)
    repeats = 1 if cfg.quick else 3
    n_trivial = 50 if cfg.quick else 200
    configs = [("1 worker x 1 thread", 1, 1), ("2 workers x 1 thread", 2, 1)]
    if not cfg.quick:
        configs += [("1 worker x 2 threads", 1, 2), ("2 workers x 2 threads", 2, 2)]
    load_start = load_average()
    warm_kernels(sweep)
    scratch = Path(tempfile.mkdtemp(prefix="puffviz-bench-sweep-"))
    stack = []
    clients = {}
    rows = {name: {"wall": [], "task_sum": [], "overhead": []} for name, _, _ in configs}
    serial = []
    start_s, warm_s, trivial, latency = {}, {}, {}, {}
    folders = {}
    try:
        for name, workers, threads in configs:
            t0 = time.perf_counter()
            ctx = local_cluster(workers, threads)
            client = ctx.__enter__()
            stack.append(ctx)
            client.wait_for_workers(workers)
            start_s[name] = time.perf_counter() - t0
            warm_s[name] = list(client.run(_warm_worker).values())
            clients[name] = (client, workers, threads)
            log(f"  {name}: cluster started in {start_s[name]:.1f} s, workers warmed in "
                f"{max(warm_s[name]):.1f} s")
        previous = numba.get_num_threads()
        for r in range(repeats):
            order = configs[r % len(configs):] + configs[:r % len(configs)]
            numba.set_num_threads(1)
            try:
                t0 = time.perf_counter()
                for run in sweep.runs:
                    simulate(run.scene)
                serial.append(time.perf_counter() - t0)
            finally:
                numba.set_num_threads(previous)
            for name, workers, threads in order:
                client = clients[name][0]
                out = scratch / f"{name.replace(' ', '-')}-{r}"
                t0 = time.perf_counter()
                report = run_sweep(sweep, out, client=client, stream=io.StringIO(), write_aggregate=False)
                wall = time.perf_counter() - t0
                if report.failed or report.computed != n_runs:
                    raise RuntimeError(f"bench sweep on {name}: {report.failed or report.computed}")
                task_sum = float(np.sum(report.task_times_s))
                rows[name]["wall"].append(wall)
                rows[name]["task_sum"].append(task_sum)
                rows[name]["overhead"].append((workers * wall - task_sum) / n_runs)
                folders.setdefault(name, out)
            log(f"  repeat {r + 1}/{repeats}: serial {serial[-1]:.2f} s; " + "; ".join(
                f"{name} {rows[name]['wall'][-1]:.2f} s" for name, _, _ in configs))
        for name, _, _ in configs:
            client = clients[name][0]
            t0 = time.perf_counter()
            client.gather(client.map(_noop, range(n_trivial), pure=False))
            trivial[name] = (time.perf_counter() - t0) / n_trivial
            lat = []
            for i in range(10 if cfg.quick else 30):
                t0 = time.perf_counter()
                client.submit(_noop, i, pure=False).result()
                lat.append(time.perf_counter() - t0)
            latency[name] = stats(lat)
        identical = _same_results([folders[name] for name, _, _ in configs], sweep)
    finally:
        for ctx in reversed(stack):
            ctx.__exit__(None, None, None)
        shutil.rmtree(scratch, ignore_errors=True)

    base = configs[0][0]
    speedup = {name: stats(np.array(rows[base]["wall"]) / np.array(rows[name]["wall"])) for name, _, _ in configs}
    serial_s = stats(serial)
    dask_vs_serial = stats((np.array(rows[base]["wall"]) - np.array(serial)) / n_runs)
    slower = float(np.median(np.array(rows[configs[1][0]]["task_sum"]) / np.array(rows[base]["task_sum"])))
    cells = []
    for name, workers, threads in configs:
        w = stats(rows[name]["wall"])
        cells.append([name, fmt_t(w), fmt_t(stats(rows[name]["task_sum"])), f"{speedup[name]['median']:.2f}"
                      + (f" ({speedup[name]['min']:.2f}..{speedup[name]['max']:.2f})" if repeats > 1 else ""),
                      fmt_t(stats(rows[name]["overhead"]), 1e-3), f"{trivial[name] * 1e3:.2f}",
                      fmt_t(latency[name], 1e-3), f"{start_s[name]:.1f}", f"{max(warm_s[name]):.1f}"])
    md = [f"The sweep: copper, {sweep.runs[0].scene.release.count:,} particles, volume fraction "
          f"{', '.join(f'{v:g}' for _, vals in sweep.axes for v in vals)}, {len(sweep.seeds)} seeds: {n_runs} runs "
          f"to t = {sweep.runs[0].scene.end_time() * 1e3:.0f} ms, each computed afresh; {repeats} interleaved "
          f"repeat(s), median (min..max). Machine load average {load_start} at the start, {load_average()} at the end, "
          f"{os.cpu_count()} CPU(s).", "",
          table(["configuration", "sweep wall (s)", "sum of run times (s)", "speed-up vs 1 worker",
                  "overhead per run (ms)", f"trivial task, {n_trivial} at once (ms each)",
                  "trivial task round trip (ms)", "cluster start (s)", "worker warm-up (s)"], cells), "",
          f"Same runs in this process without Dask, one after another on 1 numba thread: {fmt_t(serial_s)} s; "
          f"Dask on 1 worker adds {fmt_t(dask_vs_serial, 1e-3)} ms per run to that. "
          f"Results of every configuration bitwise identical: {'yes' if identical else 'NO'}. The runs took "
          f"{slower:.2f} times as long each with 2 workers running at once as with 1 (sums of run times; the two "
          f"cores are shared with each other and with whatever else runs on the machine).", "",
          "Overhead per run = (workers x sweep wall - sum of the runs' own wall times) / runs: worker time spent "
          "on anything but running a scene (scheduling, sending the scene, returning and storing the arrays, and "
          "workers idle at the end of the sweep when runs do not divide evenly). The trivial tasks measure Dask "
          "alone. Cluster start and worker warm-up (importing the engine, loading the numba cache) are paid once "
          "per sweep and not in the sweep wall."]
    data = {"runs": n_runs, "particles": sweep.runs[0].scene.release.count, "repeats": repeats,
            "configs": {name: {"workers": w, "numba_threads": t, "wall_s": stats(rows[name]["wall"]),
                               "task_sum_s": stats(rows[name]["task_sum"]),
                               "overhead_per_run_s": stats(rows[name]["overhead"]),
                               "speedup_vs_1_worker": speedup[name], "trivial_task_s": trivial[name],
                               "trivial_round_trip_s": latency[name], "cluster_start_s": start_s[name],
                               "worker_warm_up_s": warm_s[name]} for name, w, t in configs},
            "serial_in_process_s": serial_s, "dask_minus_serial_per_run_s": dask_vs_serial,
            "identical_results": identical, "run_time_ratio_2_workers": slower, "load_start": load_start,
            "load_end": load_average()}
    figure = _plot(cfg.out / "sweep-timing.png", configs, rows, speedup, serial_s, n_runs)
    summary = [[f"sweep of {n_runs} runs: speed-up of 2 local workers over 1",
                f"{speedup[configs[1][0]]['median']:.2f}"]]
    return SectionResult("sweep", "Sweeps on Dask: 1 and 2 local workers", "\n".join(md), [figure], data, summary)


def _plot(path: Path, configs, rows, speedup, serial_s, n_runs) -> str:
    from matplotlib.figure import Figure
    fig = Figure(figsize=(11, 4.2), layout="constrained")
    ax_w, ax_o = fig.subplots(1, 2)
    names = [c[0] for c in configs]
    x = np.arange(len(names))
    walls = [np.array(rows[n]["wall"]) for n in names]
    med = np.array([np.median(w) for w in walls])
    ax_w.bar(x, med, color="#4393c3", yerr=[med - [w.min() for w in walls], [w.max() for w in walls] - med],
             capsize=4)
    ax_w.axhline(serial_s["median"], color="k", ls="--", lw=1, label="in-process, no Dask, 1 thread")
    for xi, n, m in zip(x, names, med):
        ax_w.text(xi, 0.5 * m, f"speed-up\n{speedup[n]['median']:.2f}", ha="center", va="center", fontsize=9,
                  color="white")
    ax_w.set_xticks(x, [n.replace(" x ", "\nx ") for n in names], fontsize=8)
    ax_w.set_ylabel(f"sweep wall time (s), {n_runs} runs")
    ax_w.set_title("sweep wall time (median, bars min..max); speed-up vs 1 worker x 1 thread", fontsize=10)
    ax_w.set_ylim(0, 1.25 * max(max(w.max() for w in walls), serial_s["max"]))
    ax_w.legend(fontsize=8, frameon=False, loc="upper right")
    over = [np.array(rows[n]["overhead"]) * 1e3 for n in names]
    om = np.array([np.median(o) for o in over])
    ax_o.bar(x, om, color="#d6604d", yerr=[om - [o.min() for o in over], [o.max() for o in over] - om], capsize=4)
    ax_o.set_xticks(x, [n.replace(" x ", "\nx ") for n in names], fontsize=8)
    ax_o.set_ylabel("overhead per run (ms)")
    ax_o.set_title("overhead per run: (workers x wall - sum of run times) / runs", fontsize=10)
    for ax in (ax_w, ax_o):
        ax.grid(True, axis="y", alpha=0.3)
    fig.savefig(path, dpi=120)
    return path.name
