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


# ---------------------------------------------------------------------- the paper's totals, put to the test
PAPER = {"copper": 42307, "corn-pollen": 49769}      # binary collisions, the paper's Figs. 4 and 3
PAPER_RATIO = PAPER["corn-pollen"] / PAPER["copper"]
MATCH_TOTAL = 0.15       # a setting reproduces the paper if both totals are within 15 % ...
MATCH_RATIO = 0.1        # ... and the corn/copper ratio within 0.1 of the paper's 1.18


def paper_variants(quick: bool) -> list:
    """(hypothesis, label, scene changes) of the runs; scene changes are Scene.with_changes keywords, or a
    ("release", {field: value}) pair for the release geometry."""
    out = [("as the scenes are", "exact engine, default scenes", {})]
    if quick:
        return out + [("(b) release", "gap 2 d", {"release": {"gap": 2.0}}),
                      ("(c) first eddies", "synchronised start", {"eddy_start": "synchronised"}),
                      ("(a) stepped", "step 1 ms, k1", {"collision_detection": "stepped", "collision_step": 1e-3,
                                                        "collision_neighbours": "k1"})]
    # the stepped runs last: with k nearest they cost ten times the exact engine (the rest of the table comes from
    # the collision-accuracy section)
    return out + [
        ("(b) release", "gap 2 d", {"release": {"gap": 2.0}}),
        ("(b) release", "gap 2.885 d: the lattice's own solids fraction is alpha, it fills the period",
         {"release": {"gap": 2.885}}),
        ("(b) release", "flat lattice 40 x 8 x 40 (H / 4)", {"release": {"shape": (40, 8, 40)}}),
        ("(b) release", "flatter lattice 64 x 4 x 50 (H / 8)", {"release": {"shape": (64, 4, 50)}}),
        ("(b) release", "flatter lattice 80 x 2 x 80 (H / 16)", {"release": {"shape": (80, 2, 80)}}),
        ("(b) release", "tall lattice 10 x 128 x 10 (H x 4)", {"release": {"shape": (10, 128, 10)}}),
        ("(c) first eddies", "synchronised start (the paper's)", {"eddy_start": "synchronised"}),
        ("(d) the paper's other choices", "drag refreshed at eddy changes and collisions only",
         {"drag_refresh": "eddies-and-collisions"}),
        ("(d) the paper's other choices", "both of the paper's choices (synchronised, drag at events only)",
         {"eddy_start": "synchronised", "drag_refresh": "eddies-and-collisions"}),
        ("(d) the paper's other choices", "smooth spheres (beta = -1)", {"tangential_restitution": -1.0}),
        ("(d) the paper's other choices", "half the volume fraction", {"volume_fraction": 0.00445}),
        ("(a) stepped", "step 3 ms, k1 (each particle's nearest only)",
         {"collision_detection": "stepped", "collision_step": 3e-3, "collision_neighbours": "k1"}),
    ]


def _apply(scene, changes):
    import dataclasses
    changes = dict(changes)
    release = changes.pop("release", None)
    if release:
        scene = dataclasses.replace(scene, release=dataclasses.replace(scene.release, **release))
    return scene.with_changes(**changes) if changes else scene


def _passage(st, y_over_m, grid_mesh):
    h = st.mean_height[:, 0] / grid_mesh
    k = int(np.argmax(h >= y_over_m)) if np.any(h >= y_over_m) else None
    return None if k is None else float(st.time[k])


def count_collisions(sim, grid_mesh) -> dict:
    """The ways of counting one run's collisions: binary collisions (all, in the first 50 ms, until the puff's
    mean height passes y/M 171), distinct pairs, particles that collided at least once, collisions per particle."""
    st = sim.statistics()
    log = sim.collision_log()
    total = int(st.collisions[-1])
    k = _at(st, EARLY_S)
    t171 = _passage(st, 171.0, grid_mesh)
    n = sim.n_particles
    pairs = np.unique(log["i"].astype(np.int64) * n + log["j"]).size if len(log) else 0
    counts = np.array(sim.snapshot().collision_count)
    return {"total": total, "first_50_ms": int(st.collisions[k]) if k is not None else None,
            "until_y_over_m_171": int(np.count_nonzero(log["time"] < t171)) if t171 is not None else None,
            "distinct_pairs": int(pairs), "particles_collided": int(np.count_nonzero(counts)),
            "per_particle_sum": int(counts.sum()), "passage_171_s": t171}


