"""The app's worker: one thread per session that owns its simulations and its 3-D view.

Every session has one :class:`PuffWorker` thread that owns the simulations (:class:`puffviz.observe.Puffs`) and the
PyVista scene (:class:`puffviz.render.view.PuffView`). All VTK work happens on that thread (an off-screen GL context
belongs to the thread that made it), and the engine runs there too. The engine holds the GIL while it advances, so
the worker interleaves: it advances by as much simulated time as fits in a frame (the measured cost of the last
steps sets it, capped by the "simulation speed" control), then observes the puffs with its writers: the
reference-origin :class:`~puffviz.analysis.run.Displacement` curves, and itself, which renders a JPEG and keeps only
the latest :class:`Frame` (older ones are dropped, never queued).

The page (:mod:`.page`) talks to the worker only through its public methods, which set values under a lock and wake
the thread, and :meth:`PuffWorker.take`, which hands over the latest frame. A physics control rebuilds the run (and
keeps playing if it was); a view control re-renders the current state at once. An error in a step stops the run and
becomes the latest frame, with its message; the worker carries on.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
import traceback

import numpy as np

from ..analysis.reference import REFERENCE_SPECIES, calibration_time_origin
from ..analysis.run import Displacement
from ..observe import Puffs, Writer
from ..render.view import PuffView
from ..scenes import SceneError, load_scene

FRAME_PERIOD = 0.08            # s: the worker aims at one view update every 80 ms (12.5 per second)
RENDER_MARGIN = 0.006          # s of each frame for snapshots, statistics and bookkeeping
MIN_IDLE = 0.012               # s of each frame left to the page's event loop (the engine and VTK hold the GIL)
MIN_STEP = 1e-5                # s: the smallest simulated step of a frame (a frame always moves the run on)
VIEW_SIZE = (1024, 576)        # pixels of the 3-D picture (16:9; the page scales it to the width it has)
JPEG_QUALITY = 80
DEFAULT_SCENE = "copper"
RATE_WINDOW = 2.0              # s of wall time over which frame, event and simulation rates are measured


# ---------------------------------------------------------------------- what a run and a view are
@dataclasses.dataclass(frozen=True)
class RunConfig:
    """The physics of a run; changing any of it means a new run. Names follow the scene and ``engine.Params``."""
    scene: str = DEFAULT_SCENE
    particles: int = 12800
    collisions: bool = True
    compare: bool = False
    restitution: float = 1.0              # e
    tangential_restitution: float = 1.0   # β
    seed: int = 0

    def build_scene(self):
        """The configured Scene (SceneError, naming the field, for a value the scene refuses)."""
        return load_scene(self.scene).with_changes(
            particles=int(self.particles), seed=int(self.seed), restitution=float(self.restitution),
            tangential_restitution=float(self.tangential_restitution))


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
    statistics: list              # engine.Statistics of each puff
    origin_curves: list           # per puff: (t0 s, t (K,) s, x2 (K,) m²) of the reference species counted from t0
    events_per_s: float | None    # engine events (collisions + eddy changes) per wall second, all puffs
    collisions_per_s: float
    sim_speed: float              # simulated s per wall s over the last seconds while running
    running: bool
    finished: bool
    view: ViewConfig
    error: str | None = None
    made_at: float = 0.0          # time.perf_counter() when the frame was finished


# ---------------------------------------------------------------------- the worker thread
class PuffWorker(Writer):
    """Owns the simulations and the PuffView of one session; every engine and VTK call happens on its thread.

    The page talks to it only through the methods below, which set values under a lock and wake the thread;
    :meth:`take` hands over the latest frame (older ones are dropped, never queued). The worker is also the writer
    (:class:`puffviz.observe.Writer`) of its own observations: :meth:`write` turns one into a Frame.
    """

    def __init__(self, run: RunConfig, view: ViewConfig, speed: float, size=VIEW_SIZE):
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending_run = run
        self._view_cfg = view
        self._frame_view = view      # the view settings of the frame being made
        self._view_dirty = True
        self._speed = float(speed)
        self._running = False
        self._steps = 0
        self._latest = None
        self._seq = 0
        self._run_id = 0
        self.size = tuple(size)
        self.puffs = None
        self.view = None
        self.scene = None
        self._end = math.inf
        self._finished = False
        self._error = None
        self._cost = None            # wall s per simulated s of the last advances
        self._render_s = 0.03        # wall s of the last render + encode
        self._history = []           # (wall, sim time, events, collisions) while running
        self._origins = []           # per puff: the reference species' Displacement from the data's origin
        self._observed_at = None     # simulated time of the last observation (a redraw at it adds no curve point)
        self._shown_running = None   # the running state the last frame showed
        self._advanced_last = False  # the last loop advanced the run
        self._building = False       # a run is being built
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
        with self._lock:
            self._speed = float(speed)

    def set_running(self, on: bool) -> None:
        with self._lock:
            self._running = bool(on)
            if on and (self._finished or self.puffs is None) and self._pending_run is None and not self._building:
                # play after the end, or after a run that failed: start the last settings again
                self._pending_run = getattr(self, "_last_run", None)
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

    @property
    def running(self) -> bool:
        return self._running

    def stop(self, join: float | None = 5.0) -> None:
        """Stop the thread (after the step in progress) and free the scene."""
        self._stop.set()
        self._wake.set()
        if join and threading.current_thread() is not self.thread:
            self.thread.join(join)

    @property
    def alive(self) -> bool:
        return self.thread.is_alive()

    # -------------------------------------------------------------- the thread
    numba_threads = None      # numba threads of the worker's engine calls (None: numba's default)

    def _loop(self) -> None:
        if self.numba_threads:
            import numba
            numba.set_num_threads(min(int(self.numba_threads), numba.config.NUMBA_NUM_THREADS))
        try:
            while not self._stop.is_set():
                t_start = time.perf_counter()
                self._wake.clear()
                with self._lock:
                    run, self._pending_run = self._pending_run, None
                    self._building = run is not None
                    view_cfg, view_dirty, self._view_dirty = self._view_cfg, self._view_dirty, False
                    steps, self._steps = self._steps, 0
                    running, speed = self._running, self._speed
                draw = False
                if run is not None:
                    try:
                        self._new_run(run)
                    finally:
                        self._building = False
                    if self.view is not None and self.puffs is not None:
                        try:
                            self._apply_view(view_cfg)
                            self._publish(view_cfg)      # the release at once: the first frame comes first
                        except Exception as err:  # noqa: BLE001
                            self._fail("drawing the frame failed", err)
                    continue
                if self.view is not None and view_dirty:
                    self._apply_view(view_cfg)
                    draw = True
                if self._shown_running is not None and self._shown_running != running:
                    draw = True         # play or pause: the page's status follows at once
                # a control is answered with a frame before the next step (but a stream of control changes, such as
                # a dragged slider, still lets every other frame advance)
                answer_first = draw and not steps and self._advanced_last
                self._advanced_last = False
                if self.puffs is not None and not self._finished and (running or steps) and not answer_first:
                    try:
                        self._advance(speed if running else None, steps)
                        self._advanced_last = draw = True
                    except Exception as err:  # noqa: BLE001 - any failure of a step goes to the page
                        self._fail("the simulation step failed", err)
                        continue        # the error is the latest frame: no picture of the failed state after it
                if draw and self.view is not None and self.puffs is not None:
                    try:
                        self._publish(view_cfg)
                    except Exception as err:  # noqa: BLE001
                        self._fail("drawing the frame failed", err)
                if self._running and not self._finished and self.puffs is not None:
                    # the engine and VTK hold the GIL: leave the page's event loop at least MIN_IDLE a frame
                    spare = max(MIN_IDLE, FRAME_PERIOD - (time.perf_counter() - t_start))
                    self._wake.wait(spare)      # a control wakes it early
                else:
                    self._wake.wait(0.5)
        finally:
            if self.view is not None:
                self.view.close()
                self.view = None
            self.puffs = None

    def _fail(self, what: str, err: BaseException) -> None:
        detail = "".join(traceback.format_exception_only(type(err), err)).strip()
        self._error = f"{what}: {detail}"
        with self._lock:
            self._running = False
        self._latest_error_frame()

    def _latest_error_frame(self) -> None:
        self._seq += 1
        frame = Frame(seq=self._seq, run_id=self._run_id, jpeg=None, time=math.nan, end_time=self._end, labels=[],
                      species=[], stations=(), scene_name="", n_particles=0, y_over_m=[], collisions=[],
                      statistics=[], origin_curves=[], events_per_s=None, collisions_per_s=0.0, sim_speed=0.0,
                      running=False, finished=self._finished, view=self._view_cfg, error=self._error,
                      made_at=time.perf_counter())
        # the page already shows "paused" with the error: no redraw for it, which would replace the error frame
        # before the page has taken it
        self._shown_running = False
        with self._lock:
            self._latest = frame

    def _new_run(self, run: RunConfig) -> None:
        self._last_run = run
        self._error = None
        self._finished = False
        self._cost = None
        self._history = []
        self.puffs = None
        self._run_id += 1
        try:
            scene = run.build_scene()
            puffs = Puffs(scene, collisions=None if run.compare else bool(run.collisions), compare=run.compare)
        except SceneError as err:
            self._fail("these settings cannot run", err)
            return
        except Exception as err:  # noqa: BLE001
            self._fail("building the run failed", err)
            return
        try:
            same = (self.view is not None and self.scene is not None and self.scene.name == scene.name
                    and self.view.compare == run.compare and [v.label for v in self.view.views] == puffs.labels)
            if not same:
                if self.view is not None:
                    self.view.close()
                    self.view = None
                self.view = PuffView(scene, size=self.size, compare=run.compare, labels=puffs.labels,
                                     n_particles=scene.release.count, color_by=self._view_cfg.color_by)
            self.view.reset_camera()
        except Exception as err:  # noqa: BLE001
            self._fail("building the 3-D view failed", err)
            return
        self.scene = scene
        self.puffs = puffs
        self._end = float(scene.end_time())
        self._observed_at = None
        self._origins = []
        names = [n.lower() for n in scene.species_names]
        if REFERENCE_SPECIES in names and scene.release.kind == "lattice":
            y, _ = calibration_time_origin()
            if y is not None and y > scene.release.height_over_m:
                # the reference species' <X²> counted the way the Snyder & Lumley points count it
                self._origins = [Displacement(species=names.index(REFERENCE_SPECIES), puff=i, start_y_over_m=y)
                                 for i in range(len(puffs.sims))]

    def _apply_view(self, cfg: ViewConfig) -> None:
        if cfg.color_by != self.view.color_by:
            self.view.set_color_by(cfg.color_by)
        self.view.set_camera(azimuth=cfg.azimuth, elevation=cfg.elevation, zoom=cfg.zoom, follow=cfg.follow)

    def _advance(self, speed: float | None, steps: int) -> None:
        """Running (speed in simulated s per wall s): as much as fits in a frame, at most speed x frame period;
        stepping: one statistics sample interval per step."""
        puffs = self.puffs
        now = puffs.time
        if speed is None:
            dt = steps * self.scene.params.sample_interval
        else:
            dt = speed * FRAME_PERIOD
            budget = FRAME_PERIOD - self._render_s - MIN_IDLE - RENDER_MARGIN
            if self._cost is not None and self._cost > 0:
                dt = min(dt, max(budget, 0.2 * FRAME_PERIOD) / self._cost)
            elif self._cost is None:
                dt = min(dt, self.scene.params.sample_interval)    # first step of a run: learn its cost
            dt = max(dt, MIN_STEP)
        target = min(self._end, now + dt)
        t0 = time.perf_counter()
        puffs.advance(target)
        wall = time.perf_counter() - t0
        if target > now:
            cost = wall / (target - now)
            self._cost = cost if self._cost is None else 0.5 * self._cost + 0.5 * cost
        if target >= self._end:
            self._finished = True
            with self._lock:
                self._running = False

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
        ev = None if e0 is None or e1 is None else (e1 - e0) / dw
        return ev, (c1 - c0) / dw, (s1 - s0) / dw

    def _publish(self, view_cfg: ViewConfig) -> None:
        """Observe the puffs at the current time: the origin curves (when the time moved on), then the frame."""
        writers = list(self._origins) if self.puffs.time != self._observed_at else []
        self._observed_at = self.puffs.time
        self._frame_view = view_cfg
        self.puffs.observe(self.puffs.time, writers + [self])

    def write(self, observation) -> None:
        """The worker as the app's observation writer: one observation becomes the latest :class:`Frame`."""
        puffs, scene = self.puffs, self.scene
        snaps = observation.snapshots()
        stats = puffs.statistics()
        events = puffs.events()
        t0 = time.perf_counter()
        self.view.update(snaps)
        jpeg = self.view.encode("JPEG", quality=JPEG_QUALITY)
        self._render_s = time.perf_counter() - t0
        collisions = [int(np.asarray(s.collision_count, np.int64).sum() // 2) for s in snaps]
        events_total = sum(e["collisions"] + e["own_events"] for e in events)
        ev_rate, c_rate, sim_speed = self._rates(events_total, sum(collisions), self._running)
        grid = scene.params.grid_mesh
        origins = [None] * len(snaps)
        for o in self._origins:
            if o.times:
                origins[o.puff] = (o.times[0], o.time, o.x2)
        self._seq += 1
        frame = Frame(
            seq=self._seq, run_id=self._run_id, jpeg=jpeg, time=float(observation.time), end_time=self._end,
            labels=list(puffs.labels), species=list(scene.species_names), stations=tuple(scene.params.stations),
            scene_name=scene.name, n_particles=int(scene.release.count),
            y_over_m=[float(np.asarray(s.position)[:, 1].mean() / grid) for s in snaps], collisions=collisions,
            statistics=stats, origin_curves=origins, events_per_s=ev_rate, collisions_per_s=c_rate,
            sim_speed=sim_speed, running=self._running, finished=self._finished, view=self._frame_view, error=None,
            made_at=time.perf_counter())
        self._shown_running = frame.running
        with self._lock:
            self._latest = frame
