"""Bench section ``scaling``: wall time per simulated second from 10^3 to 10^6 particles, collisions on.

The copper release scaled to N particles (same lattice proportions and volume fraction), advanced over its first
milliseconds, the densest part of the run; and (not in --quick) one full copper run of 10^6 particles with
collisions, from the release to the scene's end, timed once.
"""

from __future__ import annotations

from ..scenes import load_scene
from .framework import SectionResult, table, timed_run


def section_scaling(cfg) -> SectionResult:
    """Wall time per simulated second from 10^3 to 10^6 particles (copper release, collisions on)."""
    sizes = [1000, 10000] if cfg.quick else [1000, 10000, 100000, 1000000]
    rows, data = [], {}
    for n in sizes:
        window = 0.004 if n >= 100000 else 0.02
        scene = load_scene("copper").with_changes(particles=n, collisions=True)
        timed_run(scene.with_changes(particles=min(n, 1000)), 0.001)  # compiled already after the first size
        sim, build, adv = timed_run(scene, window)
        c = sim.counters
        per_s = adv / window
        rows.append([f"{n:,}", f"{window * 1e3:.0f}", f"{build:.2f}", f"{adv:.2f}", f"{per_s:,.1f}",
                     f"{per_s / n * 1e6:.2f}", f"{c['collisions']:,}"])
        data[str(n)] = {"window_s": window, "build_s": build, "advance_s": adv, "per_simulated_s": per_s,
                        "counters": c}
        cfg.log(f"  scaling: {n:,} particles: {adv:.2f} s for {window * 1e3:.0f} ms simulated")
    full = None
    if not cfg.quick:
        n = 1_000_000
        scene = load_scene("copper").with_changes(particles=n, collisions=True)
        cfg.log(f"  scaling: one full copper run of {n:,} particles with collisions to t = {scene.end_time():.3f} s")
        sim, build, adv = timed_run(scene)
        c = sim.counters
        full = {"particles": n, "end_time_s": scene.end_time(), "build_s": build, "advance_s": adv, "counters": c}
        data["full_1e6"] = full
        cfg.log(f"  scaling: full run {adv:.0f} s, {c['collisions']:,} collisions")
    md = ("The copper release scaled to N particles (same lattice proportions and volume fraction), collisions on, "
          "advanced over the first milliseconds (the densest part of the run). Time per simulated second = advance "
          "time / window.\n\n" + table(["N", "window (ms)", "build (s)", "advance (s)", "s per simulated s",
                                         "µs per particle per simulated s", "collisions"], rows))
    if full is not None:
        c = full["counters"]
        md += (f"\n\nOne full copper run, {full['particles']:,} particles with collisions, t = 0 → "
               f"{full['end_time_s']:.3f} s, timed once: build {full['build_s']:.1f} s, advance "
               f"{full['advance_s']:.0f} s ({full['advance_s'] / 60:.1f} min); {c['collisions']:,} collisions, "
               f"{c['own_events']:,} own events, {c['blocks']:,} blocks.")
    sized = {k: v for k, v in data.items() if k.isdigit()}
    summary = [["with collisions, wall s per simulated s at " + " / ".join(f"{int(k):.0e}" for k in sized)
                + " particles", " / ".join(f"{v['per_simulated_s']:.3g}" for v in sized.values())]]
    if full is not None:
        summary.append(["copper, 10⁶ particles with collisions, the full run (s)",
                        f"{full['advance_s']:.0f} ({full['counters']['collisions']:,} collisions)"])
    return SectionResult("scaling", "Scaling with the number of particles (collisions on)", md, data=data,
                         summary=summary)
