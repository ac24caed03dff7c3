"""The ``puffviz`` command line: one module per command, each with ``register(subparsers)`` and its ``cmd_*``.

    puffviz run | figures | movie | export | bench | calibrate | sweep | app

``main(argv)`` returns the exit status: 0 on success, 2 on bad input (a one-line message naming the flag, no
traceback), 1 where a command says so (a sweep with failed runs, a calibration outside its bounds), 130 on Ctrl-C.
The commands call the library (scenes, analysis, render, sweep, bench, app) and turn its errors into usage errors
(:mod:`.common`); nothing in the library imports this package.
"""

from __future__ import annotations

import sys

from . import app, bench, calibrate, export, figures, movie, run, sweep
from .common import Parser, UsageError

COMMANDS = (run, figures, calibrate, bench, movie, export, sweep, app)


def build_parser() -> Parser:
    parser = Parser(prog="puffviz", description="A puff of heavy particles in decaying grid turbulence "
                    "(Avila & Rodríguez-Meza 2004): run scenes, make the paper's figures and movies, serve the app, "
                    "calibrate, benchmark, sweep.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for command in COMMANDS:
        command.register(sub)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["app"] and not {"-h", "--help"} & set(argv):
        # the app's kernels start compiling before the parser is built, which imports the modules of every
        # command's help and defaults (the bench's sections, the calibration: 2 s)
        app.start_compiling()
    parser = build_parser()
    args = None
    try:
        args = parser.parse_args(argv)
        if getattr(args, "func", None) is None:
            parser.print_help(sys.stderr)
            return 2
        return int(args.func(args) or 0)
    except UsageError as err:
        message = str(err)
        if not message.startswith("puffviz"):
            message = f"puffviz {getattr(args, 'command', '') or ''}: error: {message}".replace("  ", " ")
        print(message, file=sys.stderr)
        return 2
    except SystemExit as err:  # --help, or a subcommand that exits itself
        return err.code if isinstance(err.code, int) else (0 if err.code is None else 2)
    except KeyboardInterrupt:
        print("puffviz: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
