"""The data that ships with puffviz, read through ``importlib.resources`` (so an installed wheel finds them too).

    scenes/NAME.toml      the scenes (``puffviz.scenes``)
    sweeps/NAME.toml      example sweep files (``puffviz.sweep``)
    reference/*.csv       measured data that is not the engine: the Snyder & Lumley (1971) hollow-glass dispersion
    calibration.json      the record of the flow calibration that gave ``engine.Params`` its decay-law defaults

This module only locates files; the modules that own each kind of file read and check them.
"""

from __future__ import annotations

from importlib import resources
from importlib.resources.abc import Traversable

SCENES = "scenes"
SWEEPS = "sweeps"
REFERENCE = "reference"
CALIBRATION = "calibration.json"


def resource(*parts: str) -> Traversable:
    """The shipped file or folder ``parts`` (e.g. ``resource("scenes", "copper.toml")``); it may not exist."""
    item = resources.files(__name__)
    for part in parts:
        item = item / part
    return item


def names(folder: str, suffix: str = ".toml") -> list:
    """Sorted stems of the files ending in ``suffix`` in the shipped ``folder``."""
    root = resource(folder)
    if not root.is_dir():
        return []
    return sorted(item.name[: -len(suffix)] for item in root.iterdir()
                  if item.is_file() and item.name.endswith(suffix))
