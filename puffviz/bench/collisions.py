"""Bench section ``collisions``: the full copper scene with collisions, cold and warm, events per second.

Cold: a fresh process with an empty numba cache; warm: in-process, with the same scene without collisions measured
in the same run as the baseline (paired repeat by repeat), and the collision engine's counters (collisions, own
events, predictions, blocks, ...) turned into rates. Two runs at once: the same scene advanced on two threads at once
(one numba thread each, as the app runs a session), against one run alone on one thread, paired: about 2 if the
engine held the GIL (the runs would take turns), about 1 where each gets a core of its own.
"""

from __future__ import annotations

import tempfile
import threading
import time

import numba
import numpy as np

from ..scenes import load_scene
from .framework import SectionResult, fmt_t, stats, subprocess_run, table, timed_run

TARGET_COLLISIONS_WARM_S = 1.5  # the speed target: warm copper run with collisions, 2-core machine
TARGET_RATIO = 4.0              # ... and at most this many times the run without collisions
TWO_AT_ONCE_T = 0.25            # s simulated by each run of the two-at-once measurement (full size)


def _advance_on_one_thread(scene, t_end, out, key):
    numba.set_num_threads(1)      # numba's thread count is per thread: this one only
    sim = scene.build()
    t0 = time.perf_counter()
    sim.advance(t_end)
    out[key] = (time.perf_counter() - t0, sim.counters["collisions"])


def two_at_once(scene, t_end, repeats, log=print) -> dict:
    """Wall time of two runs of ``scene`` advanced at once on two threads against one alone (each on one numba
    thread), alternating, ``repeats`` pairs: the ratios (paired), the walls, and each run's collision count."""
    alone, both, counts = [], [], []
    _advance_on_one_thread(scene, min(t_end, 0.002), {}, "warm")
    for r in range(repeats):
        out = {}
        th = threading.Thread(target=_advance_on_one_thread, args=(scene, t_end, out, "alone"))
        th.start()
        th.join()
        pair = [threading.Thread(target=_advance_on_one_thread, args=(scene, t_end, out, k)) for k in "ab"]
        t0 = time.perf_counter()
        for th in pair:
            th.start()
        for th in pair:
            th.join()
        both.append(time.perf_counter() - t0)
        alone.append(out["alone"][0])
        counts.append([out[k][1] for k in ("alone", "a", "b")])
        log(f"  collisions: two at once, repeat {r + 1}/{repeats}: one alone {alone[-1]:.2f} s, two at once "
            f"{both[-1]:.2f} s")
    return dict(ratio=stats(np.array(both) / np.array(alone)), alone=stats(alone), both=stats(both),
                collisions=counts)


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
    t_two = t_end if cfg.quick else min(t_end, TWO_AT_ONCE_T)
    together = two_at_once(with_c, t_two, repeats, log=cfg.log)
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
    rows.append([f"two runs at once on two threads / one alone, one numba thread each, to t = {t_two:g} s (paired)",
                 f"{fmt_t(together['ratio'])}; one alone {fmt_t(together['alone'])} s, two at once "
                 f"{fmt_t(together['both'])} s (2 if the runs took turns, 1 on a core each)"])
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
               [f"{what}, the paper's drag refresh: warm run (s)", fmt_t(ps)],
               [f"{what}: two runs at once on two threads / one alone", fmt_t(together["ratio"])]]
    if cold is not None:
        summary.append([f"{what}: cold start, empty numba cache (s)", f"{cold['process_s']:.1f}"])
    return SectionResult("collisions", "Copper with collisions", md,
                         data={"warm": ws, "without": bs, "ratio": ratio, "cold": cold, "counters": counters,
                               "paper_drag_refresh": ps, "paper_drag_refresh_counters": paper_counters,
                               "two_at_once": together,
                               "particles": n, "t_end": t_end}, summary=summary)
