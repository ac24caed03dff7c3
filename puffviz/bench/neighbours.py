"""Bench section ``neighbours``: the neighbour search alone, the engine's cell grid against cKDTree and freud.

The same points (a copper puff at several times, laterally periodic) go to the engine's cell grid
(``engine.neighbours.pairs_within``), scipy's ``cKDTree`` and freud's ``AABBQuery``; build plus pair query is timed,
and the pair counts are checked against each other.
"""

from __future__ import annotations

import time

import numpy as np

from ..scenes import load_scene
from .framework import SectionResult, fmt_t, stats, table


def _puff_points(n, t):
    """Positions of a copper puff (no collisions) at time t, its lateral period and the particle diameter."""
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
            times[name] = stats(ts)
        ref = times["scipy cKDTree"]["median"]
        agree = len(set(counts.values())) == 1
        for name in timings:
            rows.append([f"{t * 1e3:.0f} ms", name, counts[name], fmt_t(times[name], 1e-3),
                         f"{ref / times[name]['median']:.2f}"])
        data[f"t={t}"] = {"counts": counts, "times": times, "agree": agree}
        if not agree:
            rows.append([f"{t * 1e3:.0f} ms", "PAIR COUNTS DISAGREE", str(counts), "", ""])
    md = (f"All pairs closer than 3 d (d = 46.5 µm) among {n:,} copper particles of a puff at several times "
          f"(laterally periodic, W = {width * 1e3:.2f} mm), build + query, median (min..max) of {repeats}. "
          f"Speed-up is cKDTree's time over each method's."
          + ("" if freud is not None else " freud is not installed (pip install freud-analysis): no freud row.")
          + "\n\n" + table(["time", "method", "pairs", "ms", "speed-up vs cKDTree"], rows))
    first = next(iter(data.values()))["times"]
    summary = [["neighbour search, all pairs within 3 d" + ("" if n == 12800 else f", {n:,} particles")
                + ": engine cell grid (ms)",
                f"{fmt_t(first['engine cell grid (numba)'], 1e-3)}, "
                f"×{first['scipy cKDTree']['median'] / first['engine cell grid (numba)']['median']:.1f} faster than "
                f"cKDTree"]]
    return SectionResult("neighbours", "Neighbour search against cKDTree and freud", md, data=data, summary=summary)
