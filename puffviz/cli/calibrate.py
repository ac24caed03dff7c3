"""``puffviz calibrate``: fit the flow's decay-law constants to the Snyder & Lumley hollow-glass points."""

from __future__ import annotations

import sys
from pathlib import Path

from .common import out_folder, positive_int


def register(sub) -> None:
    from ..analysis.calibration import DEFAULT_PARTICLES, DEFAULT_SEEDS, QUICK, RECORD_FILE
    p = sub.add_parser(
        "calibrate", help="fit the decay-law constants to the Snyder & Lumley hollow-glass points",
        description="Fit A_lateral, n, xi0 and the time-origin station y_ref/M of the decaying-turbulence law to the "
        f"S&L hollow-glass <X²>(t) points by running the engine (no collisions), print the fit quality and write "
        f"the record ({RECORD_FILE}) to --out. The engine's defaults are the shipped calibration "
        "(puffviz/data/calibration.json and the Params defaults); a new record takes effect when both are replaced "
        "by it. A calibration to one data set, not a validation.")
    p.add_argument("--particles", type=positive_int, default=None,
                   help=f"particles per seed and trial (default {DEFAULT_PARTICLES}; --quick: {QUICK['particles']})")
    p.add_argument("--seeds", type=positive_int, default=None,
                   help=f"seeds per trial, the same for every trial (default {DEFAULT_SEEDS}; "
                   f"--quick: {QUICK['seeds']})")
    p.add_argument("--out", default="out/calibration", metavar="DIR",
                   help=f"folder for {RECORD_FILE} (default: ./out/calibration); checked before the fit starts")
    p.add_argument("--quick", action="store_true", help="a fast, low-accuracy run (few particles, coarse search)")
    p.add_argument("--plot", default=None, metavar="FILE.png", help="also write a PNG of model against data")
    p.add_argument("--threads", type=positive_int, default=1,
                   help="engine threads per run (default 1: the fit runs many small runs one after another)")
    p.set_defaults(func=cmd_calibrate)


def cmd_calibrate(args) -> int:
    """Check the destinations, run the fit, print the table, write the record. Returns the exit status."""
    from ..analysis import calibration as cal
    out = out_folder(args.out)
    if args.plot:
        out_folder(Path(args.plot).parent, "--plot")
    particles = args.particles or (cal.QUICK["particles"] if args.quick else cal.DEFAULT_PARTICLES)
    seeds = args.seeds or (cal.QUICK["seeds"] if args.quick else cal.DEFAULT_SEEDS)
    import numba
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    record = cal.calibrate(particles=particles, seeds=seeds, quick=args.quick)
    print(cal.fit_table(record))
    problems = record["checks"]["plausibility_problems"]
    if problems:
        print("puffviz calibrate: error: the fit violates the plausibility bounds: " + "; ".join(problems),
              file=sys.stderr)
        return 1
    print(f"streamwise ratio 1.0 / 1.5 instead of {cal.STREAMWISE_VARIANCE_RATIO}: <X²> changes by at most "
          + " / ".join(f"{100 * v:.3f} %" for v in record["checks"]["streamwise_ratio_effect_on_x2"].values()))
    if record["checks"]["at_bounds"]:
        print("at (or within 2 % of) a bound: " + ", ".join(record["checks"]["at_bounds"]))
    y = record["fit"]["rms_by_y_ref"]
    print(f"y_ref dependence: RMS misfit over y_ref/M 20..60 ranges {100 * min(y['best_over_coarse_grid']):.1f}"
          f"..{100 * max(y['best_over_coarse_grid']):.1f} % (best over the coarse grid)")
    path = cal.write_record(record, out)
    print(f"wrote {path} (runtime {record['runtime_s']:.0f} s); to make it the engine's defaults, copy it to "
          f"puffviz/data/{cal.RECORD_FILE} and its constants into engine.Params")
    if args.plot:
        print(f"wrote {cal.plot_fit(record, args.plot)}")
    return 0
