"""Sweep files: a base scene, the parameters to vary and the seeds, validated into every run's Scene.

A sweep file names a base scene, the parameters to vary and the number of seeds::

    [sweep]
    name = "copper-volume-fraction"   # default: the file's name
    title = "Copper: collisions against the volume fraction"   # optional, for the figures
    scene = "copper"                  # base scene: a shipped scene's name or a path (relative to this file)
    seeds = 4                         # each point runs seeds first_seed .. first_seed + seeds - 1
    first_seed = 0                    # optional (default 0)

    [fixed]                           # parameters every run shares (optional)
    particles = 1000

    [vary]                            # the axes; the points are their cross product (first axis slowest)
    volume_fraction = [0.0045, 0.0089, 0.018]
    restitution = { start = 0.6, stop = 1.0, num = 3 }          # num values, both ends included
    tangential_restitution = { start = -1.0, stop = 1.0, step = 1.0 }  # start + k step up to stop
    collisions = [true, false]
    scene = ["copper", "glass"]       # the particle type: other base scenes

A range may say ``log = true`` with ``num`` (geometric spacing); range values are rounded to 12 significant digits.
Parameters: ``scene`` (only in [vary]), ``particles``, ``volume_fraction`` (the release's solids volume fraction,
which sets the lateral period), ``duration`` (s, the run's end time instead of the scene's) and every
``engine.Params`` field except the periods, which the release sets. Every point is built as a Scene, and a
Simulation of a few of its particles is made with its real parameters and periods, before any task starts: a bad
file is refused up front with a message naming the file, the table and the field.

The shipped examples are in ``puffviz/data/sweeps/`` (by name: ``load_sweep("copper-volume-fraction")``). Each run
gets a key, a hash of its complete scene with the seed (:func:`run_key`), which names its stored file
(:mod:`.store`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from pathlib import Path

import numpy as np

from engine import Params, Simulation

from .. import data
from ..scenes import Scene, SceneError, check_keys, load_scene, parse_toml

KEY_LENGTH = 20          # hex digits of the run key (80 bits)
EXTRA_PARAMETERS = ("scene", "particles", "volume_fraction", "duration")
SET_BY_RELEASE = ("lateral_period", "vertical_period")
PARAMS_FIELDS = tuple(f.name for f in dataclasses.fields(Params))
COSMETIC_SCENE_FIELDS = ("name", "title", "description", "source")


class SweepError(ValueError):
    """A sweep file that is not valid; the message names the file, the table and the field."""


# ---------------------------------------------------------------------- the sweep
@dataclasses.dataclass(frozen=True)
class Run:
    """One task: the ``point``-th parameter point with one seed. ``scene`` has the seed set; ``key`` names its file."""
    point: int
    seed: int
    key: str
    scene: Scene


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A validated sweep: ``axes`` ((name, values), ...) in file order, ``points`` (dicts of the varied values, the
    cross product of the axes), ``runs`` (every point with every seed)."""
    name: str
    title: str
    source: str
    base_scene: str | None
    seeds: tuple
    fixed: dict
    axes: tuple
    points: tuple
    scenes: tuple        # one Scene per point (seed of the base scene)
    runs: tuple
    text: str = ""

    def label(self, index: int) -> str:
        """'volume_fraction=0.0089, restitution=0.8' (the varied values of a point; the name if nothing varies)."""
        return point_label(self.points[index]) or self.name

    def runs_of(self, index: int) -> list:
        return [r for r in self.runs if r.point == index]

    def manifest(self) -> dict:
        """What ``sweep.json`` holds: enough to aggregate and draw the results without the scene files."""
        points = []
        for i, (values, scene) in enumerate(zip(self.points, self.scenes)):
            points.append({
                "index": i, "values": values, "label": self.label(i), "scene": scene.name,
                "species": scene.species_names, "particles": scene.release.count,
                "volume_fraction": scene.release.volume_fraction, "collisions": scene.params.collisions,
                "restitution": scene.params.restitution,
                "tangential_restitution": scene.params.tangential_restitution,
                "end_time_s": scene.end_time(),
                "runs": [{"seed": r.seed, "key": r.key} for r in self.runs_of(i)],
            })
        return {"name": self.name, "title": self.title, "source": self.source, "base_scene": self.base_scene,
                "seeds": list(self.seeds), "fixed": self.fixed, "axes": [[k, list(v)] for k, v in self.axes],
                "points": points}


