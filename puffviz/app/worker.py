"""The app's worker: one engine thread per session, pictures drawn on the process's drawing thread.

Every session has one :class:`PuffWorker` thread that owns its simulations (:class:`puffviz.observe.Puffs`) and
advances them. Its pictures are drawn by :class:`puffviz.render.view.PuffView` on the one drawing thread of the
process (:mod:`.gl`; VTK and its GL contexts are used from that thread only), through the session's
:class:`~.gl.Canvas`. The two form a pipeline: while the drawing thread draws and the encoding thread encodes one
state, the worker simulates the next. The worker asks for a picture when its canvas is free and a frame period has
passed, so the picture rate is set by the drawing (at most :data:`FRAME_RATE` a second) and the simulation takes
the rest of the time:

- at full speed (the speed control at its top) the worker advances without pause, in slices of about
  :data:`SLICE_WALL` seconds of wall time (the engine may hold the GIL while it advances; short slices let the
  drawing thread and the page's event loop in between);
- slower (slow motion), simulated time follows wall time at the chosen rate and the picture rate stays the same;
- a large puff (drawn as flat points, above :data:`LARGE_PUFF` particles) puts its pictures first: its engine waits
  whenever a picture is being drawn. On two cores the engine, the drawing and the browser compete: a
  100,000-particle view showed 11.5-14.1 pictures a second with an engine that never waits and 17.4-18.0 with one
  that does, at the price of the simulation's pace, 3-6 simulated ms a second instead of 12-22 (three alternated
  pairs of servers, headless Chromium on the same machine; waiting only while the pictures came at less than 16 a
  second gave 15.0-15.9, at 7-16 ms a second). Below that size the simulation's pace is what a class watches, and
  the engine does not wait.

The page (:mod:`.puffapp`) talks to the worker only through its public methods, which set values under a lock and wake
the thread, and :meth:`PuffWorker.take`, which hands over the latest frame (older ones are dropped, never queued). A
physics control rebuilds the run (and keeps playing if it was); a view control redraws the current state at once.
Before the first run can be built on a fresh machine, the worker waits for the background compile
(:mod:`.warmup`) and meanwhile shows the released puff with the progress. An error in a step stops the run and
becomes the latest frame, with its message; the worker carries on.
"""

from __future__ import annotations

import atexit
import collections
import dataclasses
import logging
import math
import threading
import time
import traceback
import weakref

import numpy as np

from ..analysis.reference import REFERENCE_SPECIES, calibration_time_origin
from ..analysis.run import Displacement
from ..observe import Puffs, puff_scenes
from ..scenes import SceneError, load_scene
from . import gl, warmup
from .gas import GasMeter

FRAME_RATE = 30.0              # pictures per second at most
FRAME_PERIOD = 1.0 / FRAME_RATE
SLICE_WALL = 0.008             # s of wall time per engine call while running (the engine may hold the GIL)
MIN_SLICE_WALL = 0.004         # s: never shorter (the drawing thread then waits for the rest of a slice)
MIN_STEP = 1e-6                # s: the smallest simulated step of a slice
SLOW_CATCH_UP = 0.25           # s of wall time that slow motion may catch up after a late loop
MAX_SPEED = 1000.0             # ms/s: the speed control's top, which means "as fast as the engine runs"
VIEW_SIZE = (1024, 576)        # pixels of the 3-D picture (16:9; the page shows it at this size where it can)
JPEG_QUALITY = 80
DEFAULT_SCENE = "copper"
# the pairs compare offers (left, right): any two of puffviz.observe.COMPARE_SETS, the paper's pair first
COMPARE_CHOICES = ("no-collisions,independent", "no-collisions,coherent", "independent,coherent")
RATE_WINDOW = 2.0              # s of wall time over which frame, event and simulation rates are measured
ENGINE_THREADS = 1             # engine threads per session (numba's count for the worker thread)
WARM_PARTICLES = 50            # the throwaway picture of warm_drawing: particles and pixels
WARM_SIZE = (64, 48)
LARGE_PUFF = 40_000            # particles per puff above which they are drawn as flat points (cheaper than spheres)

