"""``puffviz sweep``: ensembles and parameter sweeps on Dask (see :mod:`puffviz.sweep`)."""

from __future__ import annotations

from ..progress import format_duration
from .common import UsageError, out_folder, positive_int


def register(sub) -> None:
    p = sub.add_parser(
        "sweep", help="ensembles and parameter sweeps on Dask (local cluster or --scheduler)",
        description="Run every point of a sweep file (base scene, parameters to vary, number of seeds) on Dask: a "
                    "local cluster, or an existing scheduler with --scheduler. Each finished run is stored in "
                    "DIR/runs/ as it arrives; a rerun computes only the runs not stored. Writes the ensemble means "
                    "and 95%% confidence intervals per point (aggregate.json/.npz, collisions.csv); draw them with "
                    "'puffviz figures --sweep DIR'. Exit status 1 if a run failed.")
    p.add_argument("file", metavar="SWEEP.toml", help="a sweep file, or the name of a shipped one "
                   "(copper-volume-fraction, restitution)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (results of earlier runs are kept)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786 "
                   "(default: start a local cluster)")
    p.add_argument("--workers", type=positive_int, metavar="N", help="local cluster: worker processes (default: "
                   "one per core)")
    p.add_argument("--threads", type=positive_int, metavar="T", help="local cluster: numba threads per worker "
                   "(default: cores / workers)")
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args) -> int:
    from ..sweep import SweepError, load_sweep, run_sweep
    if args.scheduler and (args.workers or args.threads):
        raise UsageError(f"{'--workers' if args.workers else '--threads'}: only for a local cluster (the workers of "
                         f"--scheduler are started with it)")
    try:
        sweep = load_sweep(args.file)
    except SweepError as err:
        raise UsageError(f"SWEEP.toml: {err}") from None
    out = out_folder(args.out)
    try:
        report = run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers, numba_threads=args.threads,
                           dashboard=True)
    except SweepError as err:
        raise UsageError(str(err)) from None
    print(f"{sweep.name}: {report.total} runs ({report.reused} stored before, {report.computed} computed, "
          f"{len(report.failed)} failed) in {format_duration(report.wall_s)}; results in {out}")
    return 1 if report.failed else 0
