"""puffviz: see and measure how a puff of heavy particles disperses in turbulence, and what collisions do to it."""

from .movie import render_movie
from .scenes import Scene, SceneError, list_scenes, load_scene

__all__ = ["Scene", "SceneError", "list_scenes", "load_scene", "render_movie"]