def point_label(values: dict) -> str:
    return ", ".join(f"{k}={_fmt_value(v)}" for k, v in values.items())


def _fmt_value(v) -> str:
    if isinstance(v, bool):
        return "on" if v else "off"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        return "(" + ", ".join(_fmt_value(x) for x in v) + ")"
    return str(v)


def list_sweeps() -> list:
    """Names of the shipped sweep files."""
    return data.names(data.SWEEPS)


def load_sweep(name_or_path) -> Sweep:
    """Read and validate a sweep file, shipped (by name) or any (by path); SweepError naming the field if bad."""
    path = Path(name_or_path)
    base_dir = None
    if not path.suffix:
        item = data.resource(data.SWEEPS, f"{name_or_path}.toml")
        if not item.is_file():
            raise SweepError(f"unknown sweep {str(name_or_path)!r} (not a .toml path, nor one of the shipped sweeps: "
                             f"{', '.join(list_sweeps())})")
        raw, source = item.read_bytes(), item.name
    else:
        if not path.is_file():
            raise SweepError(f"sweep file {str(path)!r} does not exist")
        try:
            raw, source, base_dir = path.read_bytes(), path.name, path.parent
        except OSError as err:
            raise SweepError(f"sweep file {str(path)!r} cannot be read: {err.strerror or err}") from None
    parsed = parse_toml(raw, source, SweepError)
    return sweep_from_dict(parsed, source=source, base_dir=base_dir, text=raw.decode("utf-8"))


def sweep_from_dict(table: dict, source: str = "<dict>", base_dir=None, text: str = "") -> Sweep:
    """Validate a parsed sweep file and build every point's Scene; raises SweepError naming the field."""
    _only(table, {"sweep", "fixed", "vary"}, source, "top level")
    head = table.get("sweep")
    if not isinstance(head, dict):
        raise SweepError(f"{source}: a [sweep] table is missing (it names the base scene and the number of seeds)")
    _only(head, {"name", "title", "scene", "seeds", "first_seed"}, source, "[sweep]")
    name = head.get("name", Path(source).stem)
    title = head.get("title", name)
    for key, value in (("name", name), ("title", title)):
        if not isinstance(value, str) or not value.strip():
            raise SweepError(f"{source} [sweep]: {key} = {value!r}: must be a non-empty string")
    if "seeds" not in head:
        raise SweepError(f"{source} [sweep]: seeds is missing (the number of seeds per point, an integer >= 1)")
    n_seeds = head["seeds"]
    if not _is_int(n_seeds) or not 1 <= n_seeds <= 10 ** 6:
        raise SweepError(f"{source} [sweep]: seeds = {n_seeds!r}: must be an integer from 1 to 1000000 (the number "
                         f"of seeds per point)")
    first = head.get("first_seed", 0)
    if not _is_int(first) or not 0 <= first <= 2 ** 63 - 1 - n_seeds:
        raise SweepError(f"{source} [sweep]: first_seed = {first!r}: must be an integer from 0 to "
                         f"2**63 - 1 - seeds")
    fixed = table.get("fixed", {})
    vary = table.get("vary", {})
    for table, content in (("[fixed]", fixed), ("[vary]", vary)):
        if not isinstance(content, dict):
            raise SweepError(f"{source} {table}: must be a table of parameter = value")
        for key in content:
            _check_parameter(key, source, table)
    both = sorted(set(fixed) & set(vary))
    if both:
        raise SweepError(f"{source}: {both} appear in both [fixed] and [vary]; give each parameter once")
    if "scene" in fixed:
        raise SweepError(f"{source} [fixed]: scene: the base scene goes in [sweep] scene (or a list in [vary] scene)")
    base_name = head.get("scene")
    if base_name is None and "scene" not in vary:
        raise SweepError(f"{source} [sweep]: scene is missing (the base scene: a name in assets/scenes or a path)")
    fixed = {k: _plain(v) for k, v in fixed.items()}
    axes = tuple((k, _axis_values(k, v, source)) for k, v in vary.items())

    # base scenes (by name or by path relative to the sweep file)
    loaded = {}

    def scene_named(value, where):
        if not isinstance(value, str) or not value:
            raise SweepError(f"{source} {where}: scene = {value!r}: must be a scene name or a path to a .toml file")
        if value not in loaded:
            target = value
            if Path(value).suffix and base_dir is not None and not Path(value).is_absolute():
                target = Path(base_dir) / value
            try:
                loaded[value] = load_scene(target)
            except SceneError as err:
                raise SweepError(f"{source} {where}: scene = {value!r}: {err}") from None
        return loaded[value]

    if base_name is not None:
        scene_named(base_name, "[sweep]")
    for value in dict(axes).get("scene", ()):
        scene_named(value, "[vary]")

    def build(values, with_fixed=True):
        spec = {**(fixed if with_fixed else {}), **values}
        return point_scene(scene_named(spec.pop("scene", base_name), "[vary]"), spec)

    # each fixed value alone, then all of them, then each axis value with them: an error here is that field's
    first_scene = {k: v[0] for k, v in axes if k == "scene"}   # a base scene when [sweep] names none
    for key, value in fixed.items():
        try:
            build({**first_scene, key: value}, with_fixed=False)
        except SceneError as err:
            raise SweepError(f"{source} [fixed]: {key} = {_toml(value)}: {err}") from None
    try:
        build(first_scene)
    except SceneError as err:
        raise SweepError(f"{source} [fixed]: {err}") from None
    for key, values in axes:
        for value in values:
            try:
                build({**first_scene, key: value})
            except SceneError as err:
                raise SweepError(f"{source} [vary]: {key} = {_toml(value)}: {err}") from None
    # every point, with its real periods and a few of its particles in the engine
    points, scenes = [], []
    for combo in itertools.product(*(values for _, values in axes)):
        values = dict(zip((k for k, _ in axes), combo))
        label = point_label(values) or name
        try:
            scene = build(values)
            check_buildable(scene)
        except (SceneError, ValueError) as err:
            raise SweepError(f"{source} [vary]: the point {label}: {err}") from None
        points.append(values)
        scenes.append(scene)
    seeds = tuple(range(int(first), int(first) + int(n_seeds)))
    runs = []
    for i, scene in enumerate(scenes):
        for seed in seeds:
            s = scene.with_changes(seed=seed)
            runs.append(Run(point=i, seed=seed, key=run_key(s), scene=s))
    return Sweep(name=name, title=title, source=source, base_scene=base_name, seeds=seeds, fixed=fixed, axes=axes,
                 points=tuple(points), scenes=tuple(scenes), runs=tuple(runs), text=text)


