"""Off-screen movies of a scene for talks: ``puffviz movie`` and :func:`render_movie` (the same thing from Python).

    puffviz movie --scene copper --out copper.mp4 --compare --size 1280x720 --fps 30

The scene is run from its release and a frame is taken at equal steps of simulated time, from t = 0 until the puff's
mean height reaches y/M = ``until_y_over_m`` (default: the scene's, 171), or over the scene's duration for scenes
that have one (the hard-sphere gas). Each frame is drawn by the same :class:`puffviz.view.PuffView` as the app uses.
``compare`` runs the scene twice with the same seed, without and with collisions, side by side.

Output: H.264 mp4 (yuv420p, through imageio-ffmpeg, which bundles its own ffmpeg; width and height must be multiples
of 16, so that no encoder resizes the frames) or an animated gif (Pillow, one adaptive palette per frame). The file
is written under a temporary name in the same folder and renamed when complete: an error or Ctrl-C leaves no
half-written movie behind (and an existing file of the same name untouched).

No display is needed: VTK renders off-screen through EGL (a GPU where the driver offers one, else Mesa's llvmpipe on
the CPU).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .progress import Progress, format_duration

FORMATS = (".mp4", ".gif")
DEFAULT_FPS = 30
DEFAULT_SECONDS = 10.0          # default movie length: frames = fps x this
MP4_BLOCK = 16                  # H.264 macroblock: frame sizes are kept to multiples of it
MAX_FRAMES = 100_000


class MovieError(ValueError):
    """A bad argument of :func:`render_movie`; ``param`` names it (the command line turns it into its flag)."""

    def __init__(self, param: str, reason: str):
        super().__init__(f"{param}: {reason}")
        self.param = param
        self.reason = reason


@dataclasses.dataclass
class MovieResult:
    """What :func:`render_movie` made and where its time went (seconds of wall time)."""
    path: Path
    frames: int
    size: tuple
    fps: int
    end_time: float          # simulated seconds covered (frame k at k * end_time / (frames - 1))
    particles: int
    wall_s: float            # everything, scene building (and numba compilation, if the cache is cold) included
    simulate_s: float        # building the simulations, advancing them and taking snapshots
    render_s: float          # updating the scene and rendering + reading back the frames
    encode_s: float          # encoding and writing the frames

    @property
    def render_fps(self) -> float:
        """Frames per second of drawing and encoding alone (what a movie costs besides the simulation)."""
        return self.frames / max(1e-12, self.render_s + self.encode_s)

    @property
    def simulate_share(self) -> float:
        """Share of the wall time spent simulating."""
        return self.simulate_s / max(1e-12, self.wall_s)

    def summary(self) -> str:
        return (f"{self.path}: {self.frames} frames {self.size[0]}x{self.size[1]} at {self.fps} fps "
                f"({self.frames / self.fps:.1f} s of movie for {self.end_time * 1e3:.0f} ms simulated, "
                f"{self.particles:,} particles per puff) in {format_duration(self.wall_s)}: simulating "
                f"{format_duration(self.simulate_s)} ({100 * self.simulate_share:.0f} %), rendering "
                f"{format_duration(self.render_s)}, encoding {format_duration(self.encode_s)}; "
                f"{self.render_fps:.1f} frames/s drawn and encoded")


# ---------------------------------------------------------------------- checks (shared with the command line)
def check_out(out, what: str = "movie") -> Path:
    """The output path: ends in .mp4 or .gif, in an existing folder where files can be written. Writes nothing."""
    path = Path(out)
    if path.suffix.lower() not in FORMATS:
        raise MovieError("out", f"{str(path)!r} must end in .mp4 or .gif")
    if path.is_dir():
        raise MovieError("out", f"{str(path)!r} is a folder; give a file name ending in {path.suffix or '.mp4'}")
    folder = path.parent
    if not folder.is_dir():
        reason = "is not a folder" if folder.exists() else "does not exist"
        raise MovieError("out", f"cannot write {str(path)!r}: the folder {str(folder)!r} {reason}")
    try:
        fd, probe = tempfile.mkstemp(prefix=".puffviz-write-test-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise MovieError("out", f"cannot write to the folder {str(folder)!r}: {err.strerror or err}") from None
    return path


def check_size(size, suffix: str) -> tuple:
    """(width, height) for this format: positive, even, and multiples of 16 for mp4."""
    from .view import check_size as _check, parse_size
    try:
        if isinstance(size, str):
            size = parse_size(size)
        return _check(size, multiple=MP4_BLOCK if suffix == ".mp4" else 2)
    except ValueError as err:
        extra = ""
        if suffix == ".mp4" and "multiples" in str(err):
            extra = " (H.264 works in 16 x 16 blocks; e.g. 1280x720, 1920x1088, 640x368)"
        raise MovieError("size", f"{err}{extra}") from None


def _check_int(param: str, value, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise MovieError(param, f"must be an integer from {lo} to {hi}, got {value!r}")
    if not lo <= int(value) <= hi:
        raise MovieError(param, f"must be from {lo} to {hi}, got {value!r}")
    return int(value)


def check_color_by(color_by: str) -> str:
    from .view import COLOR_BY
    if color_by not in COLOR_BY:
        raise MovieError("color_by", f"must be one of {', '.join(COLOR_BY)}, got {color_by!r}")
    return color_by


def prepare_scene(scene, particles=None, seed=None, until_y_over_m=None):
    """Load (by name or path) and configure a scene; return (scene, end time in s). MovieError names the argument."""
    from .scenes import Scene, SceneError, load_scene
    if not isinstance(scene, Scene):
        try:
            scene = load_scene(scene)
        except SceneError as err:
            raise MovieError("scene", str(err)) from None
    for param, value in (("particles", particles), ("seed", seed)):
        if value is not None:
            try:
                scene = scene.with_changes(**{param: value})
            except SceneError as err:
                raise MovieError(param, str(err)) from None
    if scene.duration is not None or scene.release.kind != "lattice":
        if until_y_over_m is not None:
            raise MovieError("until_y_over_m", f"scene {scene.name!r} is not a rising puff (it runs for a fixed "
                             f"duration of {scene.duration} s); leave this out")
        return scene, float(scene.duration if scene.duration is not None else scene.end_time())
    y_end = scene.until_y_over_m if until_y_over_m is None else until_y_over_m
    try:
        y_end = float(y_end)
    except (TypeError, ValueError):
        raise MovieError("until_y_over_m", f"must be a number, got {y_end!r}") from None
    y0 = scene.release.height_over_m
    if not (math.isfinite(y_end) and y0 < y_end <= 2000.0):
        raise MovieError("until_y_over_m", f"must be above the release height y/M = {y0:g} and at most 2000, "
                         f"got {until_y_over_m!r}")
    # the time at which the puff's mean height reaches y_end, at the mean rise speed (Scene.end_time's estimate,
    # without the R11 lag window that a run adds after the last station)
    end = dataclasses.replace(scene, until_y_over_m=y_end).end_time() - scene.params.lag_window
    return scene, float(end)


# ---------------------------------------------------------------------- writers
class _Mp4Writer:
    def __init__(self, path: Path, fps: int):
        import imageio.v2 as iio
        self._w = iio.get_writer(str(path), format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=8,
                                 pixelformat="yuv420p", macro_block_size=MP4_BLOCK, ffmpeg_log_level="error",
                                 output_params=["-preset", "veryfast", "-movflags", "+faststart"])

    def append(self, rgb: np.ndarray) -> None:
        self._w.append_data(rgb)

    def close(self) -> None:
        self._w.close()


class _GifWriter:
    """Frames kept as 8-bit palette images (1 byte a pixel) and written at close, looping forever."""

    def __init__(self, path: Path, fps: int, colors: int = 64):
        self.path, self.fps, self.colors = path, fps, colors
        self.frames = []

    def append(self, rgb: np.ndarray) -> None:
        from PIL import Image
        # octree keeps the small, saturated patches (colour bar, station colours) that median cut merges away
        self.frames.append(Image.fromarray(rgb).quantize(colors=self.colors, method=Image.Quantize.FASTOCTREE,
                                                         dither=Image.Dither.NONE))

    def close(self) -> None:
        if not self.frames:
            return
        first, rest = self.frames[0], self.frames[1:]
        first.save(self.path, format="GIF", save_all=True, append_images=rest, loop=0,
                   duration=max(20, int(round(1000.0 / self.fps))), optimize=False, disposal=1)
        self.frames = []


def _open_writer(path: Path, fps: int):
    return _Mp4Writer(path, fps) if path.suffix.lower() == ".mp4" else _GifWriter(path, fps)


# ---------------------------------------------------------------------- the movie
def render_movie(scene, out, *, collisions: bool | None = None, compare: bool = False, fps: int = DEFAULT_FPS,
                 size=(1280, 720), frames: int | None = None, until_y_over_m: float | None = None,
                 particles: int | None = None, seed: int | None = None, color_by: str = "collisions",
                 progress: bool = True, stream=None, view_options: dict | None = None) -> MovieResult:
    """Render a movie of ``scene`` (a name, a path to a .toml, or a :class:`puffviz.scenes.Scene`) to ``out``.

    ``out`` ends in .mp4 (H.264; ``size`` (width, height) in multiples of 16) or .gif. ``collisions`` None follows
    the scene file; ``compare=True`` shows the scene without and with collisions side by side (same seed).
    ``frames`` (default ``fps`` x 10 s) are taken at equal steps of simulated time from t = 0 to the time the puff's
    mean height reaches ``until_y_over_m`` (default: the scene's), or over the scene's fixed duration.
    ``color_by``: "collisions", "speed" or "species". ``view_options`` go to :class:`puffviz.view.PuffView`
    (e.g. ``azimuth``, ``elevation``, ``max_collisions``, ``point_size``). A progress bar with the time left goes
    to ``stream`` (default stderr) unless ``progress=False``.

    Bad arguments raise :class:`MovieError` (a ValueError naming the argument) before anything is written.
    Returns a :class:`MovieResult` with the timing split (simulating, rendering, encoding).
    """
    # --- every check first: nothing is written, nothing is built, until all arguments are good
    out = check_out(out)
    suffix = out.suffix.lower()
    size = check_size(size, suffix)
    fps = _check_int("fps", fps, 1, 120)
    frames = int(round(fps * DEFAULT_SECONDS)) if frames is None else _check_int("frames", frames, 2, MAX_FRAMES)
    color_by = check_color_by(color_by)
    if compare and collisions is not None:
        raise MovieError("compare", "shows both without and with collisions; leave out collisions")
    scene, end = prepare_scene(scene, particles, seed, until_y_over_m)
    from .puffs import Puffs
    from .view import PuffView

    start = time.perf_counter()
    t_sim = t_render = t_encode = 0.0
    times = np.linspace(0.0, end, frames)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=f".partial{suffix}", dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    writer = None
    view = None
    try:
        t0 = time.perf_counter()
        puffs = Puffs(scene, collisions=collisions, compare=compare)
        t_sim += time.perf_counter() - t0
        view = PuffView(scene, size=size, compare=compare, labels=puffs.labels, color_by=color_by,
                        n_particles=scene.release.count, **(view_options or {}))
        writer = _open_writer(tmp, fps)
        label = f"{out.name} ({scene.name}{', compare' if compare else ''})"
        bar = Progress(total=frames, label=label, stream=stream if progress else _Null())
        with bar:
            for k, t in enumerate(times):
                t0 = time.perf_counter()
                snaps = puffs.advance(float(t)).snapshots()
                t1 = time.perf_counter()
                view.update(snaps)
                rgb = view.screenshot()
                t2 = time.perf_counter()
                writer.append(rgb)
                t3 = time.perf_counter()
                t_sim += t1 - t0
                t_render += t2 - t1
                t_encode += t3 - t2
                bar.update(k + 1)
            t0 = time.perf_counter()
            w, writer = writer, None
            w.close()
            t_encode += time.perf_counter() - t0
        _normal_permissions(tmp)
        os.replace(tmp, out)
    except BaseException:
        if writer is not None:
            try:
                writer.close()
            except Exception:   # the original error matters, not the writer's complaint about it
                pass
        tmp.unlink(missing_ok=True)
        raise
    finally:
        if view is not None:
            view.close()
    wall = time.perf_counter() - start
    return MovieResult(path=out, frames=frames, size=size, fps=fps, end_time=float(end),
                       particles=scene.release.count, wall_s=wall, simulate_s=t_sim, render_s=t_render,
                       encode_s=t_encode)


def _normal_permissions(path: Path) -> None:
    """mkstemp makes files readable by their owner only; give the movie the permissions of a file made by open()."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)


class _Null:
    def write(self, text):
        pass

    def flush(self):
        pass

    def isatty(self):
        return False


# ---------------------------------------------------------------------- speed (for puffviz bench)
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
    from . import bench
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
          bench._table(["case", "frames", "wall (s)", "simulating (s)", "rendering (s)", "encoding (s)",
                        "frames/s drawn+encoded", "ms/frame render", "ms/frame encode"], rows)]
    per_frame = next(iter(data.values()))
    est = 300 / per_frame["render_fps"]
    md += ["", f"At this rate the drawing and encoding of a 300-frame movie take about {est:.0f} s, plus the "
           "simulation (the issue's target: 300 frames of the copper scene with collisions in 60 s)."]
    return bench.SectionResult(key="movie", title="Movie rendering (puffviz movie)", markdown="\n".join(md),
                               data=data)


