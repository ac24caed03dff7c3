"""``puffviz bench``: speed and work-precision report, written to a folder as ``report.md`` + PNG plots.

    puffviz bench [--out DIR] [--quick] [--sections copper,drag-refresh]

Every section is one function ``section_NAME(cfg) -> SectionResult`` (markdown tables, figure files, raw numbers
for ``results.json``) registered in :data:`SECTIONS`; a new approximation (collision prediction tolerance, number
of particles against statistical error, neighbour search against cKDTree) is a new function added there.

Timings on a shared machine are noisy: every timed quantity is repeated and reported as the median with its spread
(min..max), and every comparison is a ratio against a baseline measured in the same run (paired repeat by repeat,
variants interleaved so that a slow spell hits all of them alike). The machine's load average is recorded with the
report.

Sections
    copper        the full copper scene without collisions: cold start (fresh subprocess with an empty numba cache;
                  and with the on-disk cache already filled, a user's second start) and warm run (in-process, after
                  a first run), against variants that show where the time goes (sampling interval, turbulence off,
                  one thread).
    drag-refresh  the drag factor f held fixed between refreshes (``Params.drag_refresh_interval``) against a tight
                  ``scipy.integrate.solve_ivp`` reference of eq. 1 with f updated continuously, on the identical
                  piecewise-constant fluid velocity sequence.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from . import movie

TARGET_WARM_S = 0.3  # the speed target: warm copper run without collisions, on the project's 2-core machine
SNYDER_LUMLEY = ("hollow-glass", "corn-pollen", "glass", "copper")


# ---------------------------------------------------------------------- framework
@dataclasses.dataclass
class Config:
    """What a bench run may spend: ``quick`` shrinks every section (for the test suite)."""
    out: Path
    quick: bool = False
    log: Callable[[str], None] = print


@dataclasses.dataclass
class SectionResult:
    key: str
    title: str
    markdown: str                                   # the section's body (tables, notes), without its title
    figures: list = dataclasses.field(default_factory=list)   # file names under cfg.out
    data: dict = dataclasses.field(default_factory=dict)      # raw numbers for results.json


def _stats(values) -> dict:
    v = np.asarray(values, float)
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()), "n": int(v.size),
            "values": [float(x) for x in v]}


def _fmt_t(s: dict, unit: float = 1.0, digits: int = 3) -> str:
    """'median (min..max)' of a _stats dict, in seconds / unit."""
    f = lambda x: f"{x / unit:.{digits}g}"
    if s["n"] == 1:
        return f(s["median"])
    return f"{f(s['median'])} ({f(s['min'])}..{f(s['max'])})"


def _table(header, rows) -> str:
    """A markdown table; a '|' inside a cell (as in |Δx|) is escaped so that it does not split the cell."""
    cell = lambda c: str(c).replace("|", "\\|")
    lines = ["| " + " | ".join(map(cell, header)) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(map(cell, row)) + " |" for row in rows]
    return "\n".join(lines)


def _git_commit() -> str:
    from .paths import ROOT
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "engine"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return out.stdout.strip() + (" (engine/ has uncommitted changes)" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _machine() -> dict:
    import numba
    import scipy
    return {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(), "numba_threads": numba.get_num_threads(),
        "python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__,
        "scipy": scipy.__version__, "commit": _git_commit(),
    }


def _load() -> str:
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


# ---------------------------------------------------------------------- section: copper without collisions
_COLD_SCRIPT = r"""
import json, sys, time
t0 = time.perf_counter()
from puffviz.scenes import load_scene
import numba
t1 = time.perf_counter()
cfg = json.loads(sys.argv[1])
scene = load_scene(cfg["scene"]).with_changes(**cfg["changes"])
t2 = time.perf_counter()
sim = scene.build()
t3 = time.perf_counter()
sim.advance(scene.end_time())
t4 = time.perf_counter()
print("BENCH-JSON " + json.dumps({"import_s": t1 - t0, "scene_s": t2 - t1, "build_s": t3 - t2,
                                  "advance_s": t4 - t3, "eddies": int(sim._state.eddy_count.sum()),
                                  "samples": len(sim.statistics().time), "threads": numba.get_num_threads(),
                                  "threading_layer": numba.threading_layer()}))
