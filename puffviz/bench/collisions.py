"""Bench section ``collisions``: the full copper scene with collisions, cold and warm, events per second.

Cold: a fresh process with an empty numba cache; warm: in-process, with the same scene without collisions measured
in the same run as the baseline (paired repeat by repeat), and the collision engine's counters (collisions, own
events, predictions, blocks, ...) turned into rates.
"""

from __future__ import annotations

import tempfile

import numpy as np

from ..scenes import load_scene
from .framework import SectionResult, fmt_t, stats, subprocess_run, table, timed_run

TARGET_COLLISIONS_WARM_S = 1.5  # the speed target: warm copper run with collisions, 2-core machine
TARGET_RATIO = 4.0              # ... and at most this many times the run without collisions


def section_collisions(cfg) -> SectionResult:
    """Copper with collisions: cold and warm, against the same scene without collisions in the same run."""
    n = 1000 if cfg.quick else 12800
    repeats = 1 if cfg.quick else 3
    base = load_scene("copper").with_changes(particles=n)
    t_end = 0.05 if cfg.quick else base.end_time()
    with_c = base.with_changes(collisions=True)
    without = base.with_changes(collisions=False)
    cfg.log(f"  collisions: warm-up (compiles if the cache is empty), {n} particles to t = {t_end:.3f} s")
    timed_run(with_c, 0.002)
    timed_run(without, 0.002)
    paper_drag = with_c.with_changes(drag_refresh="eddies-and-collisions")
    timed_run(paper_drag, 0.002)
    warm, base_warm, paper_warm, counters, paper_counters = [], [], [], None, None
    for r in range(repeats):
        sim, _, adv = timed_run(with_c, t_end)
        warm.append(adv)
        counters = sim.counters
        _, _, adv0 = timed_run(without, t_end)
        base_warm.append(adv0)
        sim_p, _, adv_p = timed_run(paper_drag, t_end)
        paper_warm.append(adv_p)
        paper_counters = sim_p.counters
        cfg.log(f"  collisions: repeat {r + 1}/{repeats}: {adv:.2f} s with, {adv0:.2f} s without, {adv_p:.2f} s "
                f"with the paper's drag refresh")
    changes = {"particles": n, "collisions": True}
    if cfg.quick:
        cold = None
    else:
        cfg.log("  collisions: cold start in a fresh process with an empty numba cache")
        with tempfile.TemporaryDirectory() as d:
            cold = subprocess_run("copper", changes, d)
    ws, bs = stats(warm), stats(base_warm)
    ratio = stats(np.array(warm) / np.array(base_warm))
    events = counters["collisions"] + counters["own_events"]
    rows = [
        ["warm advance, with collisions (s)", fmt_t(ws)],
        ["warm advance, same scene without collisions (s)", fmt_t(bs)],
        ["ratio with / without (paired)", f"{fmt_t(ratio)} (target ≤ {TARGET_RATIO:g}: "
                                          f"{'met' if ratio['median'] <= TARGET_RATIO else 'not met'})"],
        ["target (full scene warm, with collisions)",
         "n/a in --quick" if cfg.quick else f"<= {TARGET_COLLISIONS_WARM_S} s: "
                                            f"{'met' if ws['median'] <= TARGET_COLLISIONS_WARM_S else 'not met'}"],
    ]
    ps = stats(paper_warm)
    rows += [
        ["warm advance, with collisions, the paper's drag refresh (eddy changes and collisions only) (s)",
         f"{fmt_t(ps)}; {paper_counters['own_events']:,} own events against {counters['own_events']:,} with the "
         f"error-bound refresh, {paper_counters['collisions']:,} collisions"],
        ["cost of the accurate drag refresh: default / paper's refresh (paired)",
         fmt_t(stats(np.array(warm) / np.array(paper_warm)))],
    ]
    if cold is not None:
        rows.append(["cold: build + advance in a fresh process, empty cache (s)",
                     f"{cold['build_s']:.1f} + {cold['advance_s']:.1f}; process {cold['process_s']:.1f}"])
    per_s = ws["median"]
    rows += [
        ["binary collisions", f"{counters['collisions']:,}"],
        ["collisions per second of wall time", f"{counters['collisions'] / per_s:,.0f}"],
        ["eddy changes and drag refreshes", f"{counters['own_events']:,} ({counters['own_events'] / per_s:,.0f}/s)"],
        ["pair predictions", f"{counters['predictions']:,} ({counters['predictions'] / per_s:,.0f}/s)"],
        ["pairs excluded without a prediction", f"{counters['excluded_without_prediction']:,}"],
        ["blocks (candidate searches)", f"{counters['blocks']:,} ({counters['blocks'] / per_s:,.0f}/s)"],
        ["reserve re-searches", f"{counters['reserve_requeries']:,}"],
        ["root-finder failures", f"{counters['root_failures']}"],
        ["pressed pairs sent apart (Params.contact_duration)", f"{counters['pressed_separations']:,}"],
        ["events per second (collisions + own events)", f"{events / per_s:,.0f}"],
    ]
    what = "a short window (--quick)" if cfg.quick else "y/M 171 plus the R11 lag window"
    md = (f"{n:,} copper particles, collisions on, to t = {t_end:.3f} s ({what}), "
          f"{repeats} paired repeat(s), median (min..max).\n\n" + table(["quantity", "value"], rows))
    what = f"copper{'' if n == 12800 else f', {n:,} particles'}, with collisions"
    summary = [[f"{what}: warm run (s)", f"{fmt_t(ws)}, ×{ratio['median']:.1f} the run without"],
               [f"{what}, the paper's drag refresh: warm run (s)", fmt_t(ps)]]
    if cold is not None:
        summary.append([f"{what}: cold start, empty numba cache (s)", f"{cold['process_s']:.1f}"])
    return SectionResult("collisions", "Copper with collisions", md,
                         data={"warm": ws, "without": bs, "ratio": ratio, "cold": cold, "counters": counters,
                               "paper_drag_refresh": ps, "paper_drag_refresh_counters": paper_counters,
                               "particles": n, "t_end": t_end}, summary=summary)
