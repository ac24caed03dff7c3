"""Benchmark sections for the collision engine (registered in puffviz/bench.py).

    collisions   the full copper scene with collisions: cold (fresh process, empty numba cache) and warm, with the
                 same scene without collisions measured in the same run as the baseline; events per second by type.
    neighbours   the neighbour search alone on the same points: the engine's cell grid (engine.neighbours.pairs_within)
                 against scipy's cKDTree and freud's AABBQuery, build plus pair query, with the pair counts checked
                 against each other.
    scaling      time per simulated second from 10^3 to 10^6 particles (copper release, collisions on).

The engine offers no approximate collision detection (every contact is found exactly, see engine/contact.py), so
there is no speed-against-missed-collisions table to report.
"""

from __future__ import annotations

import time

import numpy as np

from .bench import SectionResult, _fmt_t, _stats, _subprocess_run, _table

TARGET_COLLISIONS_WARM_S = 3.0  # the speed target: warm copper run with collisions, 2-core machine


def _run(scene, t_end=None):
    t0 = time.perf_counter()
    sim = scene.build()
    t1 = time.perf_counter()
    sim.advance(scene.end_time() if t_end is None else t_end)
    t2 = time.perf_counter()
    return sim, t1 - t0, t2 - t1


def section_collisions(cfg) -> SectionResult:
    """Copper with collisions: cold and warm, against the same scene without collisions in the same run."""
    import tempfile

    from .scenes import load_scene

    n = 1000 if cfg.quick else 12800
    repeats = 1 if cfg.quick else 3
    base = load_scene("copper").with_changes(particles=n)
    t_end = 0.05 if cfg.quick else base.end_time()
    with_c = base.with_changes(collisions=True)
    without = base.with_changes(collisions=False)
    cfg.log(f"  collisions: warm-up (compiles if the cache is empty), {n} particles to t = {t_end:.3f} s")
    _run(with_c, 0.002)
    _run(without, 0.002)
    warm, base_warm, counters = [], [], None
    for r in range(repeats):
        sim, _, adv = _run(with_c, t_end)
        warm.append(adv)
        counters = sim._collider.counter_dict()
        _, _, adv0 = _run(without, t_end)
        base_warm.append(adv0)
        cfg.log(f"  collisions: repeat {r + 1}/{repeats}: {adv:.2f} s with, {adv0:.2f} s without")
    changes = {"particles": n, "collisions": True}
    if cfg.quick:
        cold = None
    else:
        cfg.log("  collisions: cold start in a fresh process with an empty numba cache")
        with tempfile.TemporaryDirectory() as d:
            cold = _subprocess_run("copper", changes, d)
    ws, bs = _stats(warm), _stats(base_warm)
    ratio = _stats(np.array(warm) / np.array(base_warm))
    events = counters["collisions"] + counters["own_events"]
    rows = [
        ["warm advance, with collisions (s)", _fmt_t(ws)],
        ["warm advance, same scene without collisions (s)", _fmt_t(bs)],
        ["ratio with / without (paired)", _fmt_t(ratio)],
        ["target (full scene warm, with collisions)",
         "n/a in --quick" if cfg.quick else f"<= {TARGET_COLLISIONS_WARM_S} s: "
                                            f"{'met' if ws['median'] <= TARGET_COLLISIONS_WARM_S else 'not met'}"],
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
          f"{repeats} paired repeat(s), median (min..max).\n\n" + _table(["quantity", "value"], rows))
    return SectionResult("collisions", "Copper with collisions", md,
                         data={"warm": ws, "without": bs, "ratio": ratio, "cold": cold, "counters": counters,
                               "particles": n, "t_end": t_end})


def _puff_points(n, t):
    """Positions of a copper puff (no collisions) at time t, its lateral period and the particle diameter."""
    from .scenes import load_scene

    scene = load_scene("copper").with_changes(particles=n, collisions=False)
    sim = scene.build().advance(t)
    return sim.snapshot().position.copy(), sim.params.lateral_period, scene.species[0].diameter


