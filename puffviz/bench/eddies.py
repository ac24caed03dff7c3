"""Bench sections ``eddies`` and ``coherent``: independent against coherent eddies (Params.eddy_model).

``eddies``: the copper scene with collisions, run with independent and with coherent eddies alternately, the same
seed: the median wall time of the advance over the repeats (and its range), the events of each run (eddies met,
own events, collisions, contact predictions), and coherent eddies once more with 0.5 ms collision blocks. The
order of the runs is reversed every other repeat (A B C, C B A, ...), so that a machine that slows down or speeds
up over the section weighs on both models alike. The figure that answers "is coherent slower?" is the median of
each repeat's own ratio (coherent over the independent run beside it), with its 95 % confidence interval (the sign
test's, free of any assumption on the distribution) and the number of repeats in which coherent was the faster
(with the one-sided sign test's p-value): this machine's speed drifts by up to 2x within minutes, which moves the
two medians apart at random but each repeat's two neighbouring runs together. The ratio of the two medians is given
too. Coherent eddies give neighbours the same fluid velocity: half the collisions, but more eddy changes (a
particle changes eddy at each cell it leaves, and each change of path searches for the next exit before the path's
next drag refresh). Neighbours in one cell drift together, so the puff stays dense and its blocks hold more
candidate pairs; the relative bounds of pairs that share a fluid velocity (engine/contact.py,
engine/collisions.py) rule most of them out without a search.

``coherent``: the four Snyder & Lumley scenes without collisions, with collisions and independent eddies, and with
collisions and coherent eddies: the collision totals, <X²> when the puff passes y/M = 171, <u_p²> at 100 ms and
its mean over t >= 50 ms, the R11 integral times at the stations, and a figure like the paper's Fig. 2 with the three
sets (assets/figures/fig2-eddies.png is this figure). The coherent runs are repeated over seeds: the puff is
smaller than an eddy, so its statistics with coherent eddies come from a few cells and one seed says little.
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure
from scipy.stats import binomtest

from ..scenes import load_scene
from .framework import SNYDER_LUMLEY, SectionResult, median_interval, stats, table, timed_run

MS = 1e3
CM2 = 1e4
# Params.collision_block for the coherent runs with collisions (a speed setting: the same collisions, see
# section_eddies): at a generation's end a whole puff changes velocity at once, and the engine then ends its block
# early and builds shorter ones; a hollow-glass puff, gathered densely at the faces, still runs its first 50 ms in
# 4.1 s with 0.5 ms blocks against 8.6 s with the default 4 ms
COHERENT_BLOCK = 5e-4


def _counts(sim) -> dict:
    c = sim.counters
    return {k: int(c.get(k, 0)) for k in ("eddies", "own_events", "collisions", "predictions", "candidate_pairs")}


def section_eddies(cfg) -> SectionResult:
    base = load_scene("copper").with_changes(collisions=True)
    if cfg.quick:
        base = base.with_changes(particles=1000)
    t_end = 0.05 if cfg.quick else base.end_time()
    repeats = 1 if cfg.quick else 15
    models = ("independent", "coherent", f"coherent, {COHERENT_BLOCK * 1e3:g} ms blocks")
    changes = {models[0]: dict(eddy_model="independent"), models[1]: dict(eddy_model="coherent"),
               models[2]: dict(eddy_model="coherent", collision_block=COHERENT_BLOCK)}
    times = {m: [] for m in models}
    counts = {}
    for m in models[:2]:        # warm both (compilation is not timed)
        timed_run(base.with_changes(particles=min(base.release.count, 1000), **changes[m]), 0.01)
    for r in range(repeats):
        for m in (models if r % 2 == 0 else models[::-1]):
            cfg.log(f"  eddies: copper with collisions, {m} eddies, repeat {r + 1}/{repeats}, "
                    f"{base.release.count:,} particles to t = {t_end:.3f} s")
            sim, _, advance = timed_run(base.with_changes(**changes[m]), t_end)
            times[m].append(advance)
            counts[m] = _counts(sim)
    st = {m: stats(times[m]) for m in models}
    rows = [[m, f"{st[m]['median']:.2f} ({st[m]['min']:.2f}..{st[m]['max']:.2f})"]
            + [f"{counts[m][k]:,}" for k in ("collisions", "eddies", "own_events", "predictions")] for m in models]
    ratio = st["coherent"]["median"] / st["independent"]["median"]
    ratio2 = st[models[2]]["median"] / st["independent"]["median"]
    per_repeat = [c / i for c, i in zip(times["coherent"], times["independent"])]
    paired = stats(per_repeat)
    faster = sum(r < 1.0 for r in per_repeat)
    lo, hi = median_interval(per_repeat)
    p_faster = float(binomtest(faster, repeats, 0.5, alternative="greater").pvalue)
    interval = f"95 % interval {lo:.2f}..{hi:.2f}" if np.isfinite(lo) else "too few repeats for a 95 % interval"
    md = (f"Copper, {base.release.count:,} particles, collisions on, to t = {t_end:.3f} s, the same seed; "
          f"{repeats} repeat(s) of each, alternating (the order reversed every other repeat); medians (range). "
          f"The last row: coherent eddies with "
          f"Params.collision_block = {COHERENT_BLOCK * 1e3:g} ms (the default is "
          f"{base.params.collision_block * 1e3:g} ms), a speed setting: the same collisions and eddies.\n\n"
          + table(["eddies", "advance wall (s)", "collisions", "eddies met", "own events", "contact predictions"],
                  rows)
          + f"\n\nCoherent / independent wall time, the median of each repeat's own ratio (default blocks): "
            f"**{paired['median']:.2f}** ({interval}; range {paired['min']:.2f}..{paired['max']:.2f}); coherent was "
            f"the faster in {faster} of {repeats} repeats (one-sided sign test p = {p_faster:.3f}; target: no "
            f"slower, a median ratio of at most 1). The ratio of the "
            f"medians: {ratio:.2f} (default blocks), {ratio2:.2f} ({COHERENT_BLOCK * 1e3:g} ms blocks).\n")
    summary = [["copper with collisions: coherent / independent eddies, wall time (target <= 1)",
                f"per repeat {paired['median']:.2f} ({interval}), coherent faster in {faster} of {repeats} "
                f"(p = {p_faster:.3f}); ratio of medians {ratio:.2f} "
                f"({st['coherent']['median']:.2f} s / {st['independent']['median']:.2f} s)"]]
    return SectionResult("eddies", "Independent and coherent eddies: speed (copper, collisions)", md,
                         data={"t_end_s": t_end, "times": st, "paired_ratio": paired, "coherent_faster": faster,
                               "paired_ratio_interval95": [lo, hi], "sign_test_p": p_faster,
                               "counts": counts},
                         summary=summary)


def _at(st, t):
    k = int(np.searchsorted(st.time, t - 1e-12))
    return k if k < len(st.time) else len(st.time) - 1


def _measures(sim, scene) -> dict:
    st = sim.statistics()
    y171 = 171.0 * scene.params.grid_mesh
    k171 = int(np.searchsorted(st.mean_height[:, 0], y171))
    k171 = min(k171, len(st.time) - 1)
    late = st.time >= 0.05
    dt = scene.params.sample_interval
    r11_int = []
    for s in range(st.r11.shape[0]):
        r = st.r11[s, :, 0]
        r11_int.append(float(np.nansum(r) * dt) if np.any(np.isfinite(r)) else math.nan)
    return {"collisions": int(st.collisions[-1]), "x2_171": float(st.lateral_dispersion[k171, 0]),
            "u2_100ms": float(st.lateral_velocity_variance[_at(st, 0.1), 0]),
            "u2_mean_50ms": float(st.lateral_velocity_variance[late, 0].mean()),
            "r11_integral_s": r11_int, "time": st.time.copy(), "x2": st.lateral_dispersion[:, 0].copy(),
            "u2": st.lateral_velocity_variance[:, 0].copy(), "events": _counts(sim)}


SETS = (("no collisions", dict(collisions=False)),
        ("independent eddies", dict(collisions=True, eddy_model="independent")),
        ("coherent eddies", dict(collisions=True, eddy_model="coherent", collision_block=COHERENT_BLOCK)),
        ("coherent eddies, no collisions", dict(collisions=False, eddy_model="coherent")))
# (set, the set it is compared with) in the table
COMPARED = (("independent eddies", "no collisions"), ("coherent eddies, no collisions", "no collisions"),
            ("coherent eddies", "coherent eddies, no collisions"))


def section_coherent(cfg) -> SectionResult:
    scenes = SNYDER_LUMLEY[-1:] if cfg.quick else SNYDER_LUMLEY
    seeds = (0,) if cfg.quick else (0, 1)
    out = {}
    for name in scenes:
        scene = load_scene(name)
        if cfg.quick:
            scene = scene.with_changes(particles=1000)
        t_end = 0.05 if cfg.quick else scene.end_time()
        out[name] = {}
        for label, changes in SETS:
            runs = []
            for seed in (seeds if label.startswith("coherent") else (0,)):
                cfg.log(f"  coherent: {name}, {label}, seed {seed}, to t = {t_end:.3f} s")
                sim, _, advance = timed_run(scene.with_changes(seed=seed, **changes), t_end)
                m = _measures(sim, scene)
                m["advance_s"] = advance
                runs.append(m)
            out[name][label] = runs
    rows = []
    for name in scenes:
        for label, against in COMPARED:
            runs, base = out[name][label], out[name][against]
            tot = [r["collisions"] for r in runs]
            mean = lambda rs, key: float(np.mean([r[key] for r in rs]))   # noqa: E731
            ratio = lambda key: mean(runs, key) / mean(base, key)          # noqa: E731
            r11 = (np.mean([r["r11_integral_s"] for r in runs], axis=0)
                   / np.mean([r["r11_integral_s"] for r in base], axis=0))
            rows.append([name, f"{label} / {against}",
                         f"{int(np.mean(tot)):,}" + (f" ({min(tot):,}..{max(tot):,})" if len(tot) > 1 else ""),
                         f"{ratio('x2_171'):.2f}", f"{ratio('u2_100ms'):.2f} / {ratio('u2_mean_50ms'):.2f}",
                         " / ".join(f"{x:.2f}" for x in r11)])
    md = ("Ratios of each set to the one it is compared with (1 = no effect); independent eddies: seed 0; coherent "
          f"eddies: means over seeds {', '.join(map(str, seeds))} (collision totals: mean (range)). <u_p²> is the "
          "puff's lateral velocity variance about its mean velocity, <X²> the mean squared lateral displacement "
          "from the release: a puff inside one or two eddies moves with them, so with coherent eddies its <u_p²> "
          "collapses while <X²> (one eddy's path, a few samples) scatters from seed to seed.\n\n"
          + table(["scene", "set / compared with", "binary collisions", "<X²> at y/M 171",
                   "<u_p²> at 100 ms / mean t >= 50 ms", "R11 integral time at the stations"], rows)
          + "\n\nThe figure: lines without collisions (independent eddies), open symbols with collisions and "
            "independent eddies, filled symbols with collisions and coherent eddies (seed 0).\n")
    fig = fig_eddy_models(out, scenes)
    path = cfg.out / "fig2-eddies.png"
    fig.savefig(path, dpi=130)
    data = {n: {lab: [{k: v for k, v in r.items() if k not in ("time", "x2", "u2")} for r in runs]
                for lab, runs in d.items()} for n, d in out.items()}
    summary = [[f"{n}: collisions with independent / coherent eddies",
                f"{out[n]['independent eddies'][0]['collisions']:,} / "
                f"{int(np.mean([r['collisions'] for r in out[n]['coherent eddies']])):,}"] for n in scenes]
    return SectionResult("coherent", "Coherent eddies: the four particles (Fig. 2 with three sets)", md,
                         figures=[path.name], data=data, summary=summary)


def fig_eddy_models(out, scenes) -> Figure:
    """Fig. 2 with three sets: <X²> and <u_p²> against t for each scene, lines without collisions, open symbols
    with collisions and independent eddies, filled symbols with collisions and coherent eddies (seed 0)."""
    from ..analysis.figures import style_for

    fig = Figure(figsize=(11, 5.4), layout="constrained")
    ax_x, ax_u = fig.subplots(1, 2)
    for k, name in enumerate(scenes):
        style = style_for(name.replace("-", " "), k)
        col = style["color"]
        for label, _ in SETS[:3]:
            r = out[name][label][0]
            t = r["time"] * MS
            step = max(1, len(t) // 22)
            for ax, y in ((ax_x, r["x2"]), (ax_u, r["u2"])):
                if label == "no collisions":
                    ax.plot(t, y * CM2, color=col, linestyle=style["linestyle"], linewidth=1.6,
                            label=f"{name}, no collisions" if ax is ax_x else None)
                else:
                    filled = label == "coherent eddies"
                    ax.plot(t[::step], (y * CM2)[::step], linestyle="none", marker="o" if filled else style["marker"],
                            markersize=4.5, color=col, markerfacecolor=col if filled else "none",
                            label=f"{name}, {label}" if ax is ax_x else None)
    ax_x.set(xlabel="t (ms)", ylabel=r"$\langle X^2 \rangle$ (cm$^2$)", title="(a) lateral dispersion")
    ax_u.set(xlabel="t (ms)", ylabel=r"$\langle u_p^2 \rangle$ (cm$^2$/s$^2$)", title="(b) lateral velocity variance")
    for ax in (ax_x, ax_u):
        ax.set_xlim(left=0)
        ax.set_ylim(bottom=0)
        ax.grid(True, alpha=0.3)
    ax_x.legend(fontsize=7, ncol=2, loc="upper left")
    fig.suptitle("Collisions with independent (open) and coherent (filled) eddies; lines: no collisions")
    return fig