_WORKERS = weakref.WeakSet()
_WARM_LOCK = threading.Lock()
log = logging.getLogger("puffviz.app")
_HOLDS_GIL = {}                # compile job ("free", "collisions") -> does its engine hold the GIL while advancing?
PROBE_MIN_WALL = 0.015         # s: a slice at least this long tells whether the engine holds the GIL
GIL_GAP = 0.0005               # s without an engine holding the GIL after each slice of one that does (at least),
GIL_SHARE = 0.1                # a tenth of the slice, for the page's event loop and the other threads,
GIL_GAP_MAX = 0.003            # at most this
PROBE_WALL = 0.025             # s: the slice that measures it


class SliceCost:
    """Wall time of an engine call as a fixed part plus a part proportional to the simulated time it covers,
    wall = overhead + rate x dt, fitted to the last calls. (One number, wall / dt, runs away: short slices look
    expensive because of the fixed part, so the next slice is made shorter still.)"""

    def __init__(self, keep: int = 24):
        self._samples = collections.deque(maxlen=keep)
        self.overhead = 0.0
        self.rate = None            # wall s per simulated s, without the fixed part

    def add(self, dt: float, wall: float) -> None:
        if dt <= 0:
            return
        self._samples.append((dt, wall))
        d = np.array(self._samples)
        x, y = d[:, 0], d[:, 1]
        if len(d) >= 4 and np.ptp(x) > 0.2 * x.mean():
            c, o = np.polyfit(x, y, 1)
            if c > 0 and 0 <= o <= y.min():
                self.rate, self.overhead = float(c), float(o)
                return
        # not enough spread in dt to tell the parts apart: all of it proportional, with the overhead kept
        self.overhead = min(self.overhead, float(y.min()))
        self.rate = max(float(np.mean(np.maximum(y - self.overhead, 1e-9) / x)), 1e-9)

    def step_for(self, wall: float) -> float:
        """Simulated seconds that take about ``wall`` seconds (at least three times the fixed part)."""
        wall = max(wall, MIN_SLICE_WALL, 3.0 * self.overhead)
        return (wall - self.overhead) / self.rate

    def wall_for(self, dt: float) -> float:
        return self.overhead + self.rate * dt


def _probe_gil(call) -> tuple:
    """(result of call(), wall s, wake-ups of a thread that sleeps 0.5 ms at a time meanwhile): an engine call that
    holds the GIL lets that thread wake at most once or twice, one that releases it lets it wake every time."""
    stop = threading.Event()
    count = [0]

    def probe():
        while not stop.is_set():
            time.sleep(0.0005)
            count[0] += 1

    th = threading.Thread(target=probe, name="puffviz-gil-probe", daemon=True)
    th.start()
    time.sleep(0.002)
    c0 = count[0]
    t0 = time.perf_counter()
    try:
        result = call()
    finally:
        wall = time.perf_counter() - t0
        woke = count[0] - c0
        stop.set()
        th.join()
    return result, wall, woke


# ---------------------------------------------------------------------- what a run and a view are
@dataclasses.dataclass(frozen=True)
class RunConfig:
    """The physics of a run; changing any of it means a new run. Names follow the scene and ``engine.Params``."""
    scene: str = DEFAULT_SCENE
    particles: int = 12800
    collisions: bool = True
    compare: bool = False
    compare_sets: str = "no-collisions,independent"   # left, right (puffviz.observe.COMPARE_SETS)
    restitution: float = 1.0              # e
    tangential_restitution: float = 1.0   # β
    seed: int = 0

    def build_scene(self):
        """The configured Scene (SceneError, naming the field, for a value the scene refuses)."""
        return load_scene(self.scene).with_changes(
            particles=int(self.particles), seed=int(self.seed), restitution=float(self.restitution),
            tangential_restitution=float(self.tangential_restitution))

    def jobs(self) -> list:
        """The background compile jobs (:mod:`.warmup`) this run needs."""
        return sorted({warmup.job_for(on) for on in ([False, True] if self.compare else [self.collisions])})

    @property
    def compare_value(self):
        """What puffviz.observe takes as ``compare``: the pair of sets, or False."""
        return self.compare_sets if self.compare else False