def section_neighbours(cfg) -> SectionResult:
    """The engine's cell grid against cKDTree and freud: all pairs within a cutoff on the same points."""
    from scipy.spatial import cKDTree

    from engine.neighbours import pairs_within

    try:
        import freud
    except ImportError:  # reported in the table, not hidden
        freud = None
    n = 2000 if cfg.quick else 12800
    repeats = 3 if cfg.quick else 7
    rows, data = [], {}
    for t in ([0.0, 0.2] if cfg.quick else [0.0, 0.1, 0.4]):
        x, width, d = _puff_points(n, t)
        cutoff = 3.0 * d
        # a periodic box for every peer: lateral period W, and the open vertical direction padded by 2 cutoffs
        w = x.copy()
        w[:, 0] %= width
        w[:, 2] %= width
        w[:, 1] -= w[:, 1].min() - cutoff
        height = w[:, 1].max() + 2 * cutoff
        periods = np.array([width, 0.0, width])
        extent = np.full(n, cutoff / 2)

        def ours():
            return len(pairs_within(w, extent, periods)[0])

        def kdtree():
            tree = cKDTree(w, boxsize=[width, height * 4, width])
            return len(tree.query_pairs(cutoff, output_type="ndarray"))

        timings = {"engine cell grid (numba)": ours, "scipy cKDTree": kdtree}
        if freud is not None:
            box = freud.box.Box(Lx=width, Ly=height * 4, Lz=width)
            shifted = w - np.array([width, height * 4, width]) / 2

            def freud_query():
                aabb = freud.locality.AABBQuery(box, shifted)
                nl = aabb.query(shifted, {"r_max": cutoff, "exclude_ii": True}).toNeighborList()
                return len(nl) // 2

            timings["freud AABBQuery"] = freud_query
        ours()  # compile
        counts, times = {}, {}
        for name, f in timings.items():
            counts[name] = f()
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                f()
                ts.append(time.perf_counter() - t0)
            times[name] = _stats(ts)
        ref = times["scipy cKDTree"]["median"]
        agree = len(set(counts.values())) == 1
        for name in timings:
            rows.append([f"{t * 1e3:.0f} ms", name, counts[name], _fmt_t(times[name], 1e-3),
                         f"{ref / times[name]['median']:.2f}"])
        data[f"t={t}"] = {"counts": counts, "times": times, "agree": agree}
        if not agree:
            rows.append([f"{t * 1e3:.0f} ms", "PAIR COUNTS DISAGREE", str(counts), "", ""])
    md = (f"All pairs closer than 3 d (d = 46.5 µm) among {n:,} copper particles of a puff at several times "
          f"(laterally periodic, W = {width * 1e3:.2f} mm), build + query, median (min..max) of {repeats}. "
          f"Speed-up is cKDTree's time over each method's."
          + ("" if freud is not None else " freud is not installed (pip install freud-analysis): no freud row.")
          + "\n\n" + _table(["time", "method", "pairs", "ms", "speed-up vs cKDTree"], rows))
    return SectionResult("neighbours", "Neighbour search against cKDTree and freud", md, data=data)


def section_scaling(cfg) -> SectionResult:
    """Wall time per simulated second from 10^3 to 10^6 particles (copper release, collisions on)."""
    from .scenes import load_scene

    sizes = [1000, 10000] if cfg.quick else [1000, 10000, 100000, 1000000]
    rows, data = [], {}
    for n in sizes:
        window = 0.004 if n >= 100000 else 0.02
        scene = load_scene("copper").with_changes(particles=n, collisions=True)
        _run(scene.with_changes(particles=min(n, 1000)), 0.001)  # compiled already after the first size
        sim, build, adv = _run(scene, window)
        c = sim._collider.counter_dict()
        per_s = adv / window
        rows.append([f"{n:,}", f"{window * 1e3:.0f}", f"{build:.2f}", f"{adv:.2f}", f"{per_s:,.1f}",
                     f"{per_s / n * 1e6:.2f}", f"{c['collisions']:,}"])
        data[str(n)] = {"window_s": window, "build_s": build, "advance_s": adv, "per_simulated_s": per_s,
                        "counters": c}
        cfg.log(f"  scaling: {n:,} particles: {adv:.2f} s for {window * 1e3:.0f} ms simulated")
    md = ("The copper release scaled to N particles (same lattice proportions and volume fraction), collisions on, "
          "advanced over the first milliseconds (the densest part of the run). Time per simulated second = advance "
          "time / window.\n\n" + _table(["N", "window (ms)", "build (s)", "advance (s)", "s per simulated s",
                                         "µs per particle per simulated s", "collisions"], rows))
    return SectionResult("scaling", "Scaling with the number of particles (collisions on)", md, data=data)
