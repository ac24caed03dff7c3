"""``puffviz movie``: an mp4 or gif of a scene, rendered off-screen (see :mod:`puffviz.render.movie`)."""

from __future__ import annotations

from .common import any_int, render_usage

FLAGS = {"until_y_over_m": "--until-y-over-m", "color_by": "--color-by", "max_collisions": "--max-collisions"}


def register(sub) -> None:
    from ..render.movie import DEFAULT_FPS, DEFAULT_SECONDS
    p = sub.add_parser(
        "movie", help="render an mp4 or gif of a scene off-screen (no display needed)",
        description="Render a movie of a scene off-screen: the puff in 3-D (cm), coloured by collisions per "
        "particle (or speed, or species), with the stations, a y/M gauge, rulers in cm and the time, height and "
        "collisions so far. Frames are taken at equal steps of simulated time from the release until the puff "
        "reaches --until-y-over-m. mp4 is H.264 (imageio-ffmpeg): its width and height must be multiples of 16. "
        "The file appears only when complete.")
    p.add_argument("--scene", required=True, metavar="NAME", help="a shipped scene's name, or a path to a .toml file")
    p.add_argument("--out", required=True, metavar="FILE", help="output file, FILE.mp4 or FILE.gif")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--collisions", dest="collisions", action="store_true", default=None,
                       help="with hard-sphere collisions (default: as the scene file says)")
    group.add_argument("--no-collisions", dest="collisions", action="store_false", help="without collisions")
    group.add_argument("--compare", nargs="?", const="no-collisions,independent", default=None, metavar="A,B",
                       help="two viewports side by side, same seed: A (left) and B (right), two of no-collisions, "
                            "independent (collisions, independent eddies), coherent (collisions, coherent eddies); "
                            "--compare alone: no-collisions,independent")
    p.add_argument("--fps", type=any_int, default=DEFAULT_FPS, metavar="N",
                   help=f"frames per second of the movie (default {DEFAULT_FPS})")
    p.add_argument("--frames", type=any_int, default=None, metavar="N",
                   help=f"number of frames (default: fps x {DEFAULT_SECONDS:g} s)")
    p.add_argument("--size", default="1280x720", metavar="WxH",
                   help="frame size in pixels (default 1280x720); for mp4 both must be multiples of 16 "
                        "(e.g. 1920x1088, 640x368), for gif even")
    p.add_argument("--until-y-over-m", type=float, default=None, metavar="Y",
                   help="end when the puff's mean height reaches y/M = Y (default: the scene's, 171)")
    p.add_argument("--particles", type=any_int, default=None, metavar="N",
                   help="particles per puff (default: the scene's)")
    p.add_argument("--seed", type=any_int, default=None, metavar="S", help="random seed (default: the scene's)")
    p.add_argument("--color-by", default="collisions", choices=("collisions", "speed", "species"),
                   help="colour of the particles (default collisions)")
    p.add_argument("--max-collisions", type=any_int, default=10, metavar="N",
                   help="top of the collision colour scale; more collisions take its colour (default 10)")
    p.set_defaults(func=cmd_movie)


def cmd_movie(args) -> int:
    from ..render.frames import RenderError
    from ..render.movie import render_movie
    compare = args.compare if args.compare is not None else False
    try:
        result = render_movie(args.scene, args.out, collisions=None if compare else args.collisions,
                              compare=compare, fps=args.fps, size=args.size, frames=args.frames,
                              until_y_over_m=args.until_y_over_m, particles=args.particles, seed=args.seed,
                              color_by=args.color_by, view_options=dict(max_collisions=args.max_collisions))
    except RenderError as err:
        raise render_usage(err, FLAGS) from None
    print(result.summary())
    return 0
