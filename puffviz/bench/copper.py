"""Bench section ``copper``: the full copper scene without collisions, cold start and warm run.

Cold start: a fresh subprocess with an empty numba cache (everything compiles), and with the on-disk cache already
filled (a user's second start). Warm run: in-process, after a first run. Against variants that show where the time
goes: the sampling interval, turbulence off, one numba thread; and, in fresh processes, the threading settings a
user can make (``NUMBA_NUM_THREADS``, and ``OMP_WAIT_POLICY``: the engine asks OpenMP to wait passively, since with
active waiting a run on a busy machine took many times longer).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from ..scenes import load_scene
from .framework import Config, SectionResult, fmt_t, load_average, stats, subprocess_run, table, timed_run

TARGET_WARM_S = 0.2  # the speed target: warm copper run without collisions, on the project's 2-core machine


def _timed_run(scene):
    """(build s, advance s, eddies drawn, samples, own events) of one in-process run of ``scene`` to its end time."""
    sim, build, advance = timed_run(scene)
    return build, advance, sim.counters["eddies"], len(sim.statistics().time), sim.counters["own_events"]


def section_copper(cfg: Config) -> SectionResult:
    """The copper scene without collisions: cold and warm wall time, events, samples, where the time goes."""
    import numba


    log = cfg.log
    particles = 256 if cfg.quick else None          # None: the scene's 12,800
    repeats = 3 if cfg.quick else 5
    cold_repeats = 1 if cfg.quick else 2
    warm_cache_repeats = 1 if cfg.quick else 3
    base = load_scene("copper")
    changes = {"collisions": False}
    if particles:
        changes["particles"] = particles
    scene = base.with_changes(**changes)
    n = scene.release.count
    end = scene.end_time()
    threads = numba.get_num_threads()

    variants = [  # (key, label, scene changes, numba threads)
        ("default", "as specified: 1 ms sampling", {}, threads),
        ("paperdrag", "drag refreshed at eddy changes only (the paper's), 1 ms sampling",
         {"drag_refresh": "eddies-and-collisions"}, threads),
        ("sample10", "sampling every 10 ms", {"sample_interval": 1e-2}, threads),
        ("sample100", "sampling every 100 ms (≈ events only)", {"sample_interval": 1e-1}, threads),
        ("noturb", "turbulence off, 1 ms sampling (≈ sampling only)", {"turbulence": False}, threads),
        ("onethread", "1 numba thread, 1 ms sampling", {}, 1),
        ("onethread100", "1 numba thread, sampling every 100 ms", {"sample_interval": 1e-1}, 1),
    ]
    if threads == 1:
        variants = variants[:-2]
    scenes = {k: scene.with_changes(**ch) for k, _, ch, _ in variants}

    load_before = load_average()
    # warm: a first run in this process (compiles, or loads the on-disk cache, and fills it), then interleaved repeats
    first = {}
    for key, label, _, nt in variants:
        numba.set_num_threads(nt)
        t0 = time.perf_counter()
        _timed_run(scenes[key])
        first[key] = time.perf_counter() - t0
    numba.set_num_threads(threads)
    log(f"  copper: first in-process run {first['default']:.2f} s; timing {len(variants)} variants x {repeats}")
    runs = {k: [] for k, *_ in variants}
    for _ in range(repeats):
        for key, label, _, nt in variants:
            numba.set_num_threads(nt)
            runs[key].append(_timed_run(scenes[key]))
        numba.set_num_threads(threads)
    warm = {}
    for key, label, ch, nt in variants:
        b = np.array([r[0] for r in runs[key]])
        a = np.array([r[1] for r in runs[key]])
        ratio = (b + a) / np.array([r[0] + r[1] for r in runs["default"]])
        warm[key] = {"label": label, "threads": nt, "build": stats(b), "advance": stats(a), "total": stats(a + b),
                     "ratio": stats(ratio), "eddies": runs[key][0][2], "samples": runs[key][0][3],
                    "own_events": runs[key][0][4]}

    # cold: fresh processes; with the on-disk cache (a user's second start), then with an empty cache (compile)
    log(f"  copper: {warm_cache_repeats} fresh process(es) with the on-disk numba cache")
    warm_cache = [subprocess_run("copper", changes, None) for _ in range(warm_cache_repeats)]
    layer = warm_cache[0].get("threading_layer", "?")
    # the same, with environment settings a user can make, to show how much the threading costs
    env_variants = [("NUMBA_NUM_THREADS=1", {"NUMBA_NUM_THREADS": "1"})]
    if layer == "omp":
        env_variants.insert(0, ("OMP_WAIT_POLICY=PASSIVE", {"OMP_WAIT_POLICY": "PASSIVE"}))
    env_runs = {}
    for _ in range(warm_cache_repeats):   # interleaved
        for label, extra in env_variants:
            env_runs.setdefault(label, []).append(subprocess_run("copper", changes, None, extra))
    cold = []
    for r in range(cold_repeats):
        log(f"  copper: fresh process with an empty numba cache ({r + 1}/{cold_repeats}; compiles everything)")
        d = tempfile.mkdtemp(prefix="puffviz-bench-numba-")
        try:
            cold.append(subprocess_run("copper", changes, d))
        finally:
            shutil.rmtree(d, ignore_errors=True)
    load_after = load_average()

    def proc_stats(rs):
        return {k: stats([r[k] for r in rs]) for k in ("import_s", "build_s", "advance_s", "process_s")}

    cold_s, wc_s = proc_stats(cold), proc_stats(warm_cache)
    d = warm["default"]
    eddies, samples = d["eddies"], d["samples"]
    rate = eddies / d["advance"]["median"]

    # where the time goes: sampling cost from the 1 ms vs 100 ms pair, event cost from the 100 ms run
    s100 = warm["sample100"]
    per_sample = (d["advance"]["median"] - s100["advance"]["median"]) / max(d["samples"] - s100["samples"], 1)
    per_event = s100["advance"]["median"] / max(s100["eddies"], 1)
    sampling_share = 1.0 - s100["advance"]["median"] / d["advance"]["median"]

    data = {}
    md = []
    md.append(f"Scene `copper`, collisions off, {n:,} particles, t = 0 → {end:.4f} s (y/M 20 → 171 plus the "
              f"{scene.params.lag_window:g} s R11 lag window), statistics every "
              f"{scene.params.sample_interval * 1e3:g} ms. {threads} numba thread(s) on {os.cpu_count()} CPU(s), "
              f"threading layer {layer}. "
              f"Load average (1/5/15 min) before: {load_before}, after: {load_after}. "
              f"Times in seconds as median (min..max) of the repeats shown.")
    if cfg.quick:
        md.append("\n**--quick: 256 particles, few repeats — these numbers say nothing about the real scene.**")
    verdict = "meets" if d["total"]["median"] <= TARGET_WARM_S else "misses"
    md.append("\n**Summary**\n")
    md.append(table(["quantity", "value"], [
        ["warm run (build + advance, in-process, after a first run)", f"{fmt_t(d['total'])} s, n = {repeats}"],
        ["  of which advance", f"{fmt_t(d['advance'])} s"],
        ["target", f"≤ {TARGET_WARM_S} s: **{verdict}** it by ×{d['total']['median'] / TARGET_WARM_S:.2f}"],
        ["cold start, empty numba cache: build + advance", f"{fmt_t(cold_s['build_s'])} + "
                                                           f"{fmt_t(cold_s['advance_s'])} s, n = {cold_repeats}"],
        ["cold start, empty numba cache: whole process", f"{fmt_t(cold_s['process_s'])} s"],
        ["fresh process, on-disk cache filled (a user's second start): build + advance",
         f"{fmt_t(wc_s['build_s'])} + {fmt_t(wc_s['advance_s'])} s, n = {warm_cache_repeats}"],
        ["fresh process, on-disk cache filled: whole process", f"{fmt_t(wc_s['process_s'])} s "
                                                               f"(imports {fmt_t(wc_s['import_s'])} s)"],
    ] + [
        [f"fresh process, on-disk cache filled, {label}: build + advance",
         f"{fmt_t(proc_stats(rs)['build_s'])} + {fmt_t(proc_stats(rs)['advance_s'])} s, n = {len(rs)}"]
        for label, rs in env_runs.items()
    ] + [
        ["first run in this bench process", f"{first['default']:.3g} s"],
        ["eddy events (eddies drawn)", f"{eddies:,} ({eddies / n:.1f} per particle, mean interaction time "
                                       f"{end * n / eddies * 1e3:.2f} ms)"],
        ["particle-intervals per second (eddy events / warm advance time)", f"{rate:.3g}"],
        ["statistics samples", f"{samples:,}"],
    ]))
    md.append("\n**Where the time goes** (warm, in-process, variants interleaved; ratio = total time / the "
              "as-specified run's, paired per repeat)\n")
    rows = []
    for key, *_ in variants:
        w = warm[key]
        rows.append([w["label"], w["threads"], f"{w['eddies']:,}", f"{w['samples']:,}", fmt_t(w["build"]),
                     fmt_t(w["advance"]), fmt_t(w["ratio"])])
    md.append(table(["variant", "threads", "eddy events", "samples", "build s", "advance s", "ratio"], rows))
    pd = warm["paperdrag"]
    md.append(f"\nThe drag factor's error-bound refresh (the default: refreshed whenever it has drifted by "
              f"{scene.params.drag_tolerance:g} from the one in use) costs ×{d['advance']['median'] / pd['advance']['median']:.2f} "
              f"the advance time of the paper's refresh at eddy changes only ({d['own_events']:,} own events, eddy "
              f"changes and refreshes, against {pd['own_events']:,}).")
    data["error_bound_refresh_cost"] = d["advance"]["median"] / pd["advance"]["median"]
    md.append(f"\nEstimated from these: one statistics sample (all {n:,} particles) costs "
              f"{per_sample * 1e3:.3g} ms ({per_sample / n * 1e9:.3g} ns per particle), one eddy event "
              f"{per_event * 1e9:.3g} ns (wall, {threads} thread(s)); sampling is {100 * sampling_share:.0f} % of the "
              f"as-specified advance time.")
    onethread = warm.get("onethread")
    if onethread:
        o1, o100 = onethread, warm["onethread100"]
        ps1 = (o1["advance"]["median"] - o100["advance"]["median"]) / max(o1["samples"] - o100["samples"], 1)
        pe1 = o100["advance"]["median"] / max(o100["eddies"], 1)
        md.append(f" On one thread: a sample costs {ps1 * 1e3:.3g} ms ({ps1 / n * 1e9:.3g} ns per particle), an eddy "
                  f"event {pe1 * 1e9:.3g} ns; sampling is "
                  f"{100 * (1 - o100['advance']['median'] / o1['advance']['median']):.0f} % of the advance time.")
        data["one_thread_per_sample_s"] = ps1
        data["one_thread_per_event_s"] = pe1
        sp = onethread["ratio"]["median"]
        md.append(f" Parallel speed-up of {threads} threads over 1: ×{sp:.2f}"
                  + (" — below 1: the threads cost more than they give here (each statistics sample is one "
                     "parallel region, and on a shared machine a thread that waits for its partner loses the core)."
                     if sp < 1 else "."))

    fig = _plot_copper(cfg.out / "copper-timing.png", warm, variants, cold_s, wc_s,
                       {k: proc_stats(v) for k, v in env_runs.items()})
    data.update({"particles": n, "end_time_s": end, "threads": threads, "load_before": load_before,
            "load_after": load_after, "warm": warm, "first_in_process_s": first, "cold_empty_cache": cold,
            "cold_disk_cache": warm_cache, "cold_disk_cache_env": env_runs, "threading_layer": layer,
            "eddies": eddies, "samples": samples,
            "particle_intervals_per_s": rate, "per_sample_s": per_sample, "per_event_s": per_event,
            "target_s": TARGET_WARM_S})
    what = f"copper{'' if n == 12800 else f', {n:,} particles'}, no collisions"
    summary = [[f"{what}: warm run (s)", f"{fmt_t(d['total'])}, {threads} thread(s)"],
               [f"{what}: cold start, empty numba cache (s)", fmt_t(cold_s["process_s"])]]
    return SectionResult("copper", "Copper without collisions: cold and warm wall time", "\n".join(md), [fig], data,
                         summary)


def _plot_copper(path: Path, warm, variants, cold_s, wc_s, env_s) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels, med, lo, hi, colors = [], [], [], [], []
    for key, *_ in variants:
        w = warm[key]["total"]
        labels.append("warm: " + warm[key]["label"])
        med.append(w["median"]); lo.append(w["min"]); hi.append(w["max"]); colors.append("tab:blue")
    groups = [("fresh process, disk cache filled: advance", wc_s, "advance_s", "tab:purple")]
    groups += [(f"fresh process, disk cache, {label}: advance", st, "advance_s", "tab:purple")
               for label, st in env_s.items()]
    groups += [("cold: fresh process, disk cache filled: whole process", wc_s, "process_s", "tab:red"),
               ("cold: fresh process, empty cache (compile): whole process", cold_s, "process_s", "tab:red")]
    for name, st, part, c in groups:
        labels.append(name)
        p = st[part]
        med.append(p["median"]); lo.append(p["min"]); hi.append(p["max"]); colors.append(c)
    y = np.arange(len(labels))[::-1]
    fig, ax = plt.subplots(figsize=(11, 0.5 * len(labels) + 1.6))
    med, lo, hi = map(np.array, (med, lo, hi))
    ax.barh(y, med, color=colors, alpha=0.8)
    ax.errorbar(med, y, xerr=[med - lo, hi - med], fmt="none", ecolor="k", capsize=3, lw=1)
    for yi, m, h in zip(y, med, hi):
        ax.text(h * 1.15, yi, f"{m:.3g} s", va="center", fontsize=8)
    ax.axvline(TARGET_WARM_S, color="tab:green", ls="--", lw=1.5, label=f"target warm ≤ {TARGET_WARM_S} s")
    ax.set_xscale("log")
    ax.set_yticks(y)
    ax.set_yticklabels(labels, fontsize=8)
    ax.set_xlabel("wall time (s), median; bars: min..max of the repeats")
    ax.set_xlim(min(lo.min(), TARGET_WARM_S) / 2, hi.max() * 6)
    ax.set_title("copper scene, collisions off: warm runs (blue: in-process, build + advance), fresh processes",
                 fontsize=10, loc="right")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path.name