def section_paper_totals(cfg) -> SectionResult:
    """Bench section ``paper-totals``: each hypothesis for the paper's collision totals, on copper and corn pollen."""
    import time
    data = {"paper": PAPER, "variants": []}
    for hyp, label, changes in paper_variants(cfg.quick):
        entry = {"hypothesis": hyp, "label": label, "changes": {k: v for k, v in changes.items()}, "scenes": {}}
        for name in ("copper", "corn-pollen"):
            scene = load_scene(name).with_changes(collisions=True, record_collisions=True)
            if cfg.quick:
                scene = scene.with_changes(particles=1000)
            scene = _apply(scene, changes)
            t_end = 0.1 if cfg.quick else scene.end_time()
            cfg.log(f"  paper-totals: {name}, {label}, to t = {t_end:.3f} s")
            t0 = time.perf_counter()
            sim = scene.build()
            sim.advance(t_end)
            c = count_collisions(sim, scene.params.grid_mesh)
            c["wall_s"] = time.perf_counter() - t0
            c["missed_overlaps"] = sim.counters.get("missed_overlaps")
            entry["scenes"][name] = c
            cfg.log(f"  paper-totals: {name}, {label}: {c['total']:,} collisions ({c['first_50_ms']:,} in the first "
                    f"50 ms), {c['wall_s']:.1f} s")
        cu, co = entry["scenes"]["copper"], entry["scenes"]["corn-pollen"]
        entry["ratio"] = co["total"] / max(cu["total"], 1)
        entry["reproduces"] = bool(abs(cu["total"] / PAPER["copper"] - 1) <= MATCH_TOTAL
                                   and abs(co["total"] / PAPER["corn-pollen"] - 1) <= MATCH_TOTAL
                                   and abs(entry["ratio"] - PAPER_RATIO) <= MATCH_RATIO)
        data["variants"].append(entry)
    return SectionResult("paper-totals", "The paper's collision totals put to the test",
                         paper_totals_markdown(data, cfg.quick), data=data)


def paper_totals_markdown(data, quick) -> str:
    rows = []
    for entry in data["variants"]:
        hyp, label = entry["hypothesis"], entry["label"]
        cu, co = entry["scenes"]["copper"], entry["scenes"]["corn-pollen"]
        rows.append([hyp, label, f"{cu['total']:,}", f"{co['total']:,}", f"{entry['ratio']:.2f}",
                     f"{cu['first_50_ms']:,} / {co['first_50_ms']:,}",
                     "–" if cu["until_y_over_m_171"] is None else
                     f"{cu['until_y_over_m_171']:,} / {co['until_y_over_m_171'] or 0:,}",
                     f"{cu['distinct_pairs']:,} / {co['distinct_pairs']:,}",
                     f"{cu['particles_collided']:,} / {co['particles_collided']:,}",
                     "yes" if entry["reproduces"] else "no"])
    size = ("1,000 particles to 0.1 s (--quick)" if quick
            else "12,800 particles to the scenes' end (y/M 171 plus the R11 lag window)")
    return (f"Copper and corn pollen, {size}, seed 0; the paper: copper {PAPER['copper']:,}, corn pollen "
          f"{PAPER['corn-pollen']:,}, ratio {PAPER_RATIO:.2f}. *reproduces*: both totals within "
          f"{MATCH_TOTAL:.0%} and the ratio within {MATCH_RATIO}. The other columns count the same runs other ways "
          "(copper / corn pollen): the first 50 ms; until the puff's mean height passes y/M 171 (the paper tracks the "
          "particles to there); distinct pairs; particles that collided at least once.\n\n"
          + table(["hypothesis", "setting", "copper", "corn pollen", "ratio", "first 50 ms", "until y/M 171",
                   "distinct pairs", "particles collided", "reproduces"], rows))
