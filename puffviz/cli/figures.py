"""``puffviz figures``: the paper's Figs. 1-4 and its collision totals, or the figures of a stored sweep."""

from __future__ import annotations

from pathlib import Path

from ..progress import format_duration
from .common import UsageError, configure, load_scene_arg, out_folder, positive_int, seed_int
from .run import summary_lines


def register(sub) -> None:
    p = sub.add_parser("figures", help="reproduce the paper's Figs. 1-4 and its collision totals",
                       description="Run hollow glass, corn pollen, glass and copper without and with collisions (same "
                       "seed) and draw Fig. 1 ((a) <X²> with the Snyder & Lumley points, (b) <u_p²>, without "
                       "collisions), Fig. 2 (the same with collisions as symbols), Fig. 3 (corn pollen R11 at y/M = "
                       "41, 73, 171 with and without collisions), Fig. 4 (the same for copper, with the closed-form "
                       "R11 without collisions); write collisions.txt/.json (totals beside the paper's 49,769 and "
                       "42,307), summary.md (the tables of the results) and every run's statistics under DIR/runs/.")
    p.add_argument("--out", metavar="DIR", help="output folder (with --sweep: default DIR/figures)")
    p.add_argument("--particles", type=positive_int, metavar="N",
                   help="particles per scene (default: the scenes' 12,800)")
    p.add_argument("--seed", type=seed_int, metavar="S", help="random seed (default: the scenes')")
    p.add_argument("--no-collisions-only", action="store_true",
                   help="only the runs without collisions: Fig. 1 and R11 of corn pollen and copper (fast)")
    p.add_argument("--sweep", metavar="DIR", help="instead: draw the results of 'puffviz sweep --out DIR' (means "
                   "with 95%% confidence bands of <X²>, <u_p²>, R11; collision totals against the volume fraction)")
    p.set_defaults(func=cmd_figures)


def cmd_figures(args) -> int:
    from ..analysis.paper import SCENES, reproduce
    if args.sweep is not None:
        return cmd_figures_sweep(args)
    if args.out is None:
        raise UsageError("--out: required (the output folder), unless --sweep DIR draws a sweep's figures")
    configure(load_scene_arg(SCENES[0]), args.particles, args.seed)    # the overrides, checked before any run
    out = out_folder(args.out)
    made = reproduce(out, particles=args.particles, seed=args.seed, with_collisions=not args.no_collisions_only)
    if made.report is not None:
        print((out / "collisions.txt").read_text(), end="")
    for r in made.without.values():
        print(summary_lines(r)[0] + f", wall time {format_duration(r.summary['wall_time_s'])}")
    for r in made.with_collisions.values():
        print(summary_lines(r)[0] + f", {r.summary['collisions_total']:,} binary collisions, wall time "
              f"{format_duration(r.summary['wall_time_s'])}")
    print(f"caption: {made.caption}")
    print(f"wrote {' '.join(str(p) for p in made.paths)} and the statistics under {out / 'runs'}/")
    return 0


def cmd_figures_sweep(args) -> int:
    """``puffviz figures --sweep DIR``: aggregate the stored runs of a sweep and draw them."""
    from ..sweep import MANIFEST_FILE, aggregate, save_aggregate
    from ..sweep.figures import write_sweep_figures
    folder = Path(args.sweep)
    if not (folder / MANIFEST_FILE).is_file():
        raise UsageError(f"--sweep: {str(folder)!r} holds no {MANIFEST_FILE} (not a 'puffviz sweep --out' folder)")
    if args.particles is not None or args.seed is not None or args.no_collisions_only:
        raise UsageError("--sweep: draws stored runs; --particles, --seed and --no-collisions-only do not apply")
    out = out_folder(args.out if args.out is not None else folder / "figures")
    agg = aggregate(folder)
    save_aggregate(agg, folder)
    paths = write_sweep_figures(agg, out)
    missing = sum(p.n_expected - p.n_runs for p in agg.points)
    print(f"{agg.name}: {len(agg.points)} point(s), {sum(p.n_runs for p in agg.points)} run(s)"
          + (f", {missing} missing (not computed or failed)" if missing else ""))
    print(f"wrote {' '.join(str(p) for p in paths)}")
    return 0
