"""What a movie, a VTK export and a view share: argument errors, frame sizes, the scene and the frame times.

Both run a scene from its release and take a frame at equal steps of simulated time, from t = 0 until the puff's
mean height reaches y/M = ``until_y_over_m`` (default: the scene's, 171), or over the scene's fixed duration for
scenes that have one (the hard-sphere gas).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

MAX_FRAMES = 100_000
MAX_Y_OVER_M = 2000.0


class RenderError(ValueError):
    """A bad argument of a movie or an export; ``param`` names it (the command line turns it into its flag)."""

    def __init__(self, param: str, reason: str):
        super().__init__(f"{param}: {reason}")
        self.param = param
        self.reason = reason


def check_int(param: str, value, lo: int, hi: int) -> int:
    """``value`` as an int from ``lo`` to ``hi``; RenderError naming ``param`` if it is not one."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise RenderError(param, f"must be an integer from {lo} to {hi}, got {value!r}")
    if not lo <= int(value) <= hi:
        raise RenderError(param, f"must be from {lo} to {hi}, got {value!r}")
    return int(value)


def prepare_scene(scene, particles=None, seed=None, until_y_over_m=None):
    """Load (by name or path) and configure a scene; return (scene, end time in s). RenderError names the argument."""
    from ..scenes import Scene, SceneError, load_scene
    if not isinstance(scene, Scene):
        try:
            scene = load_scene(scene)
        except SceneError as err:
            raise RenderError("scene", str(err)) from None
    for param, value in (("particles", particles), ("seed", seed)):
        if value is not None:
            try:
                scene = scene.with_changes(**{param: value})
            except SceneError as err:
                raise RenderError(param, str(err)) from None
    if scene.duration is not None or scene.release.kind != "lattice":
        if until_y_over_m is not None:
            raise RenderError("until_y_over_m", f"scene {scene.name!r} is not a rising puff (it runs for a fixed "
                              f"duration of {scene.duration} s); leave this out")
        return scene, float(scene.duration if scene.duration is not None else scene.end_time())
    y_end = scene.until_y_over_m if until_y_over_m is None else until_y_over_m
    try:
        y_end = float(y_end)
    except (TypeError, ValueError):
        raise RenderError("until_y_over_m", f"must be a number, got {y_end!r}") from None
    y0 = scene.release.height_over_m
    if not (math.isfinite(y_end) and y0 < y_end <= MAX_Y_OVER_M):
        raise RenderError("until_y_over_m", f"must be above the release height y/M = {y0:g} and at most "
                          f"{MAX_Y_OVER_M:g}, got {until_y_over_m!r}")
    # the time at which the puff's mean height reaches y_end, at the mean rise speed (Scene.end_time's estimate,
    # without the R11 lag window that a run adds after the last station)
    end = dataclasses.replace(scene, until_y_over_m=y_end).end_time() - scene.params.lag_window
    return scene, float(end)


def parse_size(text: str) -> tuple:
    """'1280x720' -> (1280, 720); ValueError with the reason for anything else (the caller names the flag)."""
    parts = str(text).lower().replace("×", "x").split("x")
    if len(parts) != 2:
        raise ValueError(f"must be WIDTHxHEIGHT in pixels, e.g. 1280x720, got {text!r}")
    try:
        w, h = int(parts[0]), int(parts[1])
    except ValueError:
        raise ValueError(f"must be WIDTHxHEIGHT in pixels, e.g. 1280x720, got {text!r}") from None
    return w, h


def check_size(size, multiple: int = 2) -> tuple:
    """Validate a frame size (width, height) in pixels; ValueError naming the problem."""
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"must be a (width, height) pair of integers, got {size!r}") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"width and height must be positive, got {w}x{h}")
    if w < 64 or h < 48:
        raise ValueError(f"must be at least 64x48 pixels, got {w}x{h}")
    if w > 7680 or h > 4320:
        raise ValueError(f"must be at most 7680x4320 pixels, got {w}x{h}")
    if w % multiple or h % multiple:
        what = "even" if multiple == 2 else f"multiples of {multiple}"
        raise ValueError(f"width and height must be {what}, got {w}x{h}")
    return w, h


def frame_times(end: float, frames: int) -> np.ndarray:
    """Frame k at k * end / (frames - 1), k = 0 .. frames - 1 (one frame: t = 0)."""
    return np.linspace(0.0, end, frames) if frames > 1 else np.array([0.0])
