"""Bench section ``collision-accuracy``: the stepped collision detection's error against its cost.

For copper and corn pollen (the scenes ``copper`` and ``corn-pollen``, 12,800 particles, to their end time), the
exact engine (``collision_detection = "exact"``) is the reference. The stepped detection (the paper's method,
engine/stepped.py) runs at the steps 0.03, 0.1, 0.3, 1 and 3 ms with the default neighbour rule, and with each
neighbour rule (k = 1, 2, 6, 12 nearest; within 1.1 sigma and 2 sigma; "reach", sigma + v_max dt
with each particle's own speed relative to the puff's mean: r_i + r_j + (s_i + s_j) dt) at one step,
0.3 ms (RULE_STEP_S: three times the Params default of 0.1 ms, at which the k-nearest rules would take
3 to 15 minutes each on the project's 2-core machine: 54-298 s at 0.3 ms). Each run is measured against the exact one:

- total binary collisions, and those of the first 50 ms;
- the share of the exact run's collisions that it found: a collision of the same pair within one step of the exact
  one (each matched at most once, from the collision logs);
- the overlaps its steps missed (engine counter ``missed_overlaps``) and the deepest, relative to sigma;
- the relative error of <X²> and <u_p²> at 100 ms and at the end, and of the R11 integral time at the three
  stations (the integral of R11 over the lags both runs reached);
- wall time (build and advance, one run: the machine is shared, so it is noisy).

Two more runs frame the numbers: the scene without collisions (so that the paper's central result, how much
collisions reduce <X²>, <u_p²> and R11, can be given as each setting finds it), and the exact run with another seed,
whose difference from the seed-0 run is the sampling noise of these statistics: an error below it is not
distinguishable from the run-to-run scatter of a 12,800-particle puff.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from engine import Params

from ..files import write_text
from ..palette import species_color
from ..scenes import load_scene
from .framework import SectionResult, table

SCENES = ("copper", "corn-pollen")
STEPS_S = (3e-5, 1e-4, 3e-4, 1e-3, 3e-3)
RULES = ("k1", "k2", "k6", "k12", "r1.1", "r2", "reach")
DEFAULT_STEP_S = Params().collision_step
RULE_STEP_S = 3e-4       # the step of the neighbour-rule rows (the default step costs ~3 times more per run)
DEFAULT_RULE = Params().collision_neighbours
EARLY_S = 0.05
MID_S = 0.1
PAPER_TOTALS = {"corn-pollen": 49769, "copper": 42307}
ERROR_KEYS = ("x2_mid", "x2_end", "up2_mid", "up2_end")


# ---------------------------------------------------------------------- measuring one run
def sample_at(st, t: float):
    """Index of the sample at time t (s), or None past the run."""
    k = int(np.searchsorted(st.time, t - 1e-12))
    return k if k < len(st.time) else None


def run_case(scene, t_end: float, **changes) -> dict:
    """One run of ``scene`` with Params ``changes`` to ``t_end``: statistics, collision log, counters, wall time."""
    scene = scene.with_changes(**changes)
    t0 = time.perf_counter()
    sim = scene.build()
    sim.advance(t_end)
    wall = time.perf_counter() - t0
    return {"stats": sim.statistics(), "log": sim.collision_log(), "counters": sim.counters, "wall_s": wall,
            "collision_count": np.array(sim.snapshot().collision_count)}


def matched_collisions(ref, got, window: float) -> int:
    """How many collisions of the log ``ref`` have a collision of the same pair in ``got`` within ``window`` s (each
    collision of ``got`` matched at most once; in time order, the earliest unmatched candidate first)."""
    if len(ref) == 0 or len(got) == 0:
        return 0
    n = int(max(ref["j"].max(), got["j"].max())) + 1
    key_r = ref["i"].astype(np.int64) * n + ref["j"]
    key_g = got["i"].astype(np.int64) * n + got["j"]
    order_r = np.lexsort((ref["time"], key_r))
    order_g = np.lexsort((got["time"], key_g))
    kr, tr = key_r[order_r], ref["time"][order_r]
    kg, tg = key_g[order_g], got["time"][order_g]
    matched = 0
    g = 0
    ng = len(kg)
    for r in range(len(kr)):
        # skip the candidates of smaller pairs, or of this pair but too early to match this or any later one
        while g < ng and (kg[g] < kr[r] or (kg[g] == kr[r] and tg[g] < tr[r] - window)):
            g += 1
        if g < ng and kg[g] == kr[r] and abs(tg[g] - tr[r]) <= window:
            matched += 1
            g += 1
    return matched


def statistics_at(st) -> dict:
    """<X²> and <u_p²> (first species) at 100 ms and at the end of the run."""
    out = {}
    for label, k in (("mid", sample_at(st, MID_S)), ("end", len(st.time) - 1)):
        ok = k is not None and k >= 0
        out[f"x2_{label}"] = float(st.lateral_dispersion[k, 0]) if ok else math.nan
        out[f"up2_{label}"] = float(st.lateral_velocity_variance[k, 0]) if ok else math.nan
    return out


def r11_integrals(a, b) -> list:
    """The R11 integral times (s) of the statistics ``a`` and ``b`` at each station, over the lags both reached:
    [(a's, b's), ...]; NaN where fewer than two lags were reached."""
    out = []
    for s in range(len(a.station_y_over_m)):
        ra, rb = a.r11[s, :, 0], b.r11[s, :, 0]
        both = np.isfinite(ra) & np.isfinite(rb)
        k = len(both) if both.all() else int(np.argmin(both))
        if k < 2:
            out.append((math.nan, math.nan))
            continue
        lag = a.lag[:k]
        out.append((float(np.trapezoid(ra[:k], lag)), float(np.trapezoid(rb[:k], lag))))
    return out


def compare(ref: dict, run: dict, window: float | None) -> dict:
    """The measurements of ``run`` against the reference run ``ref`` (see the module docstring)."""
    st, st_ref = run["stats"], ref["stats"]
    k_early = sample_at(st, EARLY_S)
    values, values_ref = statistics_at(st), statistics_at(st_ref)
    errors = {key: values[key] / values_ref[key] - 1.0 for key in values}
    r11 = r11_integrals(st_ref, st)
    errors["r11"] = [b / a - 1.0 for a, b in r11]
    counters = run["counters"]
    n_ref = len(ref["log"])
    found = matched_collisions(ref["log"], run["log"], window) if window is not None else None
    early_ref = ref["log"][ref["log"]["time"] < EARLY_S]
    found_early = None
    if window is not None and len(early_ref):
        found_early = matched_collisions(early_ref, run["log"][run["log"]["time"] < EARLY_S + window],
                                         window) / len(early_ref)
    flat = [abs(errors[k]) for k in ERROR_KEYS] + [abs(e) for e in errors["r11"]]
    flat = [e for e in flat if math.isfinite(e)]
    return {
        "total": int(st.collisions[-1]) if len(st.collisions) else 0,
        "first_50_ms": int(st.collisions[k_early]) if k_early is not None else None,
        "found": found, "found_share": found / n_ref if found is not None and n_ref else None,
        "found_share_first_50_ms": found_early,
        "missed_overlaps": counters.get("missed_overlaps"), "deepest_overlap": counters.get("deepest_overlap"),
        "values": values, "r11_integral_s": [b for _, b in r11], "errors": errors,
        "max_abs_error": max(flat) if flat else math.nan, "wall_s": run["wall_s"],
        "particles_collided": int(np.count_nonzero(run["collision_count"])),
    }


def effects(off: dict, run: dict) -> dict:
    """The paper's central result as ``run`` finds it: with / without collisions, same seed."""
    v_off, v_on = statistics_at(off["stats"]), statistics_at(run["stats"])
    out = {key: v_on[key] / v_off[key] for key in v_on}
    out["r11"] = [b / a for a, b in r11_integrals(off["stats"], run["stats"])]
    return out