@dataclasses.dataclass(frozen=True)
class ViewConfig:
    color_by: str = "collisions"
    azimuth: float = 35.0       # degrees
    elevation: float = 12.0     # degrees
    zoom: float = 1.0
    follow: bool = True


@dataclasses.dataclass
class Frame:
    """One view update: the picture and everything the page shows beside it, all of the same simulated state."""
    seq: int                      # increases by one per frame of a worker
    run_id: int                   # increases with every new run (the page then starts its plots afresh)
    jpeg: bytes | None
    time: float                   # s
    end_time: float               # s, where the run stops
    labels: list                  # one per puff
    species: list                 # species names
    stations: tuple               # y/M
    scene_name: str
    n_particles: int
    y_over_m: list                # mean height / M of each puff
    collisions: list              # binary collisions of each puff
    statistics: list | None       # engine.Statistics of each puff (None before the run is built)
    origin_curves: list           # per puff: (t0 s, t (K,) s, x2 (K,) m²) of the reference species counted from t0
    events_per_s: float | None    # engine events (collisions + eddy changes) per wall second, all puffs
    collisions_per_s: float
    sim_speed: float              # simulated s per wall s over the last seconds while running
    running: bool
    finished: bool
    view: ViewConfig
    error: str | None = None
    made_at: float = 0.0          # time.perf_counter() when the frame was finished
    progress: str | None = None   # what the run waits for (the first start's compile), or None
    gas: dict | None = None       # the gas lesson's readouts (:class:`.gas.GasMeter`), for a gas scene
    full_speed: bool = False      # the speed control is at its top
    timing: dict | None = None    # wall s of this picture: simulate (since the last), draw, encode


class _Release:
    """The released particles as a snapshot (what the view draws before the engine is ready)."""

    def __init__(self, scene):
        a = scene.initial_arrays()
        self.time = 0.0
        self.position = np.asarray(a["positions"], float)
        self.velocity = np.asarray(a["velocities"], float)
        self.collision_count = np.zeros(len(self.position), np.int64)
        self.species = np.asarray(a["species"], np.int64)


