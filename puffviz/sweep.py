"""Ensembles and parameter sweeps on Dask's distributed scheduler: ``puffviz sweep SWEEP.toml --out DIR``.

A sweep file names a base scene, the parameters to vary and the number of seeds::

    [sweep]
    name = "copper-volume-fraction"   # default: the file's name
    title = "Copper: collisions against the volume fraction"   # optional, for the figures
    scene = "copper"                  # base scene: a name in assets/scenes or a path (relative to this file)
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

A run is :func:`simulate`: a plain function of a Scene (picklable in, small arrays out), the same on a worker as in
this process. Results go to ``--out DIR``:

- ``runs/KEY.npz``, one per finished run: every array of :class:`engine.Statistics` plus ``meta`` (JSON: point,
  seed, worker, wall time, engine version). KEY is a hash of the run's complete scene, seed included (cosmetic
  fields left out). Written by the driver as each run arrives, to a temporary name and then renamed: a file there
  is always complete, and a rerun of the sweep computes only the runs without one.
- ``sweep.toml`` (the file as given) and ``sweep.json`` (the points and the run keys of each).
- ``aggregate.npz``, ``aggregate.json``, ``collisions.csv``: per point, the ensemble mean, standard deviation and
  95 % Student-t confidence interval of <X²>(t), <u_p²>(t), R11 at the stations and the collisions
  (:func:`aggregate`); ``failures.json`` when runs failed.

Worker deaths: a task whose worker dies is rescheduled by Dask; after :data:`ALLOWED_FAILURES` deaths it is reported
as failed (the scheduler's ``allowed-failures``, set on a local cluster). A task that raises is not retried: the
engine is deterministic, so a rerun of the same scene and seed raises the same error.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import hashlib
import itertools
import json
import logging
import math
import os
import socket
import sys
import time
import tomllib
import traceback
import uuid
from pathlib import Path
from typing import Callable

import numpy as np

from engine import Params, Simulation, Statistics

from .progress import format_duration
from .scenes import Scene, SceneError, load_scene

CONFIDENCE = 0.95
ALLOWED_FAILURES = 3     # worker deaths one task may cause before the scheduler marks it failed (Dask's default)
KEY_LENGTH = 20          # hex digits of the run key (80 bits)
RUNS_DIR = "runs"
MANIFEST_FILE = "sweep.json"
SWEEP_COPY = "sweep.toml"
AGGREGATE_NPZ = "aggregate.npz"
AGGREGATE_JSON = "aggregate.json"
COLLISIONS_CSV = "collisions.csv"
FAILURES_FILE = "failures.json"
TASK_PREFIX = "puffviz-run-"

EXTRA_PARAMETERS = ("scene", "particles", "volume_fraction", "duration")
SET_BY_RELEASE = ("lateral_period", "vertical_period")
PARAMS_FIELDS = tuple(f.name for f in dataclasses.fields(Params))
# the quantities aggregated per point (Statistics fields), and the scalar derived from them
AGGREGATED = ("lateral_dispersion", "lateral_velocity_variance", "r11", "collisions", "station_time")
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


def load_sweep(path) -> Sweep:
    """Read and validate a sweep file (layout in the module docstring); SweepError naming the field if it is bad."""
    path = Path(path)
    if not path.is_file():
        raise SweepError(f"sweep file {str(path)!r} does not exist")
    text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SweepError(f"{path.name}: not valid TOML: {err}") from None
    return sweep_from_dict(data, source=path.name, base_dir=path.parent, text=text)


def sweep_from_dict(data: dict, source: str = "<dict>", base_dir=None, text: str = "") -> Sweep:
    """Validate a parsed sweep file and build every point's Scene; raises SweepError naming the field."""
    _only(data, {"sweep", "fixed", "vary"}, source, "top level")
    head = data.get("sweep")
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
    fixed = data.get("fixed", {})
    vary = data.get("vary", {})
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
    if not isinstance(table, dict):
        raise SweepError(f"{source} {where}: must be a table")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise SweepError(f"{source} {where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


# ---------------------------------------------------------------------- one run
def engine_version() -> str:
    """A digest of the engine's sources (what names its numba cache): runs with different engines differ."""
    from engine._cache import engine_cache_dir
    return engine_cache_dir().name


def simulate(scene: Scene) -> dict:
    """Run ``scene`` from its release to ``scene.end_time()`` in this process.

    Returns {"arrays": every array of engine.Statistics (SI), "info": how the run went (wall and CPU time s,
    host, pid, numba threads, engine version, particles, seed)}. Picklable in and out: this is the Dask task.
    """
    import numba
    wall0, cpu0 = time.perf_counter(), time.process_time()
    sim = scene.build()
    sim.advance(scene.end_time())
    st = sim.statistics()
    arrays = {field: np.array(getattr(st, field)) for field in Statistics._fields}
    info = {"wall_time_s": time.perf_counter() - wall0, "cpu_time_s": time.process_time() - cpu0,
            "host": socket.gethostname(), "pid": os.getpid(), "numba_threads": int(numba.get_num_threads()),
            "engine": engine_version(), "particles": int(sim.n_particles), "seed": int(sim.seed),
            "collisions_enabled": bool(sim.params.collisions)}
    return {"arrays": arrays, "info": info}


# ---------------------------------------------------------------------- storage
def run_path(out, key: str) -> Path:
    return Path(out) / RUNS_DIR / f"{key}.npz"


def save_run(out, run: Run, result: dict, sweep_name: str = "", label: str = "") -> Path:
    """Store one finished run as ``runs/KEY.npz`` (temporary name, then rename: the file is complete or absent)."""
    path = run_path(out, run.key)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"key": run.key, "seed": run.seed, "point": run.point, "label": label, "sweep": sweep_name,
            "scene": run.scene.name, "species": run.scene.species_names,
            "saved": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "saved_id": uuid.uuid4().hex, **result["info"]}
    tmp = path.with_name(f".{run.key}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, meta=np.array(json.dumps(meta)), **result["arrays"])
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def load_run(path) -> tuple:
    """(arrays, meta) of a stored run: arrays as engine.Statistics fields, meta the JSON written with them."""
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
        arrays = {f: data[f] for f in Statistics._fields}
    return arrays, meta


# ---------------------------------------------------------------------- running a sweep
@dataclasses.dataclass
class SweepReport:
    """What a call of :func:`run_sweep` did: runs in the sweep, found on disk already, computed now, failed."""
    total: int
    reused: int
    computed: int
    failed: list              # [{"point", "label", "seed", "key", "error", "traceback"}]
    wall_s: float
    task_times_s: list        # wall time of each run computed now, as measured on its worker
    workers: int = 0
    interrupted: bool = False


class _Progress:
    """'NAME: 5/12 runs done, 6 left, 1 failed, 4.2 s elapsed, ~6 s left' on stderr: redrawn in place on a terminal,
    else one line every ``interval`` seconds and a final one."""

    def __init__(self, label, total, done, stream, interval=5.0):
        self.label, self.total, self.done, self.failed = label, total, done, 0
        self.stream = stream
        isatty = getattr(stream, "isatty", None)
        self.live = bool(isatty and isatty())
        self.interval = interval
        self.start = time.perf_counter()
        self.first_done = done
        self._last = -math.inf

    def line(self) -> str:
        left = self.total - self.done - self.failed
        elapsed = time.perf_counter() - self.start
        rate = (self.done - self.first_done + self.failed) / elapsed if elapsed > 0 else 0.0
        eta = f", ~{format_duration(left / rate)} left" if rate > 0 and left else ""
        return (f"{self.label}: {self.done}/{self.total} runs done, {left} left, {self.failed} failed, "
                f"{format_duration(elapsed)} elapsed{eta}")

    def update(self, force=False):
        now = time.perf_counter()
        if self.live:
            self.stream.write("\r" + self.line() + "\033[K")
            self.stream.flush()
        elif force or now - self._last >= self.interval:
            self._last = now
            print(self.line(), file=self.stream, flush=True)

    def note(self, text):
        print(("\r\033[K" if self.live else "") + text, file=self.stream, flush=True)
        if self.live:
            self.update()

    def close(self):
        if self.live:
            self.stream.write("\r" + self.line() + "\033[K\n")
            self.stream.flush()
        else:
            self.update(force=True)


def _distributed():
    try:
        import distributed
    except ImportError:
        raise SweepError("puffviz sweep runs on Dask: install dask[distributed] (pip install 'puffviz[sweep]')") \
            from None
    return distributed


@contextlib.contextmanager
def local_cluster(workers: int, numba_threads: int = 1, allowed_failures: int = ALLOWED_FAILURES,
                  dashboard: bool = False):
    """A Dask LocalCluster of ``workers`` processes with one task thread each and ``numba_threads`` numba threads
    per process (NUMBA_NUM_THREADS; BLAS and OpenMP pools at 1); yields a Client, closes both on exit.

    ``dashboard``: serve Dask's dashboard (needs bokeh) on a free port (``client.dashboard_link``); without it the
    scheduler's small HTTP server still binds a free port, never a fixed one another cluster may hold.
    """
    distributed = _distributed()
    env = {"NUMBA_NUM_THREADS": str(int(numba_threads)), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1"}
    cluster = distributed.LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                       dashboard_address=":0" if dashboard else None, silence_logs=logging.ERROR,
                                       env=env, scheduler_kwargs={"allowed_failures": int(allowed_failures),
                                                                  "dashboard": bool(dashboard),
                                                                  "dashboard_address": ":0"})
    try:
        with distributed.Client(cluster) as client:
            yield client
    finally:
        cluster.close()


@contextlib.contextmanager
def _client(client, scheduler, workers, numba_threads, n_tasks, stream, dashboard=False):
    if client is not None:
        yield client
        return
    distributed = _distributed()
    if scheduler:
        try:
            c = distributed.Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as err:
            raise SweepError(f"--scheduler: cannot connect to {scheduler!r}: {err}") from None
        try:
            n = len(c.scheduler_info()["workers"])
            print(f"scheduler {scheduler}: {n} worker(s)" + ("; the runs wait until workers join" if n == 0 else ""),
                  file=stream, flush=True)
            yield c
        finally:
            c.close()
        return
    cores = os.cpu_count() or 1
    n = int(workers) if workers else max(1, min(cores, n_tasks))
    threads = int(numba_threads) if numba_threads else max(1, cores // n)
    with local_cluster(n, threads, dashboard=dashboard) as c:
        link = f", dashboard {c.dashboard_link}" if dashboard and _has_dashboard(c) else ""
        print(f"local Dask cluster: {n} worker process(es), {threads} numba thread(s) each{link}", file=stream,
              flush=True)
        yield c


def _has_dashboard(client) -> bool:
    try:
        return client.run_on_scheduler(lambda dask_scheduler: "dashboard" in dask_scheduler.services and
                                       "bokeh" in sys.modules)
    except Exception:
        return False


def warm_kernels(sweep: Sweep) -> None:
    """Run a few particles of each kind of point for two samples in this process: with a cold numba cache this
    compiles the kernels once, here, and the local workers load them from the on-disk cache instead of each
    compiling them again."""
    seen = set()
    for scene in sweep.scenes:
        p = scene.params
        kind = (p.collisions, p.rotation, p.turbulence, p.turbulence_model, p.drag, p.record_collisions,
                p.drag_refresh_interval is None, p.eddy_crossing, len(scene.species))
        if kind in seen:
            continue
        seen.add(kind)
        a = scene.initial_arrays()
        params = p.replace(lateral_period=a["lateral_period"], vertical_period=a["vertical_period"])
        k = min(8, len(a["diameters"]))
        sim = Simulation.from_arrays(params, a["positions"][:k], a["velocities"][:k], a["diameters"][:k],
                                     a["densities"][:k], seed=scene.seed, species=a["species"][:k])
        sim.advance(2 * p.sample_interval)


def write_manifest(sweep: Sweep, out) -> None:
    out = Path(out)
    (out / RUNS_DIR).mkdir(parents=True, exist_ok=True)
    _write_text(out / MANIFEST_FILE, json.dumps(sweep.manifest(), indent=1) + "\n")
    if sweep.text:
        _write_text(out / SWEEP_COPY, sweep.text)


def _write_text(path: Path, text: str):
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def run_sweep(sweep: Sweep, out, client=None, scheduler: str | None = None, workers: int | None = None,
              numba_threads: int | None = None, stream=None, on_result: Callable | None = None,
              write_aggregate: bool = True, dashboard: bool = False) -> SweepReport:
    """Compute every run of ``sweep`` that ``out`` does not hold yet, storing each as it arrives.

    Runs on ``client`` (a dask.distributed Client) if given, else on the scheduler at ``scheduler``
    ('tcp://host:8786'), else on a LocalCluster of ``workers`` processes (default: one per core, at most one per
    run) with ``numba_threads`` numba threads each (default: cores / workers; ``dashboard``: Dask's dashboard on a
    free port, its address printed). Progress (runs done, left, failed)
    and each failure (point, seed, error) go to ``stream`` (stderr). ``on_result(run, path)`` is called in this
    process after each run is stored. Failed runs do not stop the others. On KeyboardInterrupt the tasks not
    finished are cancelled and what was stored stays: calling again continues. Returns a :class:`SweepReport`.
    """
    stream = sys.stderr if stream is None else stream
    out = Path(out)
    write_manifest(sweep, out)
    unique = {}
    for run in sweep.runs:
        unique.setdefault(run.key, run)
    done = {k for k in unique if run_path(out, k).exists()}
    pending = [r for k, r in unique.items() if k not in done]
    total = len(unique)
    print(f"sweep {sweep.name}: {len(sweep.points)} point(s) x {len(sweep.seeds)} seed(s) = {total} run(s); "
          f"{len(done)} stored already, {len(pending)} to compute", file=stream, flush=True)
    report = SweepReport(total=total, reused=len(done), computed=0, failed=[], wall_s=0.0, task_times_s=[])
    start = time.perf_counter()
    if pending:
        if client is None and not scheduler:
            warm_kernels(sweep)
        with _client(client, scheduler, workers, numba_threads, len(pending), stream, dashboard) as c:
            report.workers = len(c.scheduler_info()["workers"])
            _compute(c, sweep, out, pending, report, len(done), total, stream, on_result)
    report.wall_s = time.perf_counter() - start
    if report.failed:
        _write_text(out / FAILURES_FILE, json.dumps(report.failed, indent=1) + "\n")
        print(f"sweep {sweep.name}: {len(report.failed)} run(s) failed (listed in {out / FAILURES_FILE}); the "
              f"others are stored", file=stream, flush=True)
    elif (out / FAILURES_FILE).exists():
        (out / FAILURES_FILE).unlink()
    if write_aggregate:
        agg = aggregate(out)
        save_aggregate(agg, out)
        missing = sum(p.n_expected - p.n_runs for p in agg.points)
        print(f"sweep {sweep.name}: wrote {out / AGGREGATE_JSON}, {out / AGGREGATE_NPZ} and {out / COLLISIONS_CSV}"
              + (f" ({missing} run(s) missing)" if missing else ""), file=stream, flush=True)
    return report


def _compute(client, sweep, out, pending, report, n_done, total, stream, on_result):
    distributed = _distributed()
    futures = {}
    for run in pending:
        fut = client.submit(simulate, run.scene, key=TASK_PREFIX + run.key, retries=0)
        futures[fut] = run
    bar = _Progress(f"sweep {sweep.name}", total, n_done, stream)
    bar.update(force=True)
    try:
        for fut in distributed.as_completed(list(futures)):
            run = futures.pop(fut)
            if fut.status == "finished":
                try:
                    result = fut.result()
                except Exception as err:  # the result could not be fetched (its worker died meanwhile, ...)
                    _fail(report, sweep, run, err, bar)
                else:
                    path = save_run(out, run, result, sweep.name, sweep.label(run.point))
                    report.computed += 1
                    report.task_times_s.append(float(result["info"]["wall_time_s"]))
                    bar.done += 1
                    if on_result is not None:
                        on_result(run, path)
            elif fut.status == "cancelled":
                _fail(report, sweep, run, RuntimeError("the task was cancelled (its scheduler or client went away)"),
                      bar)
            else:
                _fail(report, sweep, run, fut.exception(), bar, fut.traceback())
            fut.release()
            bar.update()
    except BaseException:   # KeyboardInterrupt, or an error in on_result: stop the rest, keep what is stored
        report.interrupted = True
        client.cancel(list(futures))
        bar.close()
        print(f"sweep {sweep.name}: stopped; {bar.done} of {total} runs are stored in {out / RUNS_DIR}; run the "
              f"same command again to compute the other {total - bar.done}", file=stream, flush=True)
        raise
    bar.close()


def _fail(report, sweep, run, err, bar, tb=None):
    text = f"{type(err).__name__}: {err}"
    tb_text = "".join(traceback.format_tb(tb)) if tb is not None else ""
    report.failed.append({"point": run.point, "label": sweep.label(run.point), "seed": run.seed, "key": run.key,
                          "error": text, "traceback": tb_text})
    bar.failed += 1
    bar.note(f"  failed: {sweep.label(run.point)}, seed {run.seed}: {text}")


# ---------------------------------------------------------------------- aggregation
@dataclasses.dataclass
class Ensemble:
    """Per entry over the runs of a point: mean, sample standard deviation, the half width of the 95 % Student-t
    confidence interval of the mean (t_{0.975, n-1} s / sqrt n) and its ends; ``n`` counts the finite values
    (R11 of a station not reached is NaN and left out). Where n < 2 the interval is NaN; where n = 0, the mean."""
    mean: np.ndarray
    std: np.ndarray
    half_width: np.ndarray
    n: np.ndarray

    @property
    def low(self):
        return self.mean - self.half_width

    @property
    def high(self):
        return self.mean + self.half_width


def ensemble(samples, confidence: float = CONFIDENCE) -> Ensemble:
    """Mean and Student-t confidence interval over axis 0 of ``samples`` (runs first), NaNs left out per entry."""
    from scipy import stats
    x = np.asarray(samples, float)
    finite = np.isfinite(x)
    n = finite.sum(axis=0)
    filled = np.where(finite, x, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, filled.sum(axis=0) / n, np.nan)
        dev = np.where(finite, x - mean, 0.0)
        var = np.where(n > 1, (dev ** 2).sum(axis=0) / (n - 1), np.nan)
        std = np.sqrt(var)
        t = stats.t.ppf(0.5 + confidence / 2.0, np.maximum(n - 1, 1))
        half = np.where(n > 1, t * std / np.sqrt(np.maximum(n, 1)), np.nan)
    return Ensemble(mean=mean, std=std, half_width=half, n=n)


@dataclasses.dataclass
class PointAggregate:
    index: int
    values: dict
    label: str
    info: dict               # the manifest's entry: scene, species, particles, volume_fraction, collisions, ...
    n_runs: int              # runs found
    n_expected: int
    seeds: list
    time: np.ndarray         # (K,) s
    lag: np.ndarray          # (L,) s
    stations: np.ndarray     # (n_st,) y/M
    stats: dict              # quantity -> Ensemble: lateral_dispersion (K, S), lateral_velocity_variance (K, S),
                             # r11 (n_st, L, S), collisions (K,), station_time (n_st,), collisions_total ()
    engines: list

    @property
    def species(self) -> list:
        return list(self.info.get("species") or [])


@dataclasses.dataclass
class SweepAggregate:
    name: str
    title: str
    axes: list               # [[name, values], ...]
    points: list             # PointAggregate per point (those with no run found have n_runs = 0 and empty stats)


def aggregate(out) -> SweepAggregate:
    """Ensemble means and 95 % confidence intervals per point of the sweep stored in ``out`` (from its runs/*.npz and
    sweep.json; missing runs are left out and counted)."""
    out = Path(out)
    manifest_path = out / MANIFEST_FILE
    if not manifest_path.exists():
        raise FileNotFoundError(f"{out}: no {MANIFEST_FILE} here (not a puffviz sweep folder)")
    manifest = json.loads(manifest_path.read_text())
    points = []
    for entry in manifest["points"]:
        found, seeds, engines = [], [], set()
        for r in entry["runs"]:
            path = run_path(out, r["key"])
            if not path.exists():
                continue
            try:
                arrays, meta = load_run(path)
            except (OSError, ValueError, KeyError) as err:
                print(f"warning: {path}: unreadable ({err}); left out", file=sys.stderr)
                continue
            found.append(arrays)
            seeds.append(int(r["seed"]))
            engines.add(meta.get("engine", "?"))
        stats = {}
        time_, lag, stations = np.zeros(0), np.zeros(0), np.zeros(0)
        if found:
            time_, lag, stations = found[0]["time"], found[0]["lag"], found[0]["station_y_over_m"]
            for a, seed in zip(found, seeds):
                if not (np.array_equal(a["time"], time_) and np.array_equal(a["lag"], lag)):
                    raise ValueError(f"{out}: point {entry['label']!r}: the run with seed {seed} has other sample "
                                     f"times than seed {seeds[0]}; the runs of a point must share the scene")
            for q in AGGREGATED:
                stats[q] = ensemble(np.stack([a[q] for a in found]))
            stats["collisions_total"] = ensemble(np.array([a["collisions"][-1] if len(a["collisions"]) else 0
                                                           for a in found], float))
        if len(engines) > 1:
            print(f"warning: {out}: the runs of point {entry['label']!r} come from {len(engines)} engine versions "
                  f"({', '.join(sorted(engines))}); delete runs/ to compute them all with one", file=sys.stderr)
        points.append(PointAggregate(index=int(entry["index"]), values=dict(entry["values"]), label=entry["label"],
                                     info=entry, n_runs=len(found), n_expected=len(entry["runs"]), seeds=seeds,
                                     time=time_, lag=lag, stations=stations, stats=stats,
                                     engines=sorted(engines)))
    return SweepAggregate(name=manifest["name"], title=manifest.get("title", manifest["name"]),
                          axes=manifest["axes"], points=points)


def save_aggregate(agg: SweepAggregate, out) -> None:
    """Write ``aggregate.npz`` (arrays 'point{i}/{quantity}/{mean,std,half_width,n}' and 'point{i}/{time,lag,
    stations}', SI), ``aggregate.json`` (per point: values, runs, collision totals) and ``collisions.csv``."""
    out = Path(out)
    arrays = {}
    summary = {"name": agg.name, "title": agg.title, "axes": agg.axes, "confidence": CONFIDENCE, "points": []}
    for p in agg.points:
        arrays[f"point{p.index}/time"] = p.time
        arrays[f"point{p.index}/lag"] = p.lag
        arrays[f"point{p.index}/stations"] = p.stations
        for q, e in p.stats.items():
            for field in ("mean", "std", "half_width", "n"):
                arrays[f"point{p.index}/{q}/{field}"] = np.asarray(getattr(e, field))
        entry = {"index": p.index, "values": p.values, "label": p.label, "runs": p.n_runs, "expected": p.n_expected,
                 "seeds": p.seeds, "engines": p.engines,
                 **{k: p.info.get(k) for k in ("scene", "species", "particles", "volume_fraction", "collisions",
                                               "restitution", "tangential_restitution", "end_time_s")}}
        if p.stats:
            c = p.stats["collisions_total"]
            entry["collisions_total"] = {"mean": _f(c.mean), "std": _f(c.std), "ci_low": _f(c.low),
                                         "ci_high": _f(c.high), "n": int(c.n)}
            entry["final"] = {q: _f(p.stats[q].mean[-1].mean()) for q in ("lateral_dispersion",
                                                                         "lateral_velocity_variance")}
        summary["points"].append(entry)
    tmp = out / f".{AGGREGATE_NPZ}.{os.getpid()}.tmp"
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, out / AGGREGATE_NPZ)
    _write_text(out / AGGREGATE_JSON, json.dumps(summary, indent=1) + "\n")
    names = [k for k, _ in agg.axes]
    described = [k for k in ("scene", "volume_fraction", "particles", "collisions") if k not in names]
    lines = [",".join(["point"] + names + described + ["runs", "collisions_mean", "collisions_std",
                                                        "collisions_ci95_low", "collisions_ci95_high"])]
    for p in agg.points:
        c = p.stats.get("collisions_total")
        nums = [c.mean, c.std, c.low, c.high] if c is not None else [np.nan] * 4
        cells = ([str(p.index)] + [_csv(p.values.get(k)) for k in names] + [_csv(p.info.get(k)) for k in described]
                 + [str(p.n_runs)] + ["" if not np.isfinite(v) else repr(float(v)) for v in nums])
        lines.append(",".join(cells))
    _write_text(out / COLLISIONS_CSV, "\n".join(lines) + "\n")


def _f(v):
    v = float(v)
    return v if math.isfinite(v) else None


def _csv(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    text = str(v) if not isinstance(v, (list, tuple)) else " ".join(map(str, v))
    return f'"{text}"' if "," in text else text


# ---------------------------------------------------------------------- command line
def register(subparsers) -> None:
    """Add ``puffviz sweep`` to the command line (``subparsers`` from argparse)."""
    from .cli import positive_int
    p = subparsers.add_parser(
        "sweep", help="ensembles and parameter sweeps on Dask (local cluster or --scheduler)",
        description="Run every point of a sweep file (base scene, parameters to vary, number of seeds) on Dask: a "
                    "local cluster, or an existing scheduler with --scheduler. Each finished run is stored in "
                    "DIR/runs/ as it arrives; a rerun computes only the runs not stored. Writes the ensemble means "
                    "and 95%% confidence intervals per point (aggregate.json/.npz, collisions.csv); draw them with "
                    "'puffviz figures --sweep DIR'. Exit status 1 if a run failed.")
    p.add_argument("file", metavar="SWEEP.toml", help="sweep file (see assets/sweeps/)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (results of earlier runs are kept)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786 "
                   "(default: start a local cluster)")
    p.add_argument("--workers", type=positive_int, metavar="N", help="local cluster: worker processes (default: "
                   "one per core)")
    p.add_argument("--threads", type=positive_int, metavar="T", help="local cluster: numba threads per worker "
                   "(default: cores / workers)")
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args) -> int:
    from .cli import UsageError, writable_dir
    if args.scheduler and (args.workers or args.threads):
        raise UsageError(f"{'--workers' if args.workers else '--threads'}: only for a local cluster (the workers of "
                         f"--scheduler are started with it)")
    try:
        sweep = load_sweep(args.file)
    except SweepError as err:
        raise UsageError(f"SWEEP.toml: {err}") from None
    out = writable_dir(args.out)
    try:
        report = run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers, numba_threads=args.threads,
                           dashboard=True)
    except SweepError as err:
        raise UsageError(str(err)) from None
    print(f"{sweep.name}: {report.total} runs ({report.reused} stored before, {report.computed} computed, "
          f"{len(report.failed)} failed) in {format_duration(report.wall_s)}; results in {out}")
    return 1 if report.failed else 0
