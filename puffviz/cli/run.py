"""``puffviz run``: one scene to the end of its R11 lag window; a summary, its statistics and two figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..progress import format_duration
from .common import configure, load_scene_arg, out_folder, positive_int, seed_int


def register(sub) -> None:
    p = sub.add_parser("run", help="run one scene, print a summary, write statistics and figures",
                       description="Run a scene to the end of its R11 lag window; write statistics.npz, "
                       "dispersion.csv, r11.csv, summary.json, dispersion.png and r11.png to --out.")
    p.add_argument("--scene", required=True, metavar="NAME", help="a shipped scene's name, or a path to a .toml file")
    p.add_argument("--particles", type=positive_int, metavar="N", help="number of particles (default: the scene's)")
    p.add_argument("--seed", type=seed_int, metavar="S", help="random seed (default: the scene's)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: ./out/run-NAME)")
    p.add_argument("--collisions", action=argparse.BooleanOptionalAction, default=None,
                   help="hard-sphere collisions on or off (default: as the scene file says)")
    p.set_defaults(func=cmd_run)


def summary_lines(results) -> list:
    """The run's summary as printed: particles, wall time, samples, stations, final <X²> and <u_p²>, collisions."""
    st = results.statistics
    s = results.summary
    coll = "on" if s["collisions_enabled"] else "off"
    lines = [f"{s['scene']}: {s['particles']:,} particles, seed {s['seed']}, collisions {coll}",
             f"  wall time {format_duration(s['wall_time_s'])}, {s['samples']:,} samples every "
             f"{s['sample_interval_s'] * 1e3:g} ms to t = {s['end_time_s'] * 1e3:.0f} ms"]
    passed = " / ".join("-" if t is None else f"{t * 1e3:.0f}" for t in s["station_time_s"])
    stations = " / ".join(f"{y:g}" for y in s["stations_y_over_m"])
    lines.append(f"  stations y/M {stations} passed at t = {passed} ms")
    for k, name in enumerate(results.species_names):
        x2 = st.lateral_dispersion[-1, k] * 1e4
        u2 = st.lateral_velocity_variance[-1, k] * 1e4
        lines.append(f"  {name}: final <X²> = {x2:.4g} cm², <u_p²> = {u2:.4g} cm²/s²")
    lines.append(f"  binary collisions: {s['collisions_total']:,}" + ("" if s["collisions_enabled"] else " (off)"))
    return lines


def cmd_run(args) -> int:
    from ..analysis.figures import fig_dispersion, fig_r11, save_figure
    from ..analysis.reference import REFERENCE_SPECIES, sl_points
    from ..analysis.results import RESULT_FILES, save_results
    from ..analysis.run import run_scene
    scene = configure(load_scene_arg(args.scene), args.particles, args.seed, args.collisions)
    out = out_folder(args.out if args.out is not None else Path("out") / f"run-{scene.name}")
    results = run_scene(scene)
    save_results(results, out)
    points = sl_points() if REFERENCE_SPECIES in [n.lower() for n in results.species_names] else None
    figs = [save_figure(fig_dispersion({scene.name: results}, sl_points=points, title=scene.title),
                        out / "dispersion.png"),
            save_figure(fig_r11(results), out / "r11.png")]
    print("\n".join(summary_lines(results)))
    print(f"  wrote {out}/: {' '.join(RESULT_FILES + tuple(f.name for f in figs))}")
    return 0