# ---------------------------------------------------------------------- the worker thread
class PuffWorker:
    """Owns the simulations of one session and advances them on its thread; its canvas draws their pictures.

    The page talks to it only through the methods below, which set values under a lock and wake the thread;
    :meth:`take` hands over the latest frame (older ones are dropped, never queued).
    """

    def __init__(self, run: RunConfig, view: ViewConfig, speed: float, size=VIEW_SIZE):
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending_run = run
        self._last_run = run
        self._view_cfg = view
        self._view_dirty = True
        self._speed = float(speed)
        self._running = False
        self._steps = 0
        self._latest = None
        self._made = None           # the last frame made (a progress line is published on its picture)
        self._failures = 0          # failures so far: a picture asked for before the latest one is dropped
        self._seq = 0
        self._run_id = 0
        self.size = tuple(size)
        self.puffs = None
        self.scene = None
        self._labels = []
        self._end = math.inf
        self._finished = False
        self._error = None
        self._cost = None            # SliceCost of this run's engine calls (None before the first)
        self._history = []           # (wall, sim time, events, collisions) at pictures while running
        self._origins = []
        self._gas = None
        self._observed_at = None
        self._shown_running = None
        self._building = False
        self._last_publish = 0.0
        self._since_publish = 0.0    # wall s simulating since the last picture was asked for
        self._credit = 0.0           # simulated s that slow motion still allows
        self._clock = None
        self._view_key = None
        self._new_camera = True
        self._redraw = False
        self._gil_kind = "free"
        self.on_frame = None         # called (from the worker or drawing thread) when a new frame is ready to take
        self.canvas = gl.service().canvas()
        _WORKERS.add(self)
        self.thread = threading.Thread(target=self._loop, name="puffviz-worker", daemon=True)
        self.thread.start()

    # -------------------------------------------------------------- called from the page (any thread)
    def reset(self, run: RunConfig, keep_running: bool | None = None) -> None:
        with self._lock:
            self._pending_run = run
            if keep_running is not None:
                self._running = keep_running
            self._steps = 0
        self._wake.set()

    def set_view(self, view: ViewConfig) -> None:
        with self._lock:
            self._view_cfg = view
            self._view_dirty = True
        self._wake.set()

    def set_speed(self, speed: float) -> None:
        """Simulated s per wall s (``MAX_SPEED`` ms/s or more: as fast as the engine runs)."""
        with self._lock:
            self._speed = float(speed)
        self._wake.set()

    def set_running(self, on: bool) -> None:
        with self._lock:
            self._running = bool(on)
            if on and (self._finished or self.puffs is None) and self._pending_run is None and not self._building:
                # play after the end, or after a run that failed: start the last settings again
                self._pending_run = self._last_run
            self._history = []
        self._wake.set()

    def step(self) -> None:
        with self._lock:
            self._running = False
            self._steps += 1
        self._wake.set()

    def take(self) -> Frame | None:
        with self._lock:
            frame, self._latest = self._latest, None
        return frame

    def _frame_ready(self) -> None:
        notify = self.on_frame
        if notify is not None:
            notify()

    @property
    def running(self) -> bool:
        return self._running

    @property
    def view(self):
        """The session's PuffView (it lives on the drawing thread: read its settings, do not draw with it)."""
        return self.canvas.view

    def stop(self, join: float | None = 5.0) -> None:
        """Stop the thread (after the slice in progress) and free the view."""
        self._stop.set()
        self._wake.set()
        if join and threading.current_thread() is not self.thread:
            self.thread.join(join)

    @property
    def alive(self) -> bool:
        return self.thread.is_alive()

    # -------------------------------------------------------------- the thread
    def _loop(self) -> None:
        # one engine thread per session: the other core is left to the drawing (and to the other sessions)
        import numba
        numba.set_num_threads(ENGINE_THREADS)
        try:
            while not self._stop.is_set():
                self._once()
        except Exception as err:  # noqa: BLE001 - the thread must end cleanly, with the reason on the page
            self._fail("the worker stopped", err)
        finally:
            self.puffs = None
            self.canvas.close()
            log.info("session worker stopped at %.3f (wall clock)", time.time())

    def _once(self) -> None:
        self._wake.clear()
        with self._lock:
            run, self._pending_run = self._pending_run, None
            self._building = run is not None
            view_cfg, view_dirty, self._view_dirty = self._view_cfg, self._view_dirty, False
            steps, self._steps = self._steps, 0
            running, speed = self._running, self._speed
        if run is not None:
            try:
                self._new_run(run, view_cfg)
            finally:
                self._building = False
            if self.puffs is not None:
                self._publish(view_cfg)      # the release at once: the first frame comes first
            return
        if self.puffs is None:
            self._wake.wait(0.5)
            return
        if view_dirty or (self._shown_running is not None and self._shown_running != running):
            self._redraw = True
        if steps and not self._finished:
            if not self._advance_to(min(self._end, self.puffs.time + steps * self.scene.params.sample_interval)):
                return      # failed: the error's frame is the page's next (a picture now would replace it)
            self._redraw = True
        if running and not self._finished:
            if self.canvas.busy and self._pictures_first():
                self.canvas.free.wait(FRAME_PERIOD)     # the cores are the picture's until it is drawn
            if not self._run_slice(speed):
                return
            due = self._redraw or self._finished or time.perf_counter() - self._last_publish >= FRAME_PERIOD * 0.95
            if due and (not self.canvas.busy or self._redraw or self._finished):
                self._redraw = False
                self._publish(view_cfg)
            return
        self._clock = None
        if self._redraw:
            self._redraw = False
            self._publish(view_cfg)
        self._wake.wait(0.5)

    def _pictures_first(self) -> bool:
        """Whether the engine waits while a picture is drawn: for a puff drawn as flat points (above LARGE_PUFF; see
        the module docstring)."""
        return self.scene is not None and self.scene.release.count > LARGE_PUFF

    # -------------------------------------------------------------- simulating
    def _run_slice(self, speed: float) -> bool:
        """Advance by one slice: as much as fits in SLICE_WALL, limited by slow motion's allowance. False: the step
        failed (see :meth:`_advance_to`)."""
        now = time.perf_counter()
        full = speed * 1e3 >= MAX_SPEED
        if self._clock is None:
            self._clock = now
            self._credit = 0.0
        if not full:
            # (a late loop, e.g. behind a long picture, catches up; a paused or stalled one does not bank time)
            self._credit = min(self._credit + speed * (now - self._clock), speed * SLOW_CATCH_UP)
        self._clock = now
        t = self.puffs.time
        dt = self._end - t
        if self._cost is None or self._cost.rate is None:
            dt = min(dt, self.scene.params.sample_interval)        # the first slice of a run learns its cost
        else:
            if self._gil_kind not in _HOLDS_GIL:
                wall = PROBE_WALL                                   # long enough to tell whether it holds the GIL
            elif _HOLDS_GIL[self._gil_kind]:
                wall = self.canvas.turn.window(SLICE_WALL)         # end about when the drawing thread wants its turn
            else:
                wall = SLICE_WALL
            dt = min(dt, self._cost.step_for(wall))
        if not full:
            dt = min(dt, self._credit)
            if dt < MIN_STEP:
                # slow motion is ahead of the clock: wait for the next picture's time, or for the canvas to be free
                # when that time has come (a control wakes it)
                due_in = self._last_publish + FRAME_PERIOD - now
                if due_in > 0:
                    self._wake.wait(min(FRAME_PERIOD, due_in))
                else:
                    self.canvas.free.wait(FRAME_PERIOD)
                return True
        dt = max(dt, MIN_STEP)
        if not self._advance_to(min(self._end, t + dt)):
            return False
        if not full:
            self._credit -= self.puffs.time - t
        return True

    def _advance_to(self, target: float) -> bool:
        """Advance the puffs to ``target`` (s). False: the step failed, and the page has the error's frame."""
        now = self.puffs.time
        if target <= now:
            return True
        kind = self._gil_kind
        holds = _HOLDS_GIL.get(kind, True)      # until measured: take turns (always correct, at worst slower)
        cost = self._cost
        known = cost is not None and cost.rate is not None
        try:
            if kind not in _HOLDS_GIL and known and cost.wall_for(target - now) >= PROBE_MIN_WALL:
                with self.canvas.turn.slice(GIL_GAP):
                    _, wall, woke = _probe_gil(lambda: self.puffs.advance(target))
                # a free thread wakes about every 0.6 ms; an engine holding the GIL lets it wake at most twice
                _HOLDS_GIL[kind] = woke < 0.2 * wall / 0.0006
            elif holds:
                gap = GIL_GAP if not known else min(GIL_GAP_MAX, max(GIL_GAP, GIL_SHARE * cost.wall_for(target - now)))
                with self.canvas.turn.slice(gap):
                    t0 = time.perf_counter()
                    self.puffs.advance(target)
                    wall = time.perf_counter() - t0
            else:
                t0 = time.perf_counter()
                self.puffs.advance(target)
                wall = time.perf_counter() - t0
        except Exception as err:  # noqa: BLE001 - any failure of a step goes to the page
            self._fail("the simulation step failed", err)
            return False
        self._since_publish += wall
        if self._cost is None:
            self._cost = SliceCost()
        self._cost.add(target - now, wall)
        if target >= self._end:
            self._finished = True
            with self._lock:
                self._running = False
        time.sleep(0)
        return True

    def _fail(self, what: str, err: BaseException) -> None:
        detail = "".join(traceback.format_exception_only(type(err), err)).strip()
        self._error = f"{what}: {detail}"
        with self._lock:
            self._failures += 1
            self._running = False
            self._seq += 1
            frame = Frame(seq=self._seq, run_id=self._run_id, jpeg=None, time=math.nan, end_time=self._end,
                          labels=[], species=[], stations=(), scene_name="", n_particles=0, y_over_m=[],
                          collisions=[], statistics=None, origin_curves=[], events_per_s=None, collisions_per_s=0.0,
                          sim_speed=0.0, running=False, finished=self._finished, view=self._view_cfg,
                          error=self._error, made_at=time.perf_counter())
            # the page already shows "paused" with the error: no redraw for it, which would replace the error frame
            # before the page has taken it
            self._shown_running = False
            self._redraw = False
            self._latest = frame
        self._frame_ready()

    def _new_run(self, run: RunConfig, view_cfg: ViewConfig) -> None:
        self._last_run = run
        self._error = None
        self._finished = False
        self._cost = None
        self._history = []
        self._clock = None
        self.puffs = None
        self._gas = None
        self._run_id += 1
        try:
            scene = run.build_scene()
            collisions = None if run.compare else bool(run.collisions)
            _, labels = puff_scenes(scene, collisions, run.compare_value)
        except SceneError as err:
            self._fail("these settings cannot run", err)
            return
        except Exception as err:  # noqa: BLE001
            self._fail("building the run failed", err)
            return
        self.scene = scene
        self._labels = labels
        self._end = float(scene.end_time())
        self._new_camera = True
        jobs = run.jobs()
        if warmup.pending(jobs):
            # a fresh machine: show the released puff and the progress of the compile until the kernels are ready
            warmup.wake_on_finish(self._wake)
            release = None
            try:
                release = _Release(scene)
            except Exception:  # noqa: BLE001 - the engine's own build reports what is wrong with the release
                pass
            drawn = False
            while warmup.pending(jobs) and not self._stop.is_set():
                with self._lock:
                    if self._pending_run is not None:
                        return          # the settings changed while waiting: build those instead
                if release is not None and not self.canvas.busy:
                    # the released puff is drawn once; then only the progress line changes, without a new picture
                    # (drawing 12,800 spheres four times a second took a core from the compile on a 2-core machine)
                    if not drawn:
                        self._draw([release] * len(labels), view_cfg, progress=warmup.describe(jobs))
                        drawn = True
                    else:
                        self._publish_progress(warmup.describe(jobs))
                self._wake.wait(0.25)       # the progress line's period; a job that finishes wakes it at once
                self._wake.clear()
            if self._stop.is_set():
                return
        try:
            puffs = Puffs(scene, collisions=collisions, compare=run.compare_value)
        except SceneError as err:
            self._fail("these settings cannot run", err)
            return
        except Exception as err:  # noqa: BLE001
            self._fail("building the run failed", err)
            return
        self.puffs = puffs
        self._gil_kind = "collisions" if any(sim.params.collisions for sim in puffs.sims) else "free"
        self._observed_at = None
        self._origins = []
        names = [n.lower() for n in scene.species_names]
        if REFERENCE_SPECIES in names and scene.release.kind == "lattice":
            y, _ = calibration_time_origin()
            if y is not None and y > scene.release.height_over_m:
                # the reference species' <X²> counted the way the Snyder & Lumley points count it
                self._origins = [Displacement(species=names.index(REFERENCE_SPECIES), puff=i, start_y_over_m=y)
                                 for i in range(len(puffs.sims))]
        if scene.release.kind == "gas" and len(scene.species) == 1:
            self._gas = [GasMeter(sim.params, sim.n_particles, scene.species[0].diameter) for sim in puffs.sims]

    # -------------------------------------------------------------- pictures
    def _view_key_for(self, scene, labels):
        return (scene.name, scene.title, len(labels), tuple(labels), self.size, scene.release.count > LARGE_PUFF)

    def _make_view(self, scene, labels):
        from ..render.view import PuffView

        def make():
            large = scene.release.count > LARGE_PUFF
            return PuffView(scene, size=self.size, compare=len(labels) > 1, labels=labels,
                            n_particles=scene.release.count, color_by=self._view_cfg.color_by,
                            spheres=not large)
        return make

    def _draw(self, snapshots, view_cfg: ViewConfig, progress=None, meta=None, timing=None) -> None:
        """Ask the canvas for a picture of ``snapshots``; the frame is made when it is encoded."""
        scene, labels = self.scene, list(self._labels)
        seq_meta = dict(meta or {})
        reset = self._new_camera
        self._new_camera = False

        def apply(view, cfg=view_cfg):
            if cfg.color_by != view.color_by:
                view.set_color_by(cfg.color_by)
            view.set_camera(azimuth=cfg.azimuth, elevation=cfg.elevation, zoom=cfg.zoom, follow=cfg.follow)

        run_id = self._run_id
        failures = self._failures
        end = self._end
        sim_s = self._since_publish
        self._since_publish = 0.0

        def finish(jpeg, error, times):
            if error is not None:
                self._fail("drawing the frame failed", error)
                return
            with self._lock:
                if run_id != self._run_id:
                    return          # a picture of a run that has since been replaced
                if failures != self._failures:
                    return          # asked for before a failure: the error's frame stands (the page must see it)
                self._seq += 1
                seq = self._seq
            frame = Frame(seq=seq, run_id=run_id, jpeg=jpeg, time=float(snapshots[0].time), end_time=end,
                          labels=labels, species=list(scene.species_names), stations=tuple(scene.params.stations),
                          scene_name=scene.name, n_particles=int(scene.release.count),
                          y_over_m=[float(np.asarray(s.position)[:, 1].mean() / scene.params.grid_mesh)
                                    for s in snapshots],
                          collisions=[int(np.asarray(s.collision_count, np.int64).sum() // 2) for s in snapshots],
                          statistics=seq_meta.get("statistics"), origin_curves=seq_meta.get("origins", []),
                          events_per_s=seq_meta.get("events_per_s"),
                          collisions_per_s=seq_meta.get("collisions_per_s", 0.0),
                          sim_speed=seq_meta.get("sim_speed", 0.0), running=seq_meta.get("running", False),
                          finished=seq_meta.get("finished", False), view=view_cfg, error=None,
                          made_at=time.perf_counter(), progress=progress, gas=seq_meta.get("gas"),
                          full_speed=seq_meta.get("full_speed", False),
                          timing=dict(times, simulate_s=sim_s))
            with self._lock:
                self._latest = frame
                self._made = frame
            self._frame_ready()

        self.canvas.draw(gl.DrawJob(self._view_key_for(scene, labels), self._make_view(scene, labels), apply,
                                    snapshots, finish, reset_camera=reset, quality=JPEG_QUALITY))
        self._last_publish = time.perf_counter()

    def _publish_progress(self, progress: str) -> None:
        """A frame of the last picture with a new progress line (no drawing). Nothing before that picture is made,
        or where the line is unchanged; a picture the page has not taken yet goes with it."""
        with self._lock:
            made = self._made
            if made is None or made.run_id != self._run_id or made.progress == progress:
                return
            pending = self._latest
            if pending is not None and pending.error is not None:
                return      # an error's frame stands until the page has taken it
            self._seq += 1
            frame = dataclasses.replace(made, seq=self._seq, progress=progress, made_at=time.perf_counter(),
                                        jpeg=pending.jpeg if pending is not None else None)
            self._latest = frame
            self._made = frame
        self._frame_ready()

    def _rates(self, events_total, collisions_total, running):
        wall = time.perf_counter()
        if running:
            self._history.append((wall, self.puffs.time, events_total, collisions_total))
        while self._history and wall - self._history[0][0] > RATE_WINDOW:
            self._history.pop(0)
        if len(self._history) < 2:
            return None, 0.0, 0.0
        (w0, s0, e0, c0), (w1, s1, e1, c1) = self._history[0], self._history[-1]
        dw = max(w1 - w0, 1e-9)
        return (e1 - e0) / dw, (c1 - c0) / dw, (s1 - s0) / dw

    def _publish(self, view_cfg: ViewConfig) -> None:
        """Observe the puffs at the current time (snapshots, statistics, the origin curves) and ask for a picture."""
        puffs = self.puffs
        if puffs is None:
            return
        writers = list(self._origins) if puffs.time != self._observed_at else []
        self._observed_at = puffs.time
        observation = puffs.observe(puffs.time, writers)
        snaps = observation.snapshots()
        stats = puffs.statistics()
        events = puffs.events()
        collisions = [int(np.asarray(s.collision_count, np.int64).sum() // 2) for s in snaps]
        events_total = sum(e["collisions"] + e["own_events"] for e in events)
        with self._lock:
            running, speed = self._running, self._speed
        ev_rate, c_rate, sim_speed = self._rates(events_total, sum(collisions), running)
        origins = [None] * len(snaps)
        for o in self._origins:
            if o.times:
                origins[o.puff] = (o.times[0], o.time, o.x2)
        gas = None
        if self._gas is not None:
            gas = [m.observe(s, c) for m, s, c in zip(self._gas, snaps, collisions)]
        self._shown_running = running
        self._draw(snaps, view_cfg, meta=dict(statistics=stats, origins=origins, events_per_s=ev_rate,
                                              collisions_per_s=c_rate, sim_speed=sim_speed, running=running,
                                              finished=self._finished, gas=gas,
                                              full_speed=speed * 1e3 >= MAX_SPEED))


_WARMED = []


def warm_drawing() -> None:
    """Draw one small throwaway picture on the drawing thread, once per process (the server calls this when it
    starts): the process's first view pays for the first use of VTK and its off-screen context, 2.6 s on the
    project's machine, after which the copper scene's view is made and drawn in 0.25 s. A visitor's first picture
    then need not wait for it. A failure here is left to the visitor's own picture to report."""
    with _WARM_LOCK:
        if _WARMED:
            return
        _WARMED.append(True)
    scene = load_scene(DEFAULT_SCENE).with_changes(particles=WARM_PARTICLES)
    canvas = gl.service().canvas()

    def make():
        from ..render.view import PuffView
        return PuffView(scene, size=WARM_SIZE, labels=["warm-up"], n_particles=WARM_PARTICLES)

    def finish(jpeg, error, times):
        canvas.close()
        if error is not None:
            log.info("warming the drawing thread failed: %s", error)

    canvas.draw(gl.DrawJob(("warm-up",), make, lambda view: None, [_Release(scene)], finish))


def live_workers() -> list:
    return [w for w in list(_WORKERS) if w.alive]


def shutdown(timeout: float = 5.0) -> None:
    """Stop every worker, then the drawing service (every view freed on the drawing thread), and the compiling
    children: what the server does when it stops, before the interpreter tears down the modules they use."""
    workers = list(_WORKERS)
    for w in workers:
        w.stop(join=None)
    end = time.monotonic() + timeout
    for w in workers:
        w.thread.join(max(0.0, end - time.monotonic()))
    gl.shutdown()
    warmup.stop_children()


atexit.register(shutdown)