# ---------------------------------------------------------------------- command line
def register(subparsers) -> None:
    """Add ``movie`` (and ``export``, from :mod:`puffviz.export`) to the ``puffviz`` command line."""
    p = subparsers.add_parser(
        "movie", help="render an mp4 or gif of a scene off-screen (no display needed)",
        description="Render a movie of a scene off-screen: the puff in 3-D (cm), coloured by collisions per "
        "particle (or speed, or species), with the stations, a y/M gauge, rulers in cm and the time, height and collisions "
        "so far. Frames are taken at equal steps of simulated time from the release until the puff reaches "
        "--until-y-over-m. mp4 is H.264 (imageio-ffmpeg): its width and height must be multiples of 16. "
        "The file appears only when complete.")
    p.add_argument("--scene", required=True, metavar="NAME", help="scene name (assets/scenes/NAME.toml) or a .toml path")
    p.add_argument("--out", required=True, metavar="FILE", help="output file, FILE.mp4 or FILE.gif")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--collisions", dest="collisions", action="store_true", default=None,
                       help="with hard-sphere collisions (default: as the scene file says)")
    group.add_argument("--no-collisions", dest="collisions", action="store_false", help="without collisions")
    group.add_argument("--compare", action="store_true",
                       help="two viewports side by side: without (left) and with (right) collisions, same seed")
    p.add_argument("--fps", type=_int_arg, default=DEFAULT_FPS, metavar="N",
                   help=f"frames per second of the movie (default {DEFAULT_FPS})")
    p.add_argument("--frames", type=_int_arg, default=None, metavar="N",
                   help=f"number of frames (default: fps x {DEFAULT_SECONDS:g} s)")
    p.add_argument("--size", default="1280x720", metavar="WxH",
                   help="frame size in pixels (default 1280x720); for mp4 both must be multiples of 16 "
                        "(e.g. 1920x1088, 640x368), for gif even")
    p.add_argument("--until-y-over-m", type=float, default=None, metavar="Y",
                   help="end when the puff's mean height reaches y/M = Y (default: the scene's, 171)")
    p.add_argument("--particles", type=_int_arg, default=None, metavar="N",
                   help="particles per puff (default: the scene's)")
    p.add_argument("--seed", type=_int_arg, default=None, metavar="S", help="random seed (default: the scene's)")
    p.add_argument("--color-by", default="collisions", choices=("collisions", "speed", "species"),
                   help="colour of the particles (default collisions)")
    p.add_argument("--max-collisions", type=_int_arg, default=10, metavar="N",
                   help="top of the collision colour scale; more collisions take its colour (default 10)")
    p.set_defaults(func=cmd_movie)
    from . import export
    export.register(subparsers)


def _int_arg(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None


FLAGS = {"until_y_over_m": "--until-y-over-m", "color_by": "--color-by", "max_collisions": "--max-collisions"}


def usage_error(err: MovieError):
    """The command line's UsageError for a MovieError: the argument's flag, then the reason."""
    from .cli import UsageError
    flag = FLAGS.get(err.param, "--" + err.param.replace("_", "-"))
    return UsageError(f"{flag}: {err.reason}")


def cmd_movie(args) -> int:
    compare = bool(args.compare)
    try:
        max_collisions = _check_int("max_collisions", args.max_collisions, 1, 1000)
        result = render_movie(args.scene, args.out, collisions=None if compare else args.collisions,
                              compare=compare, fps=args.fps, size=args.size, frames=args.frames,
                              until_y_over_m=args.until_y_over_m, particles=args.particles, seed=args.seed,
                              color_by=args.color_by, view_options=dict(max_collisions=max_collisions))
    except MovieError as err:
        raise usage_error(err) from None
    print(result.summary())
    return 0


if __name__ == "__main__":  # pragma: no cover
    from .cli import main
    sys.exit(main(["movie", *sys.argv[1:]]))