# ---------------------------------------------------------------------- the section
def settings(quick: bool) -> list:
    """(label, Params changes, step or None) of the runs: the exact one first, the dearest last."""
    steps = (1e-3, 1e-4) if quick else tuple(sorted(STEPS_S, reverse=True))
    rule_step = 1e-4 if quick else RULE_STEP_S
    rules = ("k1", "reach") if quick else RULES
    out = [("exact", {"collision_detection": "exact"}, None)]
    for step in steps:
        out.append((f"step {step * 1e3:g} ms, {DEFAULT_RULE}",
                    {"collision_detection": "stepped", "collision_step": step, "collision_neighbours": DEFAULT_RULE},
                    step))
    for rule in rules:
        if rule == DEFAULT_RULE and rule_step in steps:
            continue
        out.append((f"step {rule_step * 1e3:g} ms, {rule}",
                    {"collision_detection": "stepped", "collision_step": rule_step, "collision_neighbours": rule},
                    rule_step))
    # the cheapest first: the finest step (many steps) and the coarsest with "reach" (many neighbours each) last
    dear = {min(steps): 2, max(steps): 1} if not quick else {min(steps): 1}
    return out[:1] + sorted(out[1:], key=lambda s: dear.get(s[2], 0) if s[1]["collision_neighbours"] == DEFAULT_RULE
                            else 0)


