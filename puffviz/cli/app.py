"""``puffviz app``: serve the browser app at http://HOST:PORT/puff, the page that ``panel serve apps/puff.py``
serves."""

from __future__ import annotations

from .common import port_int


def register(sub) -> None:
    p = sub.add_parser("app", help="serve the browser app (http://localhost:5006/puff)",
                       description="Serve the live app: the puff in 3-D with linked plots of <X²>, <u_p²> and R11, "
                       "controls for the scene, collisions, compare mode, restitution and the camera. URL "
                       "parameters set the first run, e.g. /puff?scene=classroom-puff&compare=true&play=true. "
                       "Stop with Ctrl-C.")
    p.add_argument("--port", type=port_int, default=5006, metavar="N", help="port (default 5006; 0: any free port)")
    p.add_argument("--address", default=None, metavar="HOST",
                   help="address to listen on (default: every address of this machine)")
    p.add_argument("--show", action="store_true", help="open the page in the default browser")
    p.set_defaults(func=cmd_app)


def start_compiling() -> None:
    """Start compiling the engine's kernels in the background (puffviz.app.warmup, which imports the standard
    library only), so that the app's own imports (Panel, Bokeh, VTK: 3-5 s) and the command line's happen
    meanwhile. The children end with this process, also where the command stops on bad arguments. A second call
    starts nothing."""
    from ..app import warmup
    warmup.start()


def cmd_app(args) -> int:
    start_compiling()       # (main has, unless called otherwise)
    from ..app import serve
    origins = [f"localhost:{args.port}", f"127.0.0.1:{args.port}"]
    if args.address:
        origins.append(f"{args.address}:{args.port}")
    print(f"puffviz app: serving http://{args.address or 'localhost'}:{args.port}/puff (Ctrl-C stops it)",
          flush=True)
    serve(port=args.port, address=args.address, show=args.show, allow_origin=origins)
    return 0
