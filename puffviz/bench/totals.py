"""Bench section ``totals``: what sets the collision total of the copper scene.

The totals of the four scenes come out 2.4-2.8 times the paper's (``puffviz figures``). This section measures what
they depend on, with copper and collisions on: the scene as it is; half the solids volume fraction (the lateral
period x sqrt 2); half the turbulent variances (the decay-law coefficients A doubled); another seed. For each it
gives the total, the collisions of the first 50 ms (while the puff is still near its release lattice, whose own
solids fraction pi/48 = 0.065 is seven times the scene's), and the puff's vertical rms spread at 100 and 300 ms
(a puff that spreads faster dilutes faster).
"""

from __future__ import annotations

import math

import numpy as np

from ..scenes import load_scene
from .framework import SectionResult, table, timed_run

EARLY_S = 0.05
SPREAD_AT_S = (0.1, 0.3)


def _at(st, t):
    """Index of the sample at time t (s), or None past the run."""
    k = int(np.searchsorted(st.time, t - 1e-12))
    return k if k < len(st.time) else None


def section_totals(cfg) -> SectionResult:
    base = load_scene("copper").with_changes(collisions=True)
    if cfg.quick:
        base = base.with_changes(particles=1000)
    t_end = 0.1 if cfg.quick else base.end_time()
    p = base.params
    variants = [
        ("as the scene is", base),
        ("half the volume fraction", base.with_changes(volume_fraction=base.release.volume_fraction / 2)),
        ("half the turbulent variances", base.with_changes(decay_lateral=2 * p.decay_lateral,
                                                           decay_streamwise=2 * p.decay_streamwise)),
        ("seed 1", base.with_changes(seed=1)),
    ]
    rows, variants_data = [], {}
    for label, scene in variants:
        cfg.log(f"  totals: copper, {label}, {scene.release.count:,} particles to t = {t_end:.3f} s")
        sim, _, advance = timed_run(scene, t_end)
        st = sim.statistics()
        total = int(st.collisions[-1])
        k_early = _at(st, EARLY_S)
        early = int(st.collisions[k_early]) if k_early is not None else None
        spread = []
        for t in SPREAD_AT_S:
            k = _at(st, t)
            spread.append(math.sqrt(float(st.vertical_spread[k, 0])) if k is not None else None)
        variants_data[label] = {"total": total, "first_50_ms": early, "vertical_rms_spread_m": spread,
                                "advance_s": advance}
        base_total = variants_data[variants[0][0]]["total"]
        rows.append([label, f"{total:,}", f"{100 * (total / base_total - 1):+.1f} %" if label != variants[0][0] else "",
                     "–" if early is None else f"{early:,} ({100 * early / max(total, 1):.0f} %)",
                     " / ".join("–" if s is None else f"{s * 1e3:.1f}" for s in spread)])
    md = (f"Copper, {base.release.count:,} particles, collisions on, to t = {t_end:.3f} s"
          + (" (--quick: a short window)" if cfg.quick else " (y/M 171 plus the R11 lag window)") + ".\n\n"
          + table(["variant", "binary collisions", "change", f"in the first {EARLY_S * 1e3:.0f} ms",
                   "vertical rms spread at " + " / ".join(f"{t * 1e3:.0f}" for t in SPREAD_AT_S) + " ms (mm)"], rows))
    data = {"particles": base.release.count, "t_end_s": t_end, "variants": variants_data}
    return SectionResult("totals", "What sets the collision total (copper)", md, data=data)