"""


def _subprocess_run(scene: str, changes: dict, cache_dir: str | None, extra_env: dict | None = None) -> dict:
    """One run of the scene in a fresh Python process; ``cache_dir`` set = NUMBA_CACHE_DIR there (empty = cold)."""
    from .paths import ROOT
    env = dict(os.environ)
    env.update(extra_env or {})
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _COLD_SCRIPT, json.dumps({"scene": scene, "changes": changes})],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=1800)
    total = time.perf_counter() - t0
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("BENCH-JSON ")]
    if proc.returncode != 0 or not line:
        raise RuntimeError(f"bench subprocess failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    result = json.loads(line[-1][len("BENCH-JSON "):])
    result["process_s"] = total
    return result


def _timed_run(scene):
    """(build s, advance s, eddies drawn, samples) of one in-process run of ``scene`` to its end time."""
    t0 = time.perf_counter()
    sim = scene.build()
    t1 = time.perf_counter()
    sim.advance(scene.end_time())
    t2 = time.perf_counter()
    return t1 - t0, t2 - t1, int(sim._state.eddy_count.sum()), len(sim.statistics().time)


def section_copper(cfg: Config) -> SectionResult:
    """The copper scene without collisions: cold and warm wall time, events, samples, where the time goes."""
    import numba

    from .scenes import load_scene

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
        ("sample10", "sampling every 10 ms", {"sample_interval": 1e-2}, threads),
        ("sample100", "sampling every 100 ms (≈ events only)", {"sample_interval": 1e-1}, threads),
        ("noturb", "turbulence off, 1 ms sampling (≈ sampling only)", {"turbulence": False}, threads),
        ("onethread", "1 numba thread, 1 ms sampling", {}, 1),
        ("onethread100", "1 numba thread, sampling every 100 ms", {"sample_interval": 1e-1}, 1),
    ]
    if threads == 1:
        variants = variants[:-2]
    scenes = {k: scene.with_changes(**ch) for k, _, ch, _ in variants}

    load_before = _load()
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
        warm[key] = {"label": label, "threads": nt, "build": _stats(b), "advance": _stats(a), "total": _stats(a + b),
                     "ratio": _stats(ratio), "eddies": runs[key][0][2], "samples": runs[key][0][3]}

    # cold: fresh processes; with the on-disk cache (a user's second start), then with an empty cache (compile)
    log(f"  copper: {warm_cache_repeats} fresh process(es) with the on-disk numba cache")
    warm_cache = [_subprocess_run("copper", changes, None) for _ in range(warm_cache_repeats)]
    layer = warm_cache[0].get("threading_layer", "?")
    # the same, with environment settings a user can make, to show how much the threading costs
    env_variants = [("NUMBA_NUM_THREADS=1", {"NUMBA_NUM_THREADS": "1"})]
    if layer == "omp":
        env_variants.insert(0, ("OMP_WAIT_POLICY=PASSIVE", {"OMP_WAIT_POLICY": "PASSIVE"}))
    env_runs = {}
    for _ in range(warm_cache_repeats):   # interleaved
        for label, extra in env_variants:
            env_runs.setdefault(label, []).append(_subprocess_run("copper", changes, None, extra))
    cold = []
    for r in range(cold_repeats):
        log(f"  copper: fresh process with an empty numba cache ({r + 1}/{cold_repeats}; compiles everything)")
        d = tempfile.mkdtemp(prefix="puffviz-bench-numba-")
        try:
            cold.append(_subprocess_run("copper", changes, d))
        finally:
            shutil.rmtree(d, ignore_errors=True)
    load_after = _load()

    def proc_stats(rs):
        return {k: _stats([r[k] for r in rs]) for k in ("import_s", "build_s", "advance_s", "process_s")}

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
    md.append(_table(["quantity", "value"], [
        ["warm run (build + advance, in-process, after a first run)", f"{_fmt_t(d['total'])} s, n = {repeats}"],
        ["  of which advance", f"{_fmt_t(d['advance'])} s"],
        ["target", f"≤ {TARGET_WARM_S} s: **{verdict}** it by ×{d['total']['median'] / TARGET_WARM_S:.2f}"],
        ["cold start, empty numba cache: build + advance", f"{_fmt_t(cold_s['build_s'])} + "
                                                           f"{_fmt_t(cold_s['advance_s'])} s, n = {cold_repeats}"],
        ["cold start, empty numba cache: whole process", f"{_fmt_t(cold_s['process_s'])} s"],
        ["fresh process, on-disk cache filled (a user's second start): build + advance",
         f"{_fmt_t(wc_s['build_s'])} + {_fmt_t(wc_s['advance_s'])} s, n = {warm_cache_repeats}"],
        ["fresh process, on-disk cache filled: whole process", f"{_fmt_t(wc_s['process_s'])} s "
                                                               f"(imports {_fmt_t(wc_s['import_s'])} s)"],
    ] + [
        [f"fresh process, on-disk cache filled, {label}: build + advance",
         f"{_fmt_t(proc_stats(rs)['build_s'])} + {_fmt_t(proc_stats(rs)['advance_s'])} s, n = {len(rs)}"]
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
        rows.append([w["label"], w["threads"], f"{w['eddies']:,}", f"{w['samples']:,}", _fmt_t(w["build"]),
                     _fmt_t(w["advance"]), _fmt_t(w["ratio"])])
    md.append(_table(["variant", "threads", "eddy events", "samples", "build s", "advance s", "ratio"], rows))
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
    return SectionResult("copper", "Copper without collisions: cold and warm wall time", "\n".join(md), [fig], data)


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


# ---------------------------------------------------------------------- section: drag refresh work-precision
def _homogeneous_turbulence(params, y_over_m: float) -> dict:
    """Variances and Eulerian eddy lifetime of the decaying law at ``y_over_m`` (DESIGN.md section 1 formulas)."""
    V, M = params.mean_flow, params.grid_mesh
    s = y_over_m - params.decay_origin
    decay = s ** params.decay_exponent
    var_lat = V * V / (params.decay_lateral * decay)
    var_str = V * V / (params.decay_streamwise * decay)
    k = var_lat + 0.5 * var_str
    eps = -V * (-params.decay_exponent * k / (M * s))   # eps = -V dk/dy, k ∝ (y/M - xi0)^-n
    return {"var_lat": var_lat, "var_str": var_str, "k": k, "eps": eps, "T_I": params.eddy_time_constant * k / eps}


def _reference(times, x0, v0, uf_seq, d, rho_p, params, rtol):
    """Eq. 1 with f updated continuously, integrated by DOP853 between consecutive ``times``.

    ``uf_seq[m]`` (n, 3) is the fluid velocity seen on [times[m], times[m+1]) (the same piecewise-constant sequence
    the engine used). All n particles of one species are integrated together (one vector system); the step restarts
    at every time in ``times`` so that no step straddles a jump of u. Returns positions and velocities (len(times),
    n, 3) and the wall time.
    """
    from scipy.integrate import solve_ivp

    n = x0.shape[0]
    nu = params.fluid_kinematic_viscosity
    tau_st = rho_p * d * d / (18.0 * params.dynamic_viscosity)
    g_eff = params.gravity * (1.0 - params.fluid_density / rho_p)

    def rhs(t, y, uf):
        v = y[3 * n:].reshape(n, 3)
        slip = uf - v
        re = np.sqrt((slip * slip).sum(axis=1)) * d / nu
        f = 1.0 + 0.15 * re ** 0.687
        acc = slip * (f / tau_st)[:, None]
        acc[:, 1] -= g_eff
        return np.concatenate([y[3 * n:], acc.ravel()])

    X = np.empty((len(times), n, 3))
    U = np.empty((len(times), n, 3))
    X[0], U[0] = x0, v0
    y = np.concatenate([x0.ravel(), v0.ravel()])
    t0 = time.perf_counter()
    for m in range(len(times) - 1):
        sol = solve_ivp(rhs, (times[m], times[m + 1]), y, method="DOP853", rtol=rtol, atol=rtol * 1e-3,
                        args=(uf_seq[m],))
        if not sol.success:
            raise RuntimeError(f"reference integration failed on [{times[m]}, {times[m + 1]}]: {sol.message}")
        y = sol.y[:, -1]
        X[m + 1] = y[:3 * n].reshape(n, 3)
        U[m + 1] = y[3 * n:].reshape(n, 3)
    return X, U, time.perf_counter() - t0


def _engine_path(params, x0, v0, d, rho_p, times, seed):
    """Positions, velocities (len(times), n, 3) and fluid velocity seen (len(times), n, 3) of one engine run,
    observed at ``times`` (through the public advance/snapshot), plus the event counts."""
    from engine import Simulation

    n = x0.shape[0]
    sim = Simulation.from_arrays(params, x0, v0, np.full(n, d), np.full(n, rho_p), seed=seed)
    X = np.empty((len(times), n, 3))
    U = np.empty_like(X)
    UF = np.empty_like(X)
    for m, t in enumerate(times):
        snap = sim.advance(t).snapshot()
        X[m], U[m], UF[m] = snap.position, snap.velocity, snap.fluid_velocity_seen
    st = sim._state
    eddies = int(st.eddy_count.sum())
    # every own event after the start bumps the trajectory stamp: refreshes = events - eddy changes after t = 0
    refreshes = int(st.stamp.sum()) - (eddies - n)
    return X, U, UF, eddies, refreshes


def _check_sequence(times, bounds, uf_held):
    """The sequence must be piecewise constant on the eddies: both halves of an eddy see the same u, and every
    eddy boundary changes it (a failure means the engine's eddy times are not the ones assumed here)."""
    eddy = np.searchsorted(np.asarray(bounds), times[:-1], side="right") - 1
    for m in range(1, len(uf_held)):
        same = np.array_equal(uf_held[m], uf_held[m - 1])
        if same != (eddy[m] == eddy[m - 1]):
            raise RuntimeError(f"drag-refresh bench: the fluid velocity seen on [{times[m]}, {times[m + 1]}) "
                               f"{'did not change' if same else 'changed'} unexpectedly: the engine's eddy change "
                               f"times differ from t_k = k T")


def _engine_time(params, n, d, rho_p, v_start, t_end, seed) -> float:
    """Wall time (s) of one engine run of ``n`` particles from build to ``t_end`` (no observation in between)."""
    from engine import Simulation

    x0 = np.zeros((n, 3))
    v0 = np.tile(v_start, (n, 1))
    t0 = time.perf_counter()
    Simulation.from_arrays(params, x0, v0, np.full(n, d), np.full(n, rho_p), seed=seed).advance(t_end)
    return time.perf_counter() - t0


def section_drag_refresh(cfg: Config) -> SectionResult:
    """Error of holding f fixed between refreshes against solve_ivp with f continuous, and the engine's cost."""
    import numba

    from engine import Params, terminal_velocity

    from .scenes import load_scene

    log = cfg.log
    n = 16 if cfg.quick else 256
    n_time = 64 if cfg.quick else 512
    time_repeats = 3 if cfg.quick else 5
    y_over_m = 20.0
    seed = 7
    base = Params(collisions=False)
    turb = _homogeneous_turbulence(base, y_over_m)
    lifetime = turb["T_I"]
    t_end = 0.1 if cfg.quick else load_scene("copper").end_time()
    fractions = [None, 1.0, 0.25, 1 / 16, 1 / 64] if cfg.quick else [None, 4.0, 1.0, 0.25, 1 / 16, 1 / 64]
    params0 = base.replace(turbulence_model="homogeneous", eddy_crossing=False,
                           homogeneous_variance_lateral=turb["var_lat"],
                           homogeneous_variance_streamwise=turb["var_str"], homogeneous_eddy_lifetime=lifetime,
                           sample_interval=t_end)
    # observation times: every eddy boundary (accumulated as the engine does, t_k = t_(k-1) + T) and each midpoint
    bounds = [0.0]
    while bounds[-1] + lifetime < t_end:
        bounds.append(bounds[-1] + lifetime)
    times = sorted({t for b in bounds for t in (b, b + 0.5 * lifetime) if t < t_end} | {t_end})
    times = np.array(times)

    species_rows, data_species = [], {}
    for name in SNYDER_LUMLEY:
        sp = load_scene(name).species[0]
        d, rho_p = sp.diameter, sp.density
        tau_st = rho_p * d * d / (18.0 * base.dynamic_viscosity)
        vt = float(terminal_velocity(base, d, rho_p))
        x0 = np.zeros((n, 3))
        x0[:, 1] = y_over_m * base.grid_mesh
        v_start = np.array([0.0, base.mean_flow - vt, 0.0])
        v0 = np.tile(v_start, (n, 1))
        # the fluid velocity sequence: from the paper's setting (None), read at the midpoints, where it is the
        # value held on the whole interval [t_m, t_(m+1)) (all particles change eddies at the same times)
        settings = []
        for frac in fractions:
            h = None if frac is None else frac * tau_st
            settings.append((frac, h, params0.replace(drag_refresh_interval=h)))
        runs = {}
        for frac, h, p in settings:
            runs[frac] = _engine_path(p, x0, v0, d, rho_p, times, seed)
        # The fluid velocity held on [t_m, t_(m+1)) is the one a snapshot at t_(m+1) reports: advance(t) processes
        # the events strictly before t, so an eddy change at t_(m+1) itself is not yet applied there.
        uf_seen = runs[None][2]
        uf_held = uf_seen[1:]
        _check_sequence(times, bounds, uf_held)
        same_u = all(np.array_equal(runs[f][2], uf_seen) for f in fractions)
        log(f"  drag-refresh: {name}: reference (solve_ivp DOP853, {len(times) - 1} intervals, {n} particles)")
        Xr, Ur, ref_s = _reference(times, x0, v0, uf_held, d, rho_p, base, 1e-12)
        Xc, Uc, _ = _reference(times, x0, v0, uf_held, d, rho_p, base, 1e-10)
        floor_x = float(np.abs(Xc - Xr).max())
        floor_v = float(np.abs(Uc - Ur).max())
        # engine cost: n_time particles from build to t_end, settings interleaved, median of repeats
        # (one numba thread: the cost of the work itself, not of waiting for a second thread on a shared machine)
        t_runs = {f: [] for f in fractions}
        threads = numba.get_num_threads()
        numba.set_num_threads(1)
        try:
            for _ in range(time_repeats):
                for frac, h, p in settings:
                    t_runs[frac].append(_engine_time(p, n_time, d, rho_p, v_start, t_end, seed))
        finally:
            numba.set_num_threads(threads)
        rows = []
        for frac, h, p in settings:
            X, U, _, eddies, refreshes = runs[frac]
            ex = np.sqrt(((X - Xr) ** 2).sum(axis=2))
            ex_lat = np.sqrt(((X - Xr)[..., [0, 2]] ** 2).sum(axis=2))
            ev = np.sqrt(((U - Ur) ** 2).sum(axis=2))
            rows.append({
                "setting": "None" if frac is None else _frac_label(frac), "fraction": frac,
                "interval_s": h, "effective_interval_s": lifetime if h is None else min(h, lifetime),
                "max_dx": float(ex.max()), "rms_dx": float(np.sqrt((ex ** 2).mean())),
                "max_dx_lateral": float(ex_lat.max()), "rms_dx_lateral": float(np.sqrt((ex_lat ** 2).mean())),
                "max_dv": float(ev.max()), "rms_dv": float(np.sqrt((ev ** 2).mean())),
                "refreshes_per_particle": refreshes / n, "eddies_per_particle": eddies / n,
                "time": _stats(t_runs[frac]), "time_per_particle_s": float(np.median(t_runs[frac])) / n_time,
            })
        orders = _orders(rows)
        data_species[name] = {"diameter": d, "density": rho_p, "tau_stokes": tau_st, "terminal_velocity": vt,
                              "reference_s": ref_s, "reference_floor_dx": floor_x, "reference_floor_dv": floor_v,
                              "same_fluid_velocity": same_u, "rows": rows, "orders": orders}
        species_rows.append(name)

    fig = _plot_drag(cfg.out / "drag-refresh-work-precision.png", data_species, lifetime, n_time)
    md = _drag_markdown(cfg, data_species, turb, _homogeneous_turbulence(base, 171.0), y_over_m, lifetime, t_end,
                        n, n_time, time_repeats, len(times))
    data = {"particles": n, "timing_particles": n_time, "t_end": t_end, "y_over_m": y_over_m, "turbulence": turb,
            "eddy_lifetime": lifetime, "observations": len(times), "species": data_species}
    return SectionResult("drag-refresh", "Drag refresh: work against precision", md, [fig], data)


def _frac_label(frac: float) -> str:
    if frac >= 1:
        return f"{frac:g}τ" if frac != 1 else "τ"
    return f"τ/{1 / frac:g}"


def _orders(rows) -> list:
    """Observed order p between consecutive refresh settings (max errors): e ∝ h^p."""
    out = []
    fine = [r for r in rows if r["interval_s"] is not None and r["interval_s"] < r["effective_interval_s"] * 1.0000001
            and r["interval_s"] < 0.5 * rows[0]["effective_interval_s"]]
    for a, b in zip(fine, fine[1:]):
        ratio = a["interval_s"] / b["interval_s"]
        out.append({"from": a["setting"], "to": b["setting"],
                    "p_dx": math.log(a["max_dx"] / b["max_dx"]) / math.log(ratio) if b["max_dx"] > 0 else math.nan,
                    "p_dv": math.log(a["max_dv"] / b["max_dv"]) / math.log(ratio) if b["max_dv"] > 0 else math.nan})
    return out


def _drag_markdown(cfg, sp, turb, turb171, y_over_m, lifetime, t_end, n, n_time, time_repeats, n_obs) -> str:
    md = []
    md.append(
        "The engine's exact-exponential step holds the drag factor f = 1 + 0.15 Re_p^0.687 fixed between drag "
        "evaluations; `Params.drag_refresh_interval` = h re-evaluates it at least every h (None: only at eddy changes, "
        "the paper's choice). The reference is eq. 1 with f evaluated continuously, integrated by "
        "`scipy.integrate.solve_ivp` (DOP853, rtol = 1e-12, atol = 1e-15), restarted at every jump of the fluid "
        "velocity. τ below is each species' Stokes time ρ_p d²/(18 μ).\n\n"
        "**Same fluid-velocity sequence for both.** The comparison uses `turbulence_model = \"homogeneous\"` with "
        "`eddy_crossing = False`: every eddy lasts exactly T, so all particles change eddies at the same times "
        "t_k = t_(k-1) + T (accumulated in floating point as the engine does), whatever their velocity, and the "
        "fluctuation drawn for eddy k of particle i is a pure function of (seed, i, k) (counter-based random streams), "
        "independent of the drag refresh. The sequence u_i(t) is read back from the engine's public snapshots "
        "(`fluid_velocity_seen` at each observation time, which is the value held just before it) of the refresh-None run and handed to the reference, "
        "which integrates each eddy interval with that constant u. The runs with refresh also expose their "
        "sequences, and the report checks they are bit-identical to it. Eddy end times therefore never diverge "
        "between engine and reference, so every difference below is the error of holding f fixed (plus the "
        "reference's own error, bounded in the last column).\n\n"
        f"The homogeneous turbulence has the decaying law's values at y/M = {y_over_m:g} (the release, where it is "
        f"strongest): lateral variance {turb['var_lat']:.4g} m²/s² (u' = {math.sqrt(turb['var_lat']):.4g} m/s), "
        f"streamwise {turb['var_str']:.4g} m²/s², eddy lifetime T = T_I = 0.3 k/ε = {lifetime * 1e3:.3f} ms "
        f"and no crossing-time limit. (In the scenes T_I grows downstream in proportion to y/M − ξ0, to "
        f"{turb171['T_I'] * 1e3:.0f} ms at y/M = 171, and the crossing limit shortens the heavy particles' eddies; "
        f"the error of refresh None grows with the eddy lifetime, see the order check.) {n} particles per species (the same seed), started at the "
        f"mean flow minus the terminal velocity, t = 0 → {t_end:.4g} s; errors are over all particles at "
        f"{n_obs} observation times (every eddy boundary and mid-eddy). Cost: wall time of an engine run with "
        f"{n_time} particles from build to t_end (no observation in between) on one numba thread, median "
        f"(min..max) of {time_repeats} interleaved repeats, per particle; and refresh events per particle.")
    if cfg.quick:
        md.append("\n**--quick: few particles and a short run, for the test suite.**")
    for name, s in sp.items():
        md.append(f"\n**{name}** (d = {s['diameter'] * 1e6:g} µm, ρ_p = {s['density']:g} kg/m³, "
                  f"τ = {s['tau_stokes'] * 1e3:.4g} ms, terminal velocity {s['terminal_velocity'] * 100:.4g} cm/s, "
                  f"T/τ = {lifetime / s['tau_stokes']:.3g}; fluid velocity sequence identical in all runs: "
                  f"{'yes' if s['same_fluid_velocity'] else '**NO**'}; reference {s['reference_s']:.2f} s, its "
                  f"error bound (rtol 1e-10 vs 1e-12): |Δx| {s['reference_floor_dx']:.2g} m, "
                  f"|Δv| {s['reference_floor_dv']:.2g} m/s)\n")
        rows = []
        for r in s["rows"]:
            h = "None (eddy changes only)" if r["interval_s"] is None else f"{r['setting']} = {r['interval_s'] * 1e3:.4g} ms"
            rows.append([h, f"{r['max_dx'] * 1e6:.3g}", f"{r['rms_dx'] * 1e6:.3g}",
                         f"{r['max_dx_lateral'] * 1e6:.3g}", f"{r['rms_dx_lateral'] * 1e6:.3g}",
                         f"{r['max_dv'] * 1e3:.3g}",
                         f"{r['rms_dv'] * 1e3:.3g}", f"{r['max_dv'] / s['terminal_velocity']:.2e}",
                         f"{r['refreshes_per_particle']:.4g}", f"{r['time_per_particle_s'] * 1e6:.3g}",
                         _fmt_t(r["time"], 1e-3)])
        md.append(_table(["refresh h", "max |Δx| µm", "RMS |Δx| µm", "max lateral |Δx| µm", "RMS lateral |Δx| µm",
                          "max |Δv| mm/s", "RMS |Δv| mm/s",
                          "max |Δv| / v_t", "refreshes / particle", "µs / particle",
                          f"run ms ({n_time} p., 1 thread)"], rows))
        fin = s["rows"][-1]
        e_fin = fin["max_dv"] / s["terminal_velocity"]
        if fin["interval_s"] is not None and e_fin < 0.01 and s["orders"]:
            h1 = fin["interval_s"] * 0.01 / e_fin   # first order: e ∝ h
            md.append(f"\nFirst-order estimate of the refresh interval that keeps max |Δv| at 1 % of the terminal "
                      f"velocity: h ≈ {h1 * 1e3:.3g} ms = τ/{s['tau_stokes'] / h1:.3g}.")
        if s["orders"]:
            md.append("\nObserved order (max errors, e ∝ h^p): " + "; ".join(
                f"{o['from']} → {o['to']}: p(x) = {o['p_dx']:.2f}, p(v) = {o['p_dv']:.2f}" for o in s["orders"]))
    return "\n".join(md)


def _plot_drag(path: Path, sp, lifetime, n_time) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    (ax_xt, ax_vt), (ax_ve, ax_o) = axes
    colors = dict(zip(SNYDER_LUMLEY, ("tab:green", "tab:orange", "tab:blue", "tab:red")))
    for name, s in sp.items():
        rows = s["rows"]
        c = colors.get(name)
        t_med = np.array([r["time"]["median"] for r in rows]) / n_time * 1e6
        t_lo = np.array([r["time"]["min"] for r in rows]) / n_time * 1e6
        t_hi = np.array([r["time"]["max"] for r in rows]) / n_time * 1e6
        work = np.array([r["eddies_per_particle"] + r["refreshes_per_particle"] for r in rows])
        dx = np.array([r["max_dx"] for r in rows]) * 1e6
        dv = np.array([r["max_dv"] for r in rows]) * 1e3
        hrel = np.array([r["effective_interval_s"] / s["tau_stokes"] for r in rows])
        for ax, xs, e in ((ax_xt, t_med, dx), (ax_vt, t_med, dv), (ax_ve, work, dv)):
            ax.loglog(xs, e, "o-", color=c, label=name)
            ax.loglog(xs[:1], e[:1], "s", color=c, ms=10, mfc="none")
            for r, xc, ye in zip(rows, xs, e):
                ax.annotate(r["setting"], (xc, ye), textcoords="offset points", xytext=(5, 3), fontsize=7, color=c)
        for ax, e in ((ax_xt, dx), (ax_vt, dv)):
            ax.errorbar(t_med, e, xerr=[t_med - t_lo, t_hi - t_med], fmt="none", ecolor=c, alpha=0.5, capsize=2)
        ax_o.loglog(hrel, dv / 1e3 / s["terminal_velocity"], "o-", color=c, label=name)
        ax_o.loglog(hrel[:1], dv[:1] / 1e3 / s["terminal_velocity"], "s", color=c, ms=10, mfc="none")
    # first-order guide through the finest point of the species with the largest error there
    name = max(sp, key=lambda k: sp[k]["rows"][-1]["max_dv"] / sp[k]["terminal_velocity"])
    r = sp[name]["rows"][-1]
    h0 = r["effective_interval_s"] / sp[name]["tau_stokes"]
    e0 = 2.0 * r["max_dv"] / sp[name]["terminal_velocity"]
    hs = np.array([h0, h0 * 64])
    ax_o.loglog(hs, e0 * hs / h0, "k--", lw=1, label="slope 1 (first order)")
    ax_xt.set_ylabel("max |x − x_ref| (µm)")
    ax_vt.set_ylabel("max |u_p − u_p,ref| (mm/s)")
    ax_ve.set_ylabel("max |u_p − u_p,ref| (mm/s)")
    for ax in (ax_xt, ax_vt):
        ax.set_xlabel(f"cost: engine wall time per particle (µs; {n_time} particles, 1 thread; bars min..max)",
                      fontsize=9)
    ax_ve.set_xlabel("work: drag evaluations per particle (eddy changes + refreshes)")
    ax_o.set_xlabel("interval over which f is held fixed, min(h, T) / τ")
    ax_o.set_ylabel("max |u_p − u_p,ref| / terminal velocity")
    ax_xt.set_title("position error against wall time", fontsize=10)
    ax_vt.set_title("velocity error against wall time", fontsize=10)
    ax_ve.set_title("velocity error against drag evaluations", fontsize=10)
    ax_o.set_title("order check", fontsize=10)
    for ax in axes.ravel():
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Drag refresh work–precision against solve_ivp with f continuous (eddy lifetime T = "
                 f"{lifetime * 1e3:.2f} ms; open squares: refresh None)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path.name


# ---------------------------------------------------------------------- registry, report, command line
from . import bench_app, bench_collisions, bench_sweep  # noqa: E402  (their sections use the helpers above)

SECTIONS: dict[str, tuple[str, Callable[[Config], SectionResult]]] = {
    "copper": ("the copper scene without collisions: cold and warm wall time", section_copper),
    "drag-refresh": ("drag refresh interval: error against solve_ivp and cost", section_drag_refresh),
    "movie": ("puffviz movie: frames per second at 1280x720, share of time simulating", movie.section_movie),
    "collisions": ("the copper scene with collisions: cold and warm, events per second",
                   bench_collisions.section_collisions),
    "neighbours": ("neighbour search: the engine's cell grid against cKDTree and freud",
                   bench_collisions.section_neighbours),
    "scaling": ("time per simulated second from 10^3 to 10^6 particles", bench_collisions.section_scaling),
    "sweep": ("the same sweep on 1 and 2 local Dask workers: speed-up, overhead per run", bench_sweep.section_sweep),
    "app": ("the app in Chromium: view updates per second, first frame, control latency, plot lag", bench_app.section_app),
}


def run_bench(out, quick: bool = False, sections=None, log=print) -> dict:
    """Run the chosen sections (default: all), write ``out/report.md``, its PNGs and ``out/results.json``.

    Returns {section key: SectionResult}.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    keys = list(SECTIONS) if sections is None else list(sections)
    unknown = [k for k in keys if k not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown bench section(s) {unknown}; known: {', '.join(SECTIONS)}")
    cfg = Config(out=out, quick=quick, log=log)
    machine = _machine()
    results = {}
    t0 = time.perf_counter()
    for k in keys:
        log(f"bench: {k} — {SECTIONS[k][0]}")
        ts = time.perf_counter()
        results[k] = SECTIONS[k][1](cfg)
        results[k].data["section_wall_s"] = time.perf_counter() - ts
    total = time.perf_counter() - t0
    lines = [f"# puffviz bench{' (--quick)' if quick else ''}", "",
             f"{machine['date']}, commit {machine['commit']}; {machine['platform']}, {machine['cpu_count']} CPU(s), "
             f"{machine['numba_threads']} numba thread(s); Python {machine['python']}, numpy {machine['numpy']}, "
             f"numba {machine['numba']}, scipy {machine['scipy']}. Bench wall time {total:.0f} s.", ""]
    for k in keys:
        r = results[k]
        lines += [f"## {r.title}", "", r.markdown, ""]
        lines += [f"![{f}]({f})" for f in r.figures] + [""]
    (out / "report.md").write_text("\n".join(lines))
    payload = {"machine": machine, "quick": quick, "sections": {k: results[k].data for k in keys}}
    (out / "results.json").write_text(json.dumps(payload, indent=1, default=_json_default))
    log(f"bench: wrote {out / 'report.md'}, {out / 'results.json'} and "
        f"{', '.join(f for k in keys for f in results[k].figures)}")
    return results


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def register(subparsers) -> None:
    """Add the ``bench`` subcommand to the ``puffviz`` command line (``subparsers`` from argparse)."""
    p = subparsers.add_parser(
        "bench", help="speed and work-precision report (markdown + PNG)",
        description="Write report.md, results.json and PNG plots to --out: " +
                    "; ".join(f"{k}: {v[0]}" for k, v in SECTIONS.items()) + ".")
    p.add_argument("--out", default="bench-report", help="output folder (default: ./bench-report)")
    p.add_argument("--quick", action="store_true", help="small sizes and few repeats (minutes; for tests)")
    p.add_argument("--sections", help=f"comma-separated sections to run (default: all of {','.join(SECTIONS)})")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    """``puffviz bench``: run the report; bad flags raise the command line's UsageError."""
    sections = None
    if getattr(args, "sections", None):
        sections = [s.strip() for s in args.sections.split(",") if s.strip()]
        unknown = [s for s in sections if s not in SECTIONS]
        if unknown or not sections:
            _usage(f"--sections: unknown section(s) {unknown or [args.sections]}; known: {','.join(SECTIONS)}")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".puffviz-bench-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        _usage(f"--out: cannot write to {str(out)!r}: {err.strerror or err}")
    run_bench(out, quick=bool(args.quick), sections=sections)
    return 0


def _usage(message):
    try:
        from .cli import UsageError
    except ImportError:  # the command line module is not there: a plain ValueError
        raise ValueError(message) from None
    raise UsageError(message)