def point_scene(scene: Scene, spec: dict) -> Scene:
    """``scene`` with the parameters of ``spec`` (particles, volume_fraction, duration, Params fields); SceneError
    naming the field if a value is refused."""
    spec = dict(spec)
    duration = spec.pop("duration", None)
    if duration is not None:
        if isinstance(duration, bool) or not isinstance(duration, (int, float)) or not math.isfinite(duration) \
                or not 0 < duration <= 1e4:
            raise SceneError(f"override [run]: duration = {duration!r}: must be a number > 0 and <= 10000 s")
        scene = dataclasses.replace(scene, duration=float(duration))
    scene = scene.with_changes(**spec)
    end = scene.end_time()
    if not (math.isfinite(end) and end > 0):
        raise SceneError(f"override [run]: the end time is {end!r} s (the puff does not rise to until_y_over_m = "
                         f"{scene.until_y_over_m:g} with these parameters); give a duration")
    return scene


def check_buildable(scene: Scene) -> None:
    """Make a Simulation of a few of the scene's particles (lowest, highest, one per species) with the scene's real
    parameters and periods: the engine's own input checks, without the cost of the full release. ValueError if not."""
    a = scene.initial_arrays()
    y = a["positions"][:, 1]
    labels = a["species"]
    pick = sorted({int(np.argmin(y)), int(np.argmax(y))} |
                  {int(np.argmax(labels == s)) for s in np.unique(labels)})
    params = scene.params.replace(lateral_period=a["lateral_period"], vertical_period=a["vertical_period"])
    Simulation.from_arrays(params, a["positions"][pick], a["velocities"][pick], a["diameters"][pick],
                           a["densities"][pick], seed=scene.seed, species=labels[pick])


