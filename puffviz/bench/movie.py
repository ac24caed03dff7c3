"""Bench section ``movie``: what a movie costs besides the simulation, and the share of time simulating.

Real mp4 files of the 12,800-particle copper puff at 1280x720 (without collisions, so that the simulation is a small
part; and with collisions), their frames spread over the whole rise to y/M = 171 as a real movie's are.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..render.movie import DEFAULT_FPS, MovieResult, render_movie
from .framework import SectionResult, table


def measure_speed(out_dir, scene: str = "copper", particles: int = 12800, size=(1280, 720), frames: int = 60,
                  collisions: bool = False, fps: int = DEFAULT_FPS) -> MovieResult:
    """Render a real mp4 of ``frames`` frames and return its :class:`MovieResult` (the timing split).

    The frames span the whole rise (t = 0 to the puff at y/M = 171), as a real movie's do, so the simulation per
    frame is ``300 / frames`` times a 300-frame movie's.
    """
    path = Path(out_dir) / f"speed-{scene}-{size[0]}x{size[1]}.mp4"
    return render_movie(scene, path, collisions=collisions, fps=fps, size=size, frames=frames,
                        particles=particles, progress=False)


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
    md = [f"`puffviz movie` timings: {n:,} copper particles, {size[0]}x{size[1]} H.264 mp4, frames spread over the "
          "whole rise to y/M = 171 (so a 300-frame movie simulates the same span in smaller steps). "
          "Simulating includes building the scene (numba cache warm or cold as found).", "",
          table(["case", "frames", "wall (s)", "simulating (s)", "rendering (s)", "encoding (s)",
                        "frames/s drawn+encoded", "ms/frame render", "ms/frame encode"], rows)]
    per_frame = next(iter(data.values()))
    est = 300 / per_frame["render_fps"]
    md += ["", f"At this rate the drawing and encoding of a 300-frame movie take about {est:.0f} s, plus the "
           "simulation (the aim: 300 frames of the copper scene with collisions in 60 s)."]
    summary = [[f"movie: frames drawn and encoded per second at {size[0]}x{size[1]}"
                 + ("" if n == 12800 else f", {n:,} particles"), f"{per_frame['render_fps']:.1f}"]]
    return SectionResult(key="movie", title="Movie rendering (puffviz movie)", markdown="\n".join(md), data=data,
                         summary=summary)
