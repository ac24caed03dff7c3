"""``puffviz bench``: the speed and work-precision report (see :mod:`puffviz.bench`)."""

from __future__ import annotations

from .common import UsageError, out_folder


def register(sub) -> None:
    from ..bench import SECTIONS
    p = sub.add_parser(
        "bench", help="speed and work-precision report (markdown + PNG)",
        description="Write report.md (every measurement in full), summary.md (the headline numbers), results.json "
                    "and PNG plots to --out: " + "; ".join(f"{k}: {v[0]}" for k, v in SECTIONS.items()) + ".")
    p.add_argument("--out", default="bench-report", metavar="DIR", help="output folder (default: ./bench-report)")
    p.add_argument("--quick", action="store_true", help="small sizes and few repeats (minutes; for tests)")
    p.add_argument("--sections", help=f"comma-separated sections to run (default: all of {','.join(SECTIONS)})")
    p.add_argument("--peer-edmd", metavar="DIR", help="the Cell folder of a checkout of EDMD "
                   "(github.com/FSmallenburg/EDMD): section gas compiles and runs it beside the engine")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args) -> int:
    from ..bench import SECTIONS, run_bench
    sections = None
    if args.sections is not None:
        sections = [s.strip() for s in args.sections.split(",") if s.strip()]
        unknown = [s for s in sections if s not in SECTIONS]
        if unknown or not sections:
            raise UsageError(f"--sections: unknown section(s) {unknown or [args.sections]}; known: "
                             f"{','.join(SECTIONS)}")
    if args.peer_edmd is not None:
        from ..bench.gas import check_peer_folder
        from ..bench import BenchError
        try:
            check_peer_folder(args.peer_edmd)
        except BenchError as err:
            raise UsageError(str(err)) from None
    run_bench(out_folder(args.out), quick=bool(args.quick), sections=sections, peer_edmd=args.peer_edmd)
    return 0