def run_key(scene: Scene) -> str:
    """A stable name for a run: a hash of the scene's every physical field and its seed (not of its name or title),
    the same in every process and Python version."""
    spec = dataclasses.asdict(scene)
    for field in COSMETIC_SCENE_FIELDS:
        spec.pop(field, None)
    text = json.dumps(spec, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:KEY_LENGTH]


def _check_parameter(key, source, table):
    if key == "seed":
        raise SweepError(f"{source} {table}: seed: the seeds are [sweep] seeds and first_seed")
    if key in SET_BY_RELEASE:
        raise SweepError(f"{source} {table}: {key}: the release sets the periods from its volume fraction; "
                         f"use volume_fraction")
    if key not in EXTRA_PARAMETERS and key not in PARAMS_FIELDS:
        allowed = list(EXTRA_PARAMETERS) + [f for f in PARAMS_FIELDS if f not in SET_BY_RELEASE]
        raise SweepError(f"{source} {table}: unknown parameter {key!r}; allowed: {', '.join(allowed)}")


def _axis_values(key, spec, source) -> tuple:
    where = f"{source} [vary]"
    if isinstance(spec, list):
        if not spec:
            raise SweepError(f"{where}: {key} = []: the list is empty; give at least one value")
        values = [_plain(v) for v in spec]
    elif isinstance(spec, dict):
        values = _range(key, spec, where)
    else:
        raise SweepError(f"{where}: {key} = {_toml(spec)}: must be a list of values or a range "
                         f"{{ start, stop, num }} / {{ start, stop, step }}")
    seen = []
    for v in values:
        if any(type(v) is type(w) and v == w for w in seen):
            raise SweepError(f"{where}: {key} lists {_toml(v)} more than once")
        seen.append(v)
    return tuple(values)


def _range(key, spec, where) -> list:
    unknown = sorted(set(spec) - {"start", "stop", "num", "step", "log"})
    if unknown:
        raise SweepError(f"{where}: {key}: unknown range key(s) {unknown}; a range has start, stop and num or step "
                         f"(and log = true with num)")
    for end in ("start", "stop"):
        v = spec.get(end)
        if not _is_number(v):
            raise SweepError(f"{where}: {key}: range {end} = {_toml(v)}: must be a finite number")
    start, stop = spec["start"], spec["stop"]
    if ("num" in spec) == ("step" in spec):
        raise SweepError(f"{where}: {key}: a range needs exactly one of num and step")
    log = spec.get("log", False)
    if not isinstance(log, bool):
        raise SweepError(f"{where}: {key}: range log = {_toml(log)}: must be true or false")
    if "num" in spec:
        num = spec["num"]
        if not _is_int(num) or num < 0 or num > 10 ** 5:
            raise SweepError(f"{where}: {key}: range num = {_toml(num)}: must be an integer from 1 to 100000")
        if num == 0:
            raise SweepError(f"{where}: {key}: the range is empty (num = 0); give num >= 1")
        if log:
            if not (start > 0 and stop > 0):
                raise SweepError(f"{where}: {key}: a log range needs start and stop > 0")
            raw = np.geomspace(start, stop, num)
        else:
            raw = np.linspace(start, stop, num)
        values = [_round(v) for v in raw]
        if key == "particles" and all(v == round(v) for v in values):   # counts from a linear or log range
            values = [int(round(v)) for v in values]
        return values
    if log:
        raise SweepError(f"{where}: {key}: log = true goes with num, not step")
    step = spec["step"]
    if not _is_number(step) or step <= 0:
        raise SweepError(f"{where}: {key}: range step = {_toml(step)}: must be a number > 0")
    if stop < start:
        raise SweepError(f"{where}: {key}: the range is empty (stop = {stop!r} < start = {start!r})")
    count = int(math.floor((stop - start) / step * (1 + 1e-12) + 1e-9)) + 1
    if count > 10 ** 5:
        raise SweepError(f"{where}: {key}: the range has {count} values; at most 100000")
    if all(_is_int(v) for v in (start, stop, step)):
        return [int(start + k * step) for k in range(count)]
    return [_round(start + k * step) for k in range(count)]


def _round(v) -> float:
    return float(f"{float(v):.12g}")


def _plain(v):
    """TOML value to a plain Python value (lists stay lists; the scene turns them into tuples)."""
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def _toml(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _only(table, allowed, source, where):
    check_keys(table, allowed, source, where, SweepError)
