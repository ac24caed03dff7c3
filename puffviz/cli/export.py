"""``puffviz export``: the particles as VTK PolyData frames and a .pvd series (see :mod:`puffviz.render.export`)."""

from __future__ import annotations

import argparse

from ..progress import format_duration
from .common import any_int, render_usage
from .movie import FLAGS


def register(sub) -> None:
    from ..render.export import DEFAULT_FRAMES
    p = sub.add_parser(
        "export", help="write the particles as VTK PolyData frames + a .pvd time series (ParaView, OVITO)",
        description="Run a scene and write the particles at equal steps of simulated time as NAME_0000.vtp ... "
        "(positions, velocity, angular velocity, diameter, species, collision count; SI units) and NAME.pvd, "
        "which ParaView opens as one animation.")
    p.add_argument("--scene", required=True, metavar="NAME", help="a shipped scene's name, or a path to a .toml file")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if needed)")
    p.add_argument("--frames", type=any_int, default=DEFAULT_FRAMES, metavar="N",
                   help=f"number of frames (default {DEFAULT_FRAMES})")
    p.add_argument("--particles", type=any_int, default=None, metavar="N", help="particles (default: the scene's)")
    p.add_argument("--seed", type=any_int, default=None, metavar="S", help="random seed (default: the scene's)")
    p.add_argument("--until-y-over-m", type=float, default=None, metavar="Y",
                   help="last frame when the puff's mean height reaches y/M = Y (default: the scene's, 171)")
    p.add_argument("--collisions", action=argparse.BooleanOptionalAction, default=None,
                   help="hard-sphere collisions on or off (default: as the scene file says)")
    p.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    from ..render.export import export_frames
    from ..render.frames import RenderError
    try:
        r = export_frames(args.scene, args.out, frames=args.frames, collisions=args.collisions,
                          until_y_over_m=args.until_y_over_m, particles=args.particles, seed=args.seed)
    except RenderError as err:
        raise render_usage(err, FLAGS) from None
    print(f"wrote {len(r.files)} frames ({r.particles:,} particles, t = 0 to {r.times[-1] * 1e3:.0f} ms) to "
          f"{r.folder}/ in {format_duration(r.wall_s)}; open {r.pvd} in ParaView")
    return 0
