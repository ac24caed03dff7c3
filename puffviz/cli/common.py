"""What the commands share: the usage error, the argument types, and turning the library's errors into usage errors.

The library raises its own errors (SceneError, RenderError, SweepError, OutputError, BenchError, ...), each saying
what is wrong with a value; a command knows which flag gave that value and turns the error into a
:class:`UsageError` naming the flag. ``puffviz`` prints it as one line and exits with status 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..files import OutputError, writable_folder


class UsageError(Exception):
    """Bad command-line input; the message (one line) names the flag. The command exits with status 2."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message, and no SystemExit from deep inside
        raise UsageError(f"{self.prog}: error: {message}")


# ---------------------------------------------------------------------- argument types
def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def seed_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to 2**63 - 1, got {text!r}") from None
    if not 0 <= value < 2 ** 63:
        raise argparse.ArgumentTypeError(f"must be an integer from 0 to 2**63 - 1, got {text!r}")
    return value


def any_int(text: str) -> int:
    """An integer of any sign (the library checks its range and names the flag's parameter)."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None


def port_int(text: str) -> int:
    value = any_int(text)
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number from 0 to 65535, got {text!r}")
    return value


# ---------------------------------------------------------------------- library errors -> usage errors
def out_folder(path, flag: str = "--out") -> Path:
    """The folder ``path`` (created if needed) where files can be written; UsageError naming ``flag`` if not."""
    try:
        return writable_folder(path)
    except OutputError as err:
        raise UsageError(f"{flag}: {err}") from None


def load_scene_arg(name: str, flag: str = "--scene"):
    """The scene named (or at the path) ``name``; UsageError naming ``flag`` if it cannot be loaded."""
    from ..scenes import SceneError, load_scene
    try:
        return load_scene(name)
    except SceneError as err:
        raise UsageError(f"{flag}: {err}") from None


def configure(scene, particles=None, seed=None, collisions=None):
    """The scene with the command-line overrides; ``collisions`` None follows the scene file."""
    from ..scenes import SceneError
    for flag, key, value in (("--particles", "particles", particles), ("--seed", "seed", seed),
                             ("--collisions", "collisions", collisions)):
        if value is not None:
            try:
                scene = scene.with_changes(**{key: value})
            except SceneError as err:
                raise UsageError(f"{flag}: {err}") from None
    return scene


def render_usage(err, flags: dict | None = None) -> UsageError:
    """The UsageError of a RenderError: the flag of its parameter (``--name-with-dashes`` unless ``flags`` says
    otherwise), then the reason."""
    flag = (flags or {}).get(err.param, "--" + err.param.replace("_", "-"))
    return UsageError(f"{flag}: {err.reason}")