def _warm(scene) -> None:
    """Compile the kernels of every setting on a small puff, so that no timed run includes numba's start-up."""
    small = scene.with_changes(particles=200)
    for _, changes, _ in settings(True) + [("", {"collision_detection": "stepped", "collision_neighbours": "r2"},
                                            None)]:
        run_case(small, 0.005, **changes)
    run_case(small, 0.005, collisions=False)


def section_collision_accuracy(cfg, only=None) -> SectionResult:
    data = {"steps_s": list(STEPS_S), "rules": list(RULES), "default_step_s": DEFAULT_STEP_S,
            "rule_step_s": 1e-4 if cfg.quick else RULE_STEP_S, "default_rule": DEFAULT_RULE, "scenes": {}}
    scenes = SCENES if only is None else tuple(only)
    partial = cfg.out / f"collision-accuracy-partial{'-' + '-'.join(only) if only else ''}.json"
    for name in scenes:
        scene = load_scene(name).with_changes(collisions=True, record_collisions=True)
        if cfg.quick:
            scene = scene.with_changes(particles=1000)
        t_end = 0.12 if cfg.quick else scene.end_time()
        cfg.log(f"  collision-accuracy: {name}, {scene.release.count:,} particles to t = {t_end:.3f} s: "
                f"without collisions, exact (seeds 0 and 1)")
        _warm(scene)
        off = run_case(scene, t_end, collisions=False)
        ref = None
        rows = {}
        noise = None
        for label, changes, step in settings(cfg.quick):
            run = run_case(scene, t_end, **changes)
            if ref is None:
                ref = run
                other = run_case(scene, t_end, seed=scene.seed + 1)
                noise = compare(ref, other, None)
                noise["effects"] = effects(run_case(scene, t_end, collisions=False, seed=scene.seed + 1), other)
                data["scenes"][name] = {"particles": scene.release.count, "t_end_s": t_end, "rows": rows,
                                        "noise": noise, "without_collisions": statistics_at(off["stats"]),
                                        "without_wall_s": off["wall_s"], "paper_total": PAPER_TOTALS.get(name)}
            rows[label] = compare(ref, run, step if step is not None else 0.0)
            rows[label].update(step_s=step, rule=changes.get("collision_neighbours"), effects=effects(off, run),
                               counters={k: v for k, v in run["counters"].items()})
            cfg.log(f"  collision-accuracy: {name}, {label}: {rows[label]['total']:,} collisions, found "
                    f"{rows[label]['found_share']:.3f}, max |error| {rows[label]['max_abs_error']:.3f}, "
                    f"{run['wall_s']:.1f} s")
            write_text(partial, json.dumps(data, indent=1, default=float))
    fig = plot_work_precision(cfg.out / "collision-accuracy.png", data)
    return SectionResult("collision-accuracy", "Collision detection: work against precision", markdown(cfg, data),
                         [fig], data)


# ---------------------------------------------------------------------- the report
def _pct(x, digits=1) -> str:
    return "–" if x is None or not math.isfinite(x) else f"{100 * x:+.{digits}f}"


def markdown(cfg, data) -> str:
    md = [
        "The exact engine is the reference; every other row is the stepped detection (the paper's method: fixed "
        "steps, neighbours by a rule refreshed every step, contacts on straight lines with the velocities at the step "
        "start). *found*: the share of the exact run's collisions that the run also has (same pair, within one "
        "step), over the whole run and over the first 50 ms: the collision sequence is chaotic (a contact displaced "
        "by a tiny amount changes the next ones), so runs diverge pair by pair even where their statistics agree. "
        "Errors are relative to the exact run, in %: <X²> and <u_p²> at 100 ms and at the end, the R11 "
        "integral time at the three stations. *seed 1*: the exact run with another seed, the sampling noise of these "
        "statistics. Wall time: build and advance, one run each on a shared machine (noisy)."]
    if cfg.quick:
        md.append("\n**--quick: 1,000 particles to 120 ms, two steps and two rules, for the test suite.**")
    for name, s in data["scenes"].items():
        rows_md = []
        for label, r in list(s["rows"].items()) + [("exact, seed 1 (noise)", s["noise"])]:
            e = r["errors"]
            rows_md.append([
                label, f"{r['total']:,}", "–" if r["first_50_ms"] is None else f"{r['first_50_ms']:,}",
                "–" if r["found_share"] is None else
                f"{r['found_share']:.3f} / {r['found_share_first_50_ms']:.3f}",
                "–" if r["missed_overlaps"] is None else f"{r['missed_overlaps']:,}",
                "–" if r["deepest_overlap"] is None else f"{r['deepest_overlap']:.2g}",
                f"{_pct(e['x2_mid'])} / {_pct(e['x2_end'])}", f"{_pct(e['up2_mid'])} / {_pct(e['up2_end'])}",
                " / ".join(_pct(x) for x in e["r11"]), f"{r['wall_s']:.1f}"])
        paper = f"; the paper's total {s['paper_total']:,}" if s.get("paper_total") else ""
        md.append(f"\n**{name}** ({s['particles']:,} particles, to t = {s['t_end_s']:.3f} s{paper}; without "
                  f"collisions {s['without_wall_s']:.1f} s)\n")
        md.append(table(["setting", "collisions", "first 50 ms", "found: all / first 50 ms", "missed overlaps",
                         "deepest / σ",
                         "<X²> err % 100 ms / end", "<u_p²> err % 100 ms / end", "R11 integral err % (3 stations)",
                         "wall s"], rows_md))
        eff = []
        for label, r in list(s["rows"].items()) + [("exact, seed 1 (noise)", s["noise"])]:
            f = r["effects"]
            eff.append([label, f"{f['x2_mid']:.3f} / {f['x2_end']:.3f}", f"{f['up2_mid']:.3f} / {f['up2_end']:.3f}",
                        " / ".join("–" if not math.isfinite(x) else f"{x:.3f}" for x in f["r11"]),
                        f"{r['wall_s']:.1f}"])
        md.append("\nThe paper's central result as each setting finds it (with / without collisions, same seed):\n")
        md.append(table(["setting", "<X²> 100 ms / end", "<u_p²> 100 ms / end", "R11 integral time (3 stations)",
                         "wall s"], eff))
    return "\n".join(md)


