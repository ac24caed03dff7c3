"""Bench section ``movie``: what a movie costs besides the simulation, the share of time simulating, and the talk's
movie (``puffviz movie --compare`` at 1920x1088, 300 frames, with collisions) against its 30 s target.

Real mp4 files of the 12,800-particle copper puff, their frames spread over the whole rise to y/M = 171 as a real
movie's are. The talk's movie is made twice in the same run: simulated ahead in a child process while this one
draws (the default), and simulated and drawn in turn in one process (the baseline).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..render.movie import DEFAULT_FPS, MovieResult, render_movie
from .framework import SectionResult, load_average, table

TALK_TARGET_S = 30.0


def measure_speed(out_dir, scene: str = "copper", particles: int = 12800, size=(1280, 720), frames: int = 60,
                  collisions: bool | None = False, fps: int = DEFAULT_FPS, compare: bool = False,
                  ahead: bool = True) -> MovieResult:
    """Render a real mp4 of ``frames`` frames and return its :class:`MovieResult` (the timing split).

    The frames span the whole rise (t = 0 to the puff at y/M = 171), as a real movie's do, so the simulation per
    frame is ``300 / frames`` times a 300-frame movie's.
    """
    path = Path(out_dir) / f"speed-{scene}-{size[0]}x{size[1]}{'-compare' if compare else ''}.mp4"
    return render_movie(scene, path, collisions=None if compare else collisions, compare=compare, fps=fps,
                        size=size, frames=frames, particles=particles, progress=False, ahead=ahead)


def section_movie(cfg):
    """``puffviz bench`` section: frames per second drawing + encoding 1280x720 frames of the 12,800-particle
    copper puff (without collisions, so that the simulation is a small part), and the share of time simulating,
    with and without collisions."""
    quick = cfg.quick
    size = (320, 192) if quick else (1280, 720)
    n = 500 if quick else 12800
    n_frames = 12 if quick else 120
    rows, data = [], {}
    with tempfile.TemporaryDirectory(prefix="puffviz-bench-movie-") as tmp:
        cases = [("copper, no collisions", dict(collisions=False, frames=n_frames)),
                 ("copper, with collisions", dict(collisions=True, frames=6 if quick else 30))]
        for name, kw in cases:
            cfg.log(f"  movie: {name}, {n:,} particles, {kw['frames']} frames at {size[0]}x{size[1]}")
            r = measure_speed(tmp, particles=n, size=size, **kw)
            data[name] = dict(frames=r.frames, particles=r.particles, size=list(r.size), wall_s=r.wall_s,
                              simulate_s=r.simulate_s, render_s=r.render_s, encode_s=r.encode_s,
                              render_fps=r.render_fps, simulate_share=r.simulate_share,
                              file_bytes=r.path.stat().st_size)
            rows.append([name, f"{r.frames}", f"{r.wall_s:.1f}", f"{r.simulate_s:.1f} ({100 * r.simulate_share:.0f} %)",
                         f"{r.render_s:.1f}", f"{r.encode_s:.1f}", f"{r.render_fps:.1f}",
                         f"{r.render_s / r.frames * 1e3:.0f}", f"{r.encode_s / r.frames * 1e3:.0f}"])
        # the talk: puffviz movie --compare at 1920x1088, 300 frames (quick: small), ahead and in turn
        talk_size = (320, 192) if quick else (1920, 1088)
        talk_frames = 12 if quick else 300
        talk = {}
        for ahead in (True, False):
            cfg.log(f"  movie: the talk's movie, compare, {talk_frames} frames at {talk_size[0]}x{talk_size[1]}, "
                    f"{'simulated ahead' if ahead else 'in turn'}")
            r = measure_speed(tmp, particles=n, size=talk_size, frames=talk_frames, compare=True, ahead=ahead)
            talk["ahead" if ahead else "in_turn"] = dict(wall_s=r.wall_s, simulate_s=r.simulate_s,
                                                          render_s=r.render_s, encode_s=r.encode_s,
                                                          frames=r.frames, size=list(r.size))
        data["talk"] = dict(talk, load_average=load_average())
    md = [f"`puffviz movie` timings: {n:,} copper particles, {size[0]}x{size[1]} H.264 mp4, frames spread over the "
          "whole rise to y/M = 171 (so a 300-frame movie simulates the same span in smaller steps). "
          "Simulating includes building the scene (numba cache warm or cold as found).", "",
          table(["case", "frames", "wall (s)", "simulating (s)", "rendering (s)", "encoding (s)",
                        "frames/s drawn+encoded", "ms/frame render", "ms/frame encode"], rows)]
    per_frame = data["copper, no collisions"]
    est = 300 / per_frame["render_fps"]
    md += ["", f"At this rate the drawing and encoding of a 300-frame movie take about {est:.0f} s, plus the "
           "simulation."]
    a, b = data["talk"]["ahead"], data["talk"]["in_turn"]
    met = "met" if a["wall_s"] <= TALK_TARGET_S else "not met"
    md += ["", f"The talk's movie, `puffviz movie --scene copper --compare --size {talk_size[0]}x{talk_size[1]} "
           f"--frames {talk_frames}` ({n:,} particles per puff, with and without collisions): "
           f"**{a['wall_s']:.1f} s** simulated ahead in a child process (simulating {a['simulate_s']:.1f} s there, "
           f"drawing {a['render_s']:.1f} s here), {b['wall_s']:.1f} s simulated and drawn in turn "
           f"(x{b['wall_s'] / a['wall_s']:.2f}); target {TALK_TARGET_S:g} s: {met}. Load average at the end: "
           f"{data['talk']['load_average']}."]
    summary = [[f"movie: frames drawn and encoded per second at {size[0]}x{size[1]}"
                 + ("" if n == 12800 else f", {n:,} particles"), f"{per_frame['render_fps']:.1f}"],
               [f"movie --compare, {talk_frames} frames at {talk_size[0]}x{talk_size[1]}, with collisions (s)",
                f"{a['wall_s']:.1f} (in turn: {b['wall_s']:.1f})"]]
    return SectionResult(key="movie", title="Movie rendering (puffviz movie)", markdown="\n".join(md), data=data,
                         summary=summary)
