"""Off-screen movies of a scene for talks: :func:`render_movie` (``puffviz movie`` on the command line).

    render_movie("copper", "copper.mp4", compare=True, size=(1280, 720), fps=30)

The scene is run from its release and a frame is taken at equal steps of simulated time (:mod:`.frames`). Each
frame is drawn by the same :class:`puffviz.render.view.PuffView` as the app uses, through the observation loop of
:mod:`puffviz.observe` with a :class:`FrameWriter`. ``compare`` runs the scene twice with the same seed, without
and with collisions, side by side.

Output: H.264 mp4 (yuv420p, through imageio-ffmpeg, which bundles its own ffmpeg; width and height must be multiples
of 16, so that no encoder resizes the frames) or an animated gif (Pillow, one adaptive palette per frame). The file
is written under a temporary name in the same folder and renamed when complete (:func:`puffviz.files.atomic_path`):
an error or Ctrl-C leaves no half-written movie behind (and an existing file of the same name untouched).

No display is needed: VTK renders off-screen through EGL (a GPU where the driver offers one, else Mesa's llvmpipe on
the CPU).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from ..files import OutputError, atomic_path, writable_folder
from ..observe import COMPARE_SETS, AheadPuffs, Puffs, Writer, compare_pair, observe
from ..progress import format_duration
from .frames import MAX_FRAMES, RenderError, check_int, check_size, frame_times, parse_size, prepare_scene
from .view import COLOR_BY

FORMATS = (".mp4", ".gif")
DEFAULT_FPS = 30
DEFAULT_SECONDS = 10.0          # default movie length: frames = fps x this
MP4_BLOCK = 16                  # H.264 macroblock: frame sizes are kept to multiples of it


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
    simulate_s: float        # building the simulations, advancing them and taking snapshots (in the child process
                             # when simulated ahead: then it overlaps the drawing)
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


# ---------------------------------------------------------------------- checks
def check_out(out) -> Path:
    """The output path: ends in .mp4 or .gif, in an existing folder where files can be written. Writes nothing."""
    path = Path(out)
    if path.suffix.lower() not in FORMATS:
        raise RenderError("out", f"{str(path)!r} must end in .mp4 or .gif")
    if path.is_dir():
        raise RenderError("out", f"{str(path)!r} is a folder; give a file name ending in {path.suffix or '.mp4'}")
    try:
        writable_folder(path.parent, create=False)
    except OutputError as err:
        raise RenderError("out", f"cannot write {str(path)!r}: {err}") from None
    return path


def movie_size(size, suffix: str) -> tuple:
    """(width, height) for this format: positive, even, and multiples of 16 for mp4."""
    try:
        if isinstance(size, str):
            size = parse_size(size)
        return check_size(size, multiple=MP4_BLOCK if suffix == ".mp4" else 2)
    except ValueError as err:
        extra = ""
        if suffix == ".mp4" and "multiples" in str(err):
            extra = " (H.264 works in 16 x 16 blocks; e.g. 1280x720, 1920x1088, 640x368)"
        raise RenderError("size", f"{err}{extra}") from None


def check_color_by(color_by: str) -> str:
    if color_by not in COLOR_BY:
        raise RenderError("color_by", f"must be one of {', '.join(COLOR_BY)}, got {color_by!r}")
    return color_by


# ---------------------------------------------------------------------- encoders
class Mp4Encoder:
    """H.264 through imageio-ffmpeg."""

    def __init__(self, path: Path, fps: int):
        import imageio.v2 as iio
        self._w = iio.get_writer(str(path), format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=8,
                                 pixelformat="yuv420p", macro_block_size=MP4_BLOCK, ffmpeg_log_level="error",
                                 output_params=["-preset", "veryfast", "-movflags", "+faststart"])

    def append(self, rgb: np.ndarray) -> None:
        self._w.append_data(rgb)

    def close(self) -> None:
        self._w.close()


class GifEncoder:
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


def open_encoder(path: Path, fps: int, suffix: str):
    return Mp4Encoder(path, fps) if suffix == ".mp4" else GifEncoder(path, fps)


class FrameWriter(Writer):
    """Each observation as one frame: the view updated from the snapshots, rendered, read back and encoded.

    ``render_s`` and ``encode_s`` (wall s) add up the drawing and the encoding.
    """

    def __init__(self, view, encoder):
        self.view, self.encoder = view, encoder
        self.frames = 0
        self.render_s = self.encode_s = 0.0

    def write(self, observation) -> None:
        snapshots = observation.snapshots()
        t0 = time.perf_counter()
        self.view.update(snapshots)
        rgb = self.view.screenshot()
        t1 = time.perf_counter()
        self.encoder.append(rgb)
        self.render_s += t1 - t0
        self.encode_s += time.perf_counter() - t1
        self.frames += 1

    def close(self) -> None:
        t0 = time.perf_counter()
        self.encoder.close()
        self.encode_s += time.perf_counter() - t0

    def abort(self) -> None:
        self.encoder.close()


# ---------------------------------------------------------------------- the movie
def render_movie(scene, out, *, collisions: bool | None = None, compare=False, fps: int = DEFAULT_FPS,
                 size=(1280, 720), frames: int | None = None, until_y_over_m: float | None = None,
                 particles: int | None = None, seed: int | None = None, color_by: str = "collisions",
                 progress: bool = True, stream=None, view_options: dict | None = None,
                 ahead: bool = True) -> MovieResult:
    """Render a movie of ``scene`` (a name, a path to a .toml, or a :class:`puffviz.scenes.Scene`) to ``out``.

    ``out`` ends in .mp4 (H.264; ``size`` (width, height) in multiples of 16) or .gif. ``collisions`` None follows
    the scene file; ``compare=True`` shows the scene without and with collisions side by side (same seed), and
    a pair of :data:`puffviz.observe.COMPARE_SETS` ("no-collisions", "independent", "coherent": with collisions and
    independent or coherent eddies), e.g. ``compare=("no-collisions", "coherent")`` or "independent,coherent",
    any two of them, left then right.
    ``frames`` (default ``fps`` x 10 s) are taken at equal steps of simulated time from t = 0 to the time the puff's
    mean height reaches ``until_y_over_m`` (default: the scene's), or over the scene's fixed duration.
    ``color_by``: "collisions", "speed" or "species". ``view_options`` go to :class:`puffviz.render.view.PuffView`
    (e.g. ``azimuth``, ``elevation``, ``max_collisions``, ``point_size``). A progress bar with the time left goes
    to ``stream`` (default stderr) unless ``progress=False``. ``ahead`` (default) simulates in a child process while
    this one draws (:class:`puffviz.observe.AheadPuffs`: the two run on two cores); ``ahead=False`` simulates and
    draws in turn in this process.

    Bad arguments raise :class:`~puffviz.render.frames.RenderError` (a ValueError naming the argument) before
    anything is written. Returns a :class:`MovieResult` with the timing split (simulating, rendering, encoding).
    """
    # --- every check first: nothing is written, nothing is built, until all arguments are good
    out = check_out(out)
    suffix = out.suffix.lower()
    size = movie_size(size, suffix)
    fps = check_int("fps", fps, 1, 120)
    frames = int(round(fps * DEFAULT_SECONDS)) if frames is None else check_int("frames", frames, 2, MAX_FRAMES)
    color_by = check_color_by(color_by)
    options = dict(view_options or {})
    if "max_collisions" in options:
        options["max_collisions"] = check_int("max_collisions", options["max_collisions"], 1, 1000)
    try:
        pair = compare_pair(compare)
    except ValueError:
        raise RenderError("compare", f"must be True or two different sets of {', '.join(COMPARE_SETS)}, e.g. "
                          f"'no-collisions,coherent' (got {compare!r})") from None
    compare = pair or False
    if pair is not None and collisions is not None:
        raise RenderError("compare", "shows both without and with collisions; leave out collisions")
    scene, end = prepare_scene(scene, particles, seed, until_y_over_m)
    from .view import PuffView

    start = time.perf_counter()
    times = frame_times(end, frames)
    with atomic_path(out) as tmp:
        if ahead:
            puffs = AheadPuffs(scene, times, collisions=collisions, compare=compare)
        else:
            puffs = Puffs(scene, collisions=collisions, compare=compare)
        try:
            view = PuffView(scene, size=size, compare=pair is not None, labels=puffs.labels, color_by=color_by,
                            n_particles=scene.release.count, **options)
            try:
                writer = FrameWriter(view, open_encoder(tmp, fps, suffix))
                observe(puffs, times, [writer], count=True, stream=stream, progress=progress,
                        label=f"{out.name} ({scene.name}{', compare ' + ' | '.join(pair) if pair else ''})")
            finally:
                view.close()
        finally:
            if ahead:
                puffs.close()
    return MovieResult(path=out, frames=frames, size=size, fps=fps, end_time=float(end),
                       particles=scene.release.count, wall_s=time.perf_counter() - start,
                       simulate_s=puffs.build_s + puffs.advance_s + puffs.snapshot_s, render_s=writer.render_s,
                       encode_s=writer.encode_s)