def plot_work_precision(path, data) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2))
    ax_e, ax_f, ax_t = axes
    for k, (name, s) in enumerate(data["scenes"].items()):
        c = species_color(name.replace("-", " "), k)
        rows = s["rows"]
        exact = rows["exact"]
        steps = [r for r in rows.values() if r["step_s"] is not None and r["rule"] == data["default_rule"]]
        steps.sort(key=lambda r: -r["step_s"])
        rules = [(lab, r) for lab, r in rows.items() if r["step_s"] == data["rule_step_s"]]
        for ax, key in ((ax_e, "max_abs_error"), (ax_f, "missed_per_collision"), (ax_t, "total")):
            def y(r):
                if key == "missed_per_collision":
                    return max((r["missed_overlaps"] or 0) / max(exact["total"], 1), 1e-6)
                return max(r[key], 1e-4) if key == "max_abs_error" else r[key]
            ax.plot([r["wall_s"] for r in steps], [y(r) for r in steps], "o-", color=c,
                    label=f"{name}: steps ({data['default_rule']})")
            for r in steps:
                ax.annotate(f"{r['step_s'] * 1e3:g} ms", (r["wall_s"], y(r)), textcoords="offset points",
                            xytext=(4, 3), fontsize=7, color=c)
            rr = [r for lab, r in rules if r["rule"] != data["default_rule"]]
            ax.plot([r["wall_s"] for r in rr], [y(r) for r in rr], "s", mfc="none", color=c,
                    label=f"{name}: rules at {data['rule_step_s'] * 1e3:g} ms")
            for r in rr:
                ax.annotate(r["rule"], (r["wall_s"], y(r)), textcoords="offset points", xytext=(4, -9), fontsize=7,
                            color=c)
            if key == "max_abs_error":
                ax.axhline(s["noise"]["max_abs_error"], color=c, ls=":", lw=1,
                           label=f"{name}: seed-to-seed scatter")
            if key == "total":
                ax.plot([exact["wall_s"]], [exact["total"]], "*", ms=12, color=c, label=f"{name}: exact")
                if s.get("paper_total"):
                    ax.axhline(s["paper_total"], color=c, ls="--", lw=1, label=f"{name}: the paper's total")
            elif key == "max_abs_error":
                ax.axvline(exact["wall_s"], color=c, ls="-.", lw=0.8, alpha=0.6)
    ax_e.set_yscale("log")
    ax_f.set_yscale("log")
    ticks = matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:g}" if f"{x:.0e}"[0] in "125" else "")
    for ax in axes:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(ticks)
        ax.xaxis.set_minor_formatter(ticks)
        ax.set_xlabel("wall time of the run (s, one run, shared machine)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    ax_e.set_ylabel("largest |relative error| of <X²>, <u_p²>, R11 integrals")
    ax_f.set_ylabel("overlaps missed per collision of the exact run")
    ax_t.set_ylabel("binary collisions")
    ax_e.set_title("statistics against the exact run (dash-dot: its wall time)", fontsize=10)
    ax_f.set_title("contacts the steps missed against cost", fontsize=10)
    ax_t.set_title("collision total against cost", fontsize=10)
    fig.suptitle("Stepped collision detection against the exact engine", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name
